"""Boxes projected on a frame: they land where the projection says, also across the near plane."""

import numpy as np
import pytest
import torch

from scipy.spatial import cKDTree

from vsrd import geometry
from vsrd.conventions import BOX_EDGES
from vsrd.report.boxes import (
    FRONT_DIAGONALS,
    DrawnBox,
    clip_segment_to_rectangle,
    clip_segments_at_near_plane,
    projected_segments,
)
from vsrd.report.overlay import BoxLayer, OverlayStyle, draw_overlay

WIDTH, HEIGHT = 200, 100
INTRINSICS = np.array([[100.0, 0.0, 100.0], [0.0, 100.0, 50.0], [0.0, 0.0, 1.0]])
RED = (255, 0, 0)
PLAIN = OverlayStyle(line_thickness=1, legend=False)


def _black() -> np.ndarray:
    return np.zeros((HEIGHT, WIDTH, 3), dtype=np.uint8)


def _geometry_box_2d(box: DrawnBox) -> np.ndarray:
    """The tight 2D box geometry.projected_box_2d computes (edges clipped at the near plane)."""
    corners = geometry.box_corners(
        torch.tensor(box.centre), torch.tensor(box.size_lhw), torch.tensor(box.yaw, dtype=torch.float64)
    )
    projected, valid = geometry.projected_box_2d(corners, torch.tensor(INTRINSICS), (WIDTH, HEIGHT), 0.1)
    assert bool(valid)
    return projected.numpy()


def _drawn_extent(picture: np.ndarray) -> np.ndarray:
    rows, cols = np.nonzero(picture.any(axis=2))
    return np.array([cols.min(), rows.min(), cols.max(), rows.max()], dtype=float)


def test_output_has_the_image_size_and_leaves_the_input_alone():
    image = np.full((HEIGHT, WIDTH, 3), 7, dtype=np.uint8)
    box = DrawnBox(np.array([0.0, 0.0, 10.0]), np.array([4.0, 1.5, 1.8]), 0.3, 0.8)
    picture = draw_overlay(image, INTRINSICS, [BoxLayer("pseudo", RED, [box])])
    assert picture.shape == (HEIGHT, WIDTH, 3) and picture.dtype == np.uint8
    assert (image == 7).all()
    assert (picture != 7).any()


def test_corners_are_drawn_at_their_projected_pixels():
    box = DrawnBox(np.array([0.5, 0.2, 12.0]), np.array([4.0, 1.5, 1.8]), 0.4)
    picture = draw_overlay(_black(), INTRINSICS, [BoxLayer("gt", RED, [box])], PLAIN)
    pixels = geometry.project_points(
        torch.tensor(box.corners()), torch.tensor(INTRINSICS)
    ).numpy()
    for u, v in np.round(pixels).astype(int):
        neighbourhood = picture[v - 1 : v + 2, u - 1 : u + 2, 0]
        assert neighbourhood.max() > 100, (u, v)
    # Drawn pixels stay within a pixel of the projected box; far from it nothing is drawn.
    np.testing.assert_allclose(_drawn_extent(picture), _geometry_box_2d(box), atol=1.5)
    assert not picture[:10].any() and not picture[:, :20].any()


def _sampled_edge_pixels(box: DrawnBox, near: float, samples: int = 4000) -> np.ndarray:
    """Independent reference: dense 3D points along the 12 edges and the 2 front diagonals,
    those in front of the near plane projected, those inside the image kept: (P, 2) pixels."""
    corners = box.corners()
    fractions = np.geomspace(1e-6, 1.0, samples)[:, None]  # dense near both ends
    fractions = np.concatenate([fractions, 1.0 - fractions])
    segments = BOX_EDGES + FRONT_DIAGONALS
    points = np.concatenate(
        [corners[a] + fractions * (corners[b] - corners[a]) for a, b in segments]
    )
    points = points[points[:, 2] >= near]
    pixels = points @ INTRINSICS.T
    pixels = pixels[:, :2] / pixels[:, 2:]
    inside = (pixels >= 0).all(axis=1) & (pixels[:, 0] <= WIDTH - 1) & (pixels[:, 1] <= HEIGHT - 1)
    return pixels[inside]


def test_a_box_reaching_behind_the_camera_is_clipped_at_the_near_plane():
    # Centre 1 m ahead, 6 m long along z (yaw -pi/2 turns the length onto +z): half behind.
    box = DrawnBox(np.array([1.5, 0.5, 1.0]), np.array([6.0, 1.5, 1.8]), -np.pi / 2)
    picture = draw_overlay(_black(), INTRINSICS, [BoxLayer("gt", RED, [box])], PLAIN)
    reference = _sampled_edge_pixels(box, near=0.1)
    assert len(reference) > 100
    # Every visible sampled edge point is drawn ...
    for u, v in np.round(reference[::50]).astype(int):
        assert picture[max(v - 1, 0) : v + 2, max(u - 1, 0) : u + 2, 0].max() > 60, (u, v)
    # ... and every drawn pixel lies on some visible edge.
    rows, cols = np.nonzero(picture[..., 0] > 60)
    drawn = np.stack([cols, rows], axis=1).astype(float)
    nearest, _ = cKDTree(reference).query(drawn)
    assert nearest.max() < 2.0
    # Without near-plane clipping, the corners behind the camera would project mirrored to the
    # left of the image centre and draw lines there.
    assert drawn[:, 0].min() >= _geometry_box_2d(box)[0] - 1.5 > WIDTH / 2 - 1.5


def test_a_box_entirely_behind_the_camera_draws_nothing():
    box = DrawnBox(np.array([0.0, 0.0, -10.0]), np.array([4.0, 1.5, 1.8]), 0.0, 0.9)
    picture = draw_overlay(_black(), INTRINSICS, [BoxLayer("gt", RED, [box])], PLAIN)
    assert not picture.any()


def test_front_face_carries_a_cross_and_score_text_is_written_above_the_box():
    # Yaw +pi/2: heading points at the camera, so the front face is the visible near face and
    # its diagonals cross at the projected face centre.
    box = DrawnBox(np.array([0.0, 0.0, 10.0]), np.array([4.0, 1.5, 1.8]), np.pi / 2)
    plain = draw_overlay(_black(), INTRINSICS, [BoxLayer("gt", RED, [box])], PLAIN)
    near_face_centre = INTRINSICS @ np.array([0.0, 0.0, 8.0])
    u, v = np.round(near_face_centre[:2] / near_face_centre[2]).astype(int)
    assert plain[v - 1 : v + 2, u - 1 : u + 2, 0].max() > 100
    scored = DrawnBox(box.centre, box.size_lhw, box.yaw, score=0.87)
    written = draw_overlay(_black(), INTRINSICS, [BoxLayer("gt", RED, [scored])], PLAIN)
    top = int(_geometry_box_2d(box)[1])
    assert not plain[: top - 1].any()
    assert written[: top - 1].any()


def test_layers_keep_their_colours():
    blue = (0, 0, 255)
    left = DrawnBox(np.array([-3.0, 0.0, 10.0]), np.array([2.0, 1.5, 1.8]), 0.0)
    right = DrawnBox(np.array([3.0, 0.0, 10.0]), np.array([2.0, 1.5, 1.8]), 0.0)
    picture = draw_overlay(_black(), INTRINSICS, [BoxLayer("a", RED, [left]), BoxLayer("b", blue, [right])], PLAIN)
    assert picture[:, : WIDTH // 2, 0].max() > 100 and picture[:, : WIDTH // 2, 2].max() == 0
    assert picture[:, WIDTH // 2 :, 2].max() > 100 and picture[:, WIDTH // 2 :, 0].max() == 0


def test_rejects_a_non_rgb_image():
    with pytest.raises(ValueError, match="uint8"):
        draw_overlay(np.zeros((HEIGHT, WIDTH)), INTRINSICS, [])


def test_near_plane_clipping_of_segments():
    starts = np.array([[0.0, 0.0, -1.0], [0.0, 0.0, 2.0], [0.0, 0.0, -2.0]])
    ends = np.array([[2.0, 0.0, 1.0], [0.0, 0.0, 3.0], [0.0, 0.0, -1.0]])
    new_starts, new_ends, keep = clip_segments_at_near_plane(starts, ends, 0.5)
    np.testing.assert_allclose(new_starts[0], [1.5, 0.0, 0.5])  # 3/4 of the way along
    np.testing.assert_allclose(new_ends[0], ends[0])
    np.testing.assert_allclose(new_starts[1], starts[1])
    assert keep.tolist() == [True, True, False]


def test_projected_segments_count_edges_in_front():
    in_front = DrawnBox(np.array([0.0, 0.0, 10.0]), np.array([4.0, 1.5, 1.8]), 0.0)
    edges, diagonals = projected_segments(in_front, INTRINSICS, 0.1)
    assert edges.shape == (12, 2, 2) and diagonals.shape == (2, 2, 2)
    behind = DrawnBox(np.array([0.0, 0.0, -10.0]), np.array([4.0, 1.5, 1.8]), 0.0)
    edges, diagonals = projected_segments(behind, INTRINSICS, 0.1)
    assert edges.shape == (0, 2, 2) and diagonals.shape == (0, 2, 2)


@pytest.mark.parametrize(
    ("start", "end", "expected"),
    [
        ((1, 1), (5, 5), ((1, 1), (5, 5))),  # inside
        ((-5, 5), (15, 5), ((0, 5), (10, 5))),  # crosses both sides
        ((-5, -5), (-1, 20), None),  # left of the rectangle
        ((5, -10), (5, 20), ((5, 0), (5, 10))),  # vertical
    ],
)
def test_segment_clipping_to_the_image(start, end, expected):
    clipped = clip_segment_to_rectangle(np.array(start, float), np.array(end, float), (0, 0), (10, 10))
    if expected is None:
        assert clipped is None
    else:
        np.testing.assert_allclose(np.array(clipped), np.array(expected, float))


def test_labels_move_away_from_labels_already_written():
    from vsrd.report.overlay import place_label

    first = place_label((20, 10), (30, 40), -10, (200, 100), [])
    assert first == (30, 40, 50, 50)
    second = place_label((20, 10), (35, 42), -10, (200, 100), [first])
    assert second == (35, 22, 55, 32)  # 42..52 and 32..42 overlap 40..50; 22..32 is free
    # Kept inside the image: an anchor off the top-right corner is pulled in.
    assert place_label((20, 10), (195, -30), -10, (200, 100), []) == (180, 0, 200, 10)


def test_close_boxes_get_separate_score_labels():
    boxes = [DrawnBox(np.array([x, 0.0, 20.0]), np.array([1.0, 1.5, 1.0]), 0.0, 0.5) for x in (0.0, 0.1, 0.2)]
    picture = draw_overlay(_black(), INTRINSICS, [BoxLayer("a", RED, boxes)], PLAIN)
    top = int(min(_geometry_box_2d(b)[1] for b in boxes))
    # Three stacked labels (dark background boxes with red text) above the boxes.
    text_rows = np.flatnonzero(picture[:top, :, 0].max(axis=1) > 100)
    assert text_rows.max() - text_rows.min() > 2 * 12

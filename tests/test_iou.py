"""Rotated BEV / 3D IoU and 2D IoU against hand-worked cases and independent references."""

from __future__ import annotations

import math

import numpy as np
import pytest
import shapely
from hypothesis import given, settings
from hypothesis import strategies as st

from vsrd.iou import (
    bev_and_3d_iou,
    bev_intersection_area,
    bev_iou,
    footprint_corners,
    iou_2d,
    iou_3d,
)


def box(x=0.0, y=0.0, z=10.0, length=4.0, height=1.5, width=2.0, yaw=0.0) -> np.ndarray:
    """(cx, cy, cz, length, height, width, yaw)."""
    return np.array([x, y, z, length, height, width, yaw], dtype=np.float64)


def random_boxes(rng: np.random.Generator, count: int, spread: float = 3.0) -> np.ndarray:
    return np.column_stack([
        rng.uniform(-spread, spread, count),
        rng.uniform(-0.5, 0.5, count),
        rng.uniform(-spread, spread, count) + 30.0,
        rng.uniform(1.0, 5.0, count),
        rng.uniform(1.0, 2.0, count),
        rng.uniform(0.5, 3.0, count),
        rng.uniform(-math.pi, math.pi, count),
    ])


# --- hand-worked cases ------------------------------------------------------------------------


def test_iou_2d_hand_worked():
    # (0,0,2,2) vs (1,0,3,2): intersection 1 x 2 = 2, union 4 + 4 - 2 = 6 -> 1/3.
    assert iou_2d(np.array([0.0, 0, 2, 2]), np.array([1.0, 0, 3, 2])) == pytest.approx(1 / 3)
    # Disjoint and touching boxes do not overlap; a box inside another: 1 / 4.
    assert iou_2d(np.array([0.0, 0, 1, 1]), np.array([1.0, 0, 2, 1])) == 0.0
    assert iou_2d(np.array([0.0, 0, 1, 1]), np.array([5.0, 5, 6, 6])) == 0.0
    assert iou_2d(np.array([0.0, 0, 2, 2]), np.array([0.5, 0.5, 1.5, 1.5])) == pytest.approx(0.25)


def test_iou_2d_broadcasts_to_a_matrix():
    a = np.array([[0.0, 0, 2, 2], [10.0, 10, 12, 12]])
    b = np.array([[1.0, 0, 3, 2], [0.0, 0, 2, 2], [10.0, 10, 12, 12]])
    matrix = iou_2d(a[:, None], b[None, :])
    assert matrix.shape == (2, 3)
    np.testing.assert_allclose(matrix, [[1 / 3, 1, 0], [0, 0, 1]])


def test_bev_iou_axis_aligned_hand_worked():
    # 4 x 2 footprints (length along x, width along z) shifted by 2 m along x:
    # intersection 2 x 2 = 4, union 8 + 8 - 4 = 12 -> 1/3.
    assert bev_iou(box(), box(x=2.0)) == pytest.approx(1 / 3)
    # Shifted 1 m along z (the width axis): intersection 4 x 1 = 4 -> 4 / 12.
    assert bev_iou(box(), box(z=11.0)) == pytest.approx(1 / 3)


def test_bev_iou_rotated_square_hand_worked():
    # A 2 x 2 square and the same square turned 45 degrees: the overlap is a regular octagon
    # with apothem 1, area 8 tan(pi / 8) = 8 (sqrt 2 - 1); union 8 - that.
    square = box(length=2.0, width=2.0)
    turned = box(length=2.0, width=2.0, yaw=math.pi / 4)
    octagon = 8 * (math.sqrt(2) - 1)
    assert bev_intersection_area(square, turned) == pytest.approx(octagon)
    assert bev_iou(square, turned) == pytest.approx(octagon / (8 - octagon))


def test_yaw_quarter_turn_swaps_length_and_width():
    # yaw pi/2: the length now runs along z. 4 x 2 vs 2 x 4 (axis-aligned cross): overlap 2 x 2.
    assert bev_iou(box(), box(yaw=math.pi / 2)) == pytest.approx(4 / 12)
    assert bev_iou(box(), box(length=2.0, width=4.0, yaw=math.pi / 2)) == pytest.approx(1.0)


def test_iou_3d_hand_worked():
    # Same footprint, heights 1.5, centres 0.5 m apart in y: vertical overlap 1.0,
    # intersection 8 x 1 = 8, union 12 + 12 - 8 = 16 -> 0.5.
    assert iou_3d(box(), box(y=0.5)) == pytest.approx(0.5)
    # Footprint IoU 1/3 (intersection 4) and heights 1 vs 2 nested: intersection 4 x 1 = 4,
    # volumes 8 and 16: union 20 -> 0.2.
    assert iou_3d(box(height=1.0), box(x=2.0, height=2.0)) == pytest.approx(0.2)
    # Stacked boxes (touching in y) do not overlap.
    assert iou_3d(box(), box(y=1.5)) == 0.0


@pytest.mark.parametrize("yaw", [0.0, 0.3, math.pi / 2, math.pi, -2.5])
@pytest.mark.parametrize("distance", [5.0, 80.0, 1e4])
def test_identical_boxes_have_iou_exactly_one(yaw, distance):
    b = box(x=distance / 3, z=distance, length=4.1, width=1.7, yaw=yaw)
    assert bev_iou(b, b) == 1.0
    assert iou_3d(b, b) == 1.0
    assert iou_2d(np.array([10.0, 20, 50, 60]), np.array([10.0, 20, 50, 60])) == 1.0


def test_touching_and_disjoint_footprints_have_iou_zero():
    assert bev_iou(box(), box(x=4.0)) == 0.0  # share an edge
    assert bev_iou(box(), box(x=4.0, z=12.0)) == 0.0  # share a corner
    assert bev_iou(box(), box(x=30.0, yaw=1.0)) == 0.0


def test_footprint_corners_follow_the_yaw_convention():
    # Heading (local +x) points along (cos yaw, -sin yaw) in (x, z): yaw -pi/2 faces forward (+z).
    corners = footprint_corners(box(x=0.0, z=0.0, length=4.0, width=2.0, yaw=-math.pi / 2))
    front = corners[[0, 3]].mean(axis=0)  # local +x corners
    np.testing.assert_allclose(front, [0.0, 2.0], atol=1e-12)
    assert shapely.Polygon(corners).exterior.is_ccw  # counter-clockwise in (x, z)


def test_shape_annotations_are_checked():
    with pytest.raises(Exception, match="(?i)type-check|shape|dimension|violat"):
        bev_iou(np.zeros((2, 6)), np.zeros((2, 7)))


# --- independent references ----------------------------------------------------------------


def test_bev_iou_matches_shapely():
    rng = np.random.default_rng(0)
    a, b = random_boxes(rng, 400), random_boxes(rng, 400)
    reference = []
    for corners_a, corners_b in zip(footprint_corners(a), footprint_corners(b)):
        polygon_a, polygon_b = shapely.Polygon(corners_a), shapely.Polygon(corners_b)
        reference.append(polygon_a.intersection(polygon_b).area / polygon_a.union(polygon_b).area)
    reference = np.array(reference)
    assert (reference > 0).mean() > 0.3  # the sample exercises real overlaps
    np.testing.assert_allclose(bev_iou(a, b), reference, atol=1e-9)


def test_combined_bev_and_3d_iou_agree_with_the_single_functions():
    rng = np.random.default_rng(2)
    a, b = random_boxes(rng, 50), random_boxes(rng, 30)
    bev, three_d = bev_and_3d_iou(a[:, None], b[None, :])
    assert bev.shape == three_d.shape == (50, 30)
    np.testing.assert_array_equal(bev, bev_iou(a[:, None], b[None, :]))
    np.testing.assert_array_equal(three_d, iou_3d(a[:, None], b[None, :]))
    assert (three_d > 0).any()
    # Vertical overlap <= either height, so the 3D IoU never exceeds the BEV IoU.
    assert (three_d <= bev + 1e-12).all()


def test_iou_3d_matches_monte_carlo():
    rng = np.random.default_rng(1)
    a = box(x=0.2, y=0.1, z=20.0, length=4.0, height=1.5, width=1.8, yaw=0.4)
    b = box(x=1.0, y=0.4, z=20.5, length=3.6, height=1.6, width=2.0, yaw=-0.3)
    # Uniform points in a cube around both boxes; a point is inside a box when its local
    # coordinates are within the half-sizes.
    samples = 400_000
    points = rng.uniform([-4, -2, 16], [5, 3, 25], size=(samples, 3))

    def inside(b: np.ndarray) -> np.ndarray:
        offset = points - b[:3]
        cos, sin = math.cos(b[6]), math.sin(b[6])
        local_x = offset[:, 0] * cos - offset[:, 2] * sin  # heading (cos, 0, -sin)
        local_z = offset[:, 0] * sin + offset[:, 2] * cos
        return (np.abs(local_x) <= b[3] / 2) & (np.abs(offset[:, 1]) <= b[4] / 2) & (
            np.abs(local_z) <= b[5] / 2
        )

    in_a, in_b = inside(a), inside(b)
    estimate = (in_a & in_b).sum() / (in_a | in_b).sum()
    assert 0.2 < estimate < 0.8
    assert iou_3d(a, b) == pytest.approx(estimate, abs=0.01)


# --- properties ------------------------------------------------------------------------------

box_strategy = st.tuples(
    st.floats(-5, 5),
    st.floats(-1, 1),
    st.floats(5, 40),
    st.floats(0.5, 6),
    st.floats(0.5, 3),
    st.floats(0.5, 3),
    st.floats(-math.pi, math.pi),
).map(lambda values: np.array(values, dtype=np.float64))


@settings(max_examples=150, deadline=None)
@given(box_strategy, box_strategy)
def test_iou_is_symmetric_and_bounded(a, b):
    for measure in (bev_iou, iou_3d):
        forward, backward = float(measure(a, b)), float(measure(b, a))
        assert 0.0 <= forward <= 1.0
        assert forward == pytest.approx(backward, abs=1e-9)
    assert iou_3d(a, b) <= 1.0
    assert bev_iou(a, a) == 1.0 and iou_3d(b, b) == 1.0


@settings(max_examples=150, deadline=None)
@given(
    box_strategy,
    box_strategy,
    st.floats(-math.pi, math.pi),
    st.floats(-50, 50),
    st.floats(-3, 3),
    st.floats(-50, 50),
)
def test_iou_is_invariant_to_a_shared_rigid_motion(a, b, angle, dx, dy, dz):
    # Rotate both boxes by `angle` about the camera y axis (KITTI's R_y), then translate.
    cos, sin = math.cos(angle), math.sin(angle)

    def move(b: np.ndarray) -> np.ndarray:
        moved = b.copy()
        moved[0] = cos * b[0] + sin * b[2] + dx
        moved[1] = b[1] + dy
        moved[2] = -sin * b[0] + cos * b[2] + dz
        moved[6] = b[6] + angle  # R_y(angle) R_y(yaw) = R_y(angle + yaw)
        return moved

    assert bev_iou(move(a), move(b)) == pytest.approx(float(bev_iou(a, b)), abs=1e-9)
    assert iou_3d(move(a), move(b)) == pytest.approx(float(iou_3d(a, b)), abs=1e-9)

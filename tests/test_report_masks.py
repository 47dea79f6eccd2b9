"""Rendered instance masks: one ray per pixel block, paper-style colouring, analytic stand-ins."""

from types import SimpleNamespace

import numpy as np
import pytest
import torch

from vsrd.report.build import camera_to_aligned
from vsrd.report.masks import (
    MaskRenderConfig,
    box_silhouette_renderer,
    colour_instance_map,
    colour_label_map,
    mask_figure,
    pixel_rays,
    render_label_map,
    rendered_mask_figure,
    scene_label_renderer,
)
from vsrd.report.palette import instance_colour

WIDTH, HEIGHT = 64, 32
INTRINSICS = np.array([[40.0, 0.0, 32.0], [0.0, 40.0, 16.0], [0.0, 0.0, 1.0]])


def _sphere_renderer(centre: torch.Tensor, radius: float):
    """Stand-in renderer: label 1 for rays passing within ``radius`` of ``centre``."""

    def render(origins, directions):
        offset = centre - origins
        along = (offset * directions).sum(-1, keepdim=True)
        distance = (offset - along * directions).norm(dim=-1)
        return ((distance <= radius) & (along[:, 0] > 0)).to(torch.float64)[:, None]

    return render


def test_pixel_rays_pass_through_the_block_centres():
    origins, directions, grid = pixel_rays(
        torch.tensor(INTRINSICS), torch.eye(4, dtype=torch.float64), (WIDTH, HEIGHT), 4
    )
    assert grid == (8, 16) and origins.shape == directions.shape == (128, 3)
    torch.testing.assert_close(directions.norm(dim=-1), torch.ones(128, dtype=torch.float64))
    pixels = directions @ torch.tensor(INTRINSICS).T
    pixels = pixels[:, :2] / pixels[:, 2:]
    # Row 1, column 2 (index 1 * 16 + 2): pixel centre (2 * 4 + 1.5, 1 * 4 + 1.5).
    torch.testing.assert_close(pixels[18], torch.tensor([9.5, 5.5], dtype=torch.float64))


def test_pixel_rays_are_carried_into_the_render_frame():
    transform = torch.eye(4, dtype=torch.float64)
    transform[:3, :3] = torch.tensor([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])
    transform[:3, 3] = torch.tensor([1.0, 2.0, 3.0])
    plain, plain_directions, _ = pixel_rays(torch.tensor(INTRINSICS), torch.eye(4, dtype=torch.float64), (WIDTH, HEIGHT), 8)
    origins, directions, _ = pixel_rays(torch.tensor(INTRINSICS), transform, (WIDTH, HEIGHT), 8)
    torch.testing.assert_close(directions, plain_directions @ transform[:3, :3].T)
    torch.testing.assert_close(origins, plain + transform[:3, 3])
    with pytest.raises(ValueError, match="downsample"):
        pixel_rays(torch.tensor(INTRINSICS), transform, (WIDTH, HEIGHT), 0)


def test_box_silhouette_matches_the_projected_near_face():
    # A box dead ahead (yaw 0: length along x, width along z): its silhouette is its near face
    # x in [-1, 1], y in [-0.5, 0.5] at z = 9, i.e. u in 32 +- 40/9, v in 16 +- 20/9.
    render = box_silhouette_renderer(
        torch.tensor([[0.0, 0.0, 10.0]]), torch.tensor([[2.0, 1.0, 2.0]]), torch.tensor([0.0])
    )
    origins, directions, grid = pixel_rays(torch.tensor(INTRINSICS), torch.eye(4, dtype=torch.float64), (WIDTH, HEIGHT), 1)
    labels = render_label_map(render, origins, directions, grid, chunk_rays=500)[..., 0].numpy()
    v, u = np.mgrid[0:HEIGHT, 0:WIDTH]
    expected = (np.abs(u - 32) <= 40 / 9) & (np.abs(v - 16) <= 20 / 9)
    assert labels.shape == (HEIGHT, WIDTH)
    assert set(np.unique(labels)) <= {0.0, 1.0}
    np.testing.assert_array_equal(labels.astype(bool), expected)


def test_the_first_box_hit_takes_the_label_and_yaw_turns_the_box():
    near, far = [0.0, 0.0, 5.0], [0.0, 0.0, 10.0]
    render = box_silhouette_renderer(
        torch.tensor([far, near]), torch.tensor([[1.0, 1.0, 1.0], [1.0, 1.0, 1.0]]), torch.tensor([0.0, 0.0])
    )
    origins = torch.zeros(2, 3, dtype=torch.float64)
    directions = torch.tensor([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0]], dtype=torch.float64)
    torch.testing.assert_close(render(origins, directions), torch.tensor([[0.0, 1.0], [0.0, 0.0]], dtype=torch.float64))
    # A 4 m x 0.2 m slab at 10 m: along x it is hit 1.5 m to the side; turned by 90 degrees not.
    side = torch.tensor([[1.5, 0.0, 10.0]], dtype=torch.float64)
    direction = side / side.norm()
    for yaw, hit in ((0.0, 1.0), (np.pi / 2, 0.0)):
        slab = box_silhouette_renderer(torch.tensor([[0.0, 0.0, 10.0]]), torch.tensor([[4.0, 1.0, 0.2]]), torch.tensor([yaw]))
        assert slab(torch.zeros(1, 3, dtype=torch.float64), direction).item() == hit


def test_labels_are_coloured_by_their_weighted_sum():
    labels = torch.tensor([[[0.5, 0.5], [1.0, 0.0], [0.0, 0.0]]], dtype=torch.float64)
    colours = torch.tensor([[255.0, 0.0, 0.0], [0.0, 0.0, 200.0]], dtype=torch.float64)
    picture = colour_label_map(labels, colours)
    assert picture.dtype == np.uint8
    np.testing.assert_array_equal(picture[0], [[128, 0, 100], [255, 0, 0], [0, 0, 0]])


def test_input_masks_use_the_instance_colours_and_skip_others():
    ids = np.zeros((8, 8), dtype=np.int64)
    ids[:4] = 26005
    ids[4:] = 26006
    picture = colour_instance_map(ids, [26005], downsample=2)
    assert picture.shape == (4, 4, 3)
    np.testing.assert_array_equal(picture[:2].reshape(-1, 3), np.tile(instance_colour(26005), (8, 1)))
    assert not picture[2:].any()


def test_rendering_in_the_aligned_frame_matches_rendering_in_the_camera():
    pitch = 0.1
    cos, sin = np.cos(pitch), np.sin(pitch)
    aligned_to_camera = np.array([[1.0, 0.0, 0.0], [0.0, cos, -sin], [0.0, sin, cos]])
    centre_aligned = torch.tensor([0.5, 0.8, 8.0], dtype=torch.float64)
    centre_camera = torch.tensor(aligned_to_camera) @ centre_aligned
    ids = np.zeros((HEIGHT, WIDTH), dtype=np.int64)
    config = MaskRenderConfig(downsample=2, chunk_rays=100, gap=2, upsample=False)
    in_aligned = rendered_mask_figure(_sphere_renderer(centre_aligned, 1.0), [3], ids, INTRINSICS,
                                      camera_to_aligned(aligned_to_camera), config)
    in_camera = rendered_mask_figure(_sphere_renderer(centre_camera, 1.0), [3], ids, INTRINSICS,
                                     np.eye(4), config)
    np.testing.assert_array_equal(in_aligned, in_camera)
    # The sphere's centre projects where the camera-frame point does.
    pixel = INTRINSICS @ centre_camera.numpy()
    u, v = pixel[:2] / pixel[2]
    rendered = in_camera[HEIGHT // 2 + 2 :]
    np.testing.assert_array_equal(rendered[int(v // 2), int(u // 2)], instance_colour(3))


@pytest.mark.parametrize(("upsample", "shape"), [(True, (2 * 30 + 3, 60, 3)), (False, (2 * 6 + 3, 12, 3))])
def test_figure_size(upsample, shape):
    ids = np.zeros((HEIGHT, WIDTH), dtype=np.int64)
    config = MaskRenderConfig(downsample=5, chunk_rays=7, gap=3, upsample=upsample)
    calls = []

    def render(origins, directions):
        calls.append(len(origins))
        return torch.zeros(len(origins), 2, dtype=torch.float64)

    figure = rendered_mask_figure(render, [1, 2], ids, INTRINSICS, np.eye(4), config)
    assert figure.shape == shape and figure.dtype == np.uint8
    assert max(calls) <= 7 and sum(calls) == 6 * 12
    assert (figure[shape[0] // 2 - 1] == 128).all()  # the grey separator


def test_mask_figure_rejects_mismatched_panels():
    with pytest.raises(ValueError, match="differ"):
        mask_figure(np.zeros((2, 3, 3), np.uint8), np.zeros((2, 4, 3), np.uint8), 1)


def test_scene_adapter_passes_options_and_returns_labels():
    seen = {}

    class FakeScene:
        def render(self, origins, directions, **options):
            seen.update(options, dtype=origins.dtype)
            return SimpleNamespace(labels=torch.full((len(origins), 2), 0.25), opacity=None, eikonal=None)

    render = scene_label_renderer(FakeScene(), near=0.0, far=100.0, std=0.1)
    labels = render(torch.zeros(5, 3, dtype=torch.float64), torch.ones(5, 3, dtype=torch.float64))
    assert labels.shape == (5, 2) and labels.dtype == torch.float64
    assert seen["near"] == 0.0 and seen["far"] == 100.0 and seen["std"] == 0.1 and seen["eikonal"] is False

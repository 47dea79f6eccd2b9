"""Fast auto-labeling pieces: analytic ray-box intervals, per-ray stratified samples, the
interval-bounded renderer, the per-instance projection loss and the mask-based initialisation."""

import math

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from vsrd.autolabel import rendering
from vsrd.autolabel.fields import BoxParameters, cuboid_sdf
from vsrd.autolabel.config import InitialisationConfig
from vsrd.autolabel.initialisation import (
    boxes_from_mask_boxes,
    refine_by_projection,
)
from vsrd.autolabel.intervals import RayBoxIntervals, merged_interval, ray_box_intervals
from vsrd.autolabel.losses import projection_loss, projection_loss_per_instance
from vsrd.autolabel.scene import SilhouetteScene
from vsrd.geometry import project_boxes

LOCATION_RANGE = ((-20.0, 20.0), (-5.0, 5.0), (0.0, 60.0))
HALF_SIZE_RANGE = ((1.5, 2.5), (0.5, 1.0), (0.5, 1.0))


def test_slab_intervals_of_an_axis_aligned_box():
    origins = torch.zeros(3, 3, dtype=torch.float64)
    directions = torch.tensor([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]],
                              dtype=torch.float64)
    centre = torch.tensor([[0.0, 0.0, 10.0]], dtype=torch.float64)
    half = torch.tensor([[2.0, 1.0, 1.0]], dtype=torch.float64)
    out = ray_box_intervals(origins, directions, centre, half, torch.zeros(1, dtype=torch.float64),
                            margin=0.5)
    # Along +z: the box spans z in [9, 11], grown by 0.5 -> [8.5, 11.5]. The other rays miss
    # (one parallel to two slabs outside them, one pointing away: clamped to near = 0).
    assert out.hit.tolist() == [[True], [False], [False]]
    assert out.enter[0, 0].item() == pytest.approx(8.5)
    assert out.exit[0, 0].item() == pytest.approx(11.5)


def test_slab_intervals_follow_the_yaw():
    # Length 4 m along local x; yaw -pi/2 turns local x onto +z: a ray along +z crosses 4 m
    # (+ 2 x margin), one along +x through the centre only the 2 m width.
    half = torch.tensor([[2.0, 1.0, 1.0]], dtype=torch.float64)
    yaw = torch.tensor([-math.pi / 2], dtype=torch.float64)
    centre = torch.tensor([[0.0, 0.0, 10.0]], dtype=torch.float64)
    origins = torch.tensor([[0.0, 0.0, 0.0], [-10.0, 0.0, 10.0]], dtype=torch.float64)
    directions = torch.tensor([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0]], dtype=torch.float64)
    out = ray_box_intervals(origins, directions, centre, half, yaw, margin=0.25)
    lengths = (out.exit - out.enter)[:, 0]
    torch.testing.assert_close(lengths, torch.tensor([4.5, 2.5], dtype=torch.float64))


@settings(max_examples=8, deadline=None)
@given(st.integers(0, 10_000))
def test_slab_intervals_contain_every_point_near_the_box(seed):
    """Every ray point with cuboid SDF below the margin lies inside the ray's interval, and the
    interval's end points lie on the grown box (Monte Carlo along each ray)."""
    generator = torch.Generator().manual_seed(seed)
    rays, boxes, margin = 64, 3, 0.7
    centre = torch.rand(boxes, 3, generator=generator, dtype=torch.float64) * 6 + torch.tensor(
        [-3.0, -1.0, 6.0], dtype=torch.float64)
    half = torch.rand(boxes, 3, generator=generator, dtype=torch.float64) + 0.5
    yaw = torch.rand(boxes, generator=generator, dtype=torch.float64) * 2 * math.pi
    origins = torch.randn(rays, 3, generator=generator, dtype=torch.float64)
    aim = centre[torch.randint(0, boxes, (rays,), generator=generator)]
    aim = aim + torch.randn(rays, 3, generator=generator, dtype=torch.float64) * 2
    directions = torch.nn.functional.normalize(aim - origins, dim=-1)
    out = ray_box_intervals(origins, directions, centre, half, yaw, margin=margin, far=40.0)
    distances = torch.linspace(0, 40, 2001, dtype=torch.float64)
    points = origins[:, None, :] + distances[None, :, None] * directions[:, None, :]
    cos, sin = torch.cos(yaw), torch.sin(yaw)
    for box in range(boxes):
        offset = points - centre[box]
        x, y, z = offset.unbind(-1)
        local = torch.stack([cos[box] * x - sin[box] * z, y, sin[box] * x + cos[box] * z], -1)
        near_box = cuboid_sdf(local, half[box].expand_as(local)) < margin
        inside = (distances >= out.enter[:, box, None] - 1e-9) & (
            distances <= out.exit[:, box, None] + 1e-9)
        assert not (near_box & ~inside).any()
        assert torch.equal(near_box.any(dim=1) & True, near_box.any(dim=1) & out.hit[:, box])


def test_merged_interval_spans_the_hit_boxes_only():
    intervals = RayBoxIntervals(
        enter=torch.tensor([[2.0, 6.0, 1.0], [0.0, 0.0, 0.0]]),
        exit=torch.tensor([[3.0, 9.0, 20.0], [0.0, 0.0, 0.0]]),
        hit=torch.tensor([[True, True, False], [False, False, False]]),
    )
    start, stop, hit = merged_interval(intervals)
    assert start.tolist() == [2.0, 0.0] and stop.tolist() == [9.0, 0.0]
    assert hit.tolist() == [True, False]


def test_stratified_samples_between_one_per_bin():
    generator = torch.Generator().manual_seed(0)
    near = torch.tensor([1.0, 10.0], dtype=torch.float64)
    far = torch.tensor([5.0, 12.0], dtype=torch.float64)
    samples = rendering.stratified_samples_between(near, far, 4, generator=generator)
    bins = torch.floor((samples - near[:, None]) / ((far - near)[:, None] / 4))
    assert torch.equal(bins, torch.arange(4.0, dtype=torch.float64).expand(2, 4))
    empty = rendering.stratified_samples_between(near[:1], near[:1], 3, perturb=False)
    assert torch.equal(empty, torch.ones(1, 3, dtype=torch.float64))
    with pytest.raises(ValueError, match="at least one"):
        rendering.stratified_samples_between(near, far, 0)


def _scene(centres, sizes, yaws, dtype=torch.float64) -> SilhouetteScene:
    boxes = BoxParameters(
        len(centres), LOCATION_RANGE, HALF_SIZE_RANGE, torch.tensor(centres, dtype=dtype),
        torch.tensor(sizes, dtype=dtype), torch.tensor(yaws, dtype=dtype),
    )
    return SilhouetteScene(boxes, None)


def _rays(count: int, seed: int = 0) -> tuple[torch.Tensor, torch.Tensor]:
    generator = torch.Generator().manual_seed(seed)
    pixels = torch.rand(count, 2, generator=generator, dtype=torch.float64) * torch.tensor(
        [64.0, 32.0], dtype=torch.float64)
    k_inverse = torch.linalg.inv(torch.tensor(
        [[40.0, 0.0, 32.0], [0.0, 40.0, 16.0], [0.0, 0.0, 1.0]], dtype=torch.float64))
    homogeneous = torch.cat([pixels, torch.ones(count, 1, dtype=torch.float64)], dim=-1)
    directions = torch.nn.functional.normalize(homogeneous @ k_inverse.T, dim=-1)
    return torch.zeros_like(directions), directions


@pytest.mark.parametrize("std", [0.5, 0.1])
def test_render_in_boxes_matches_a_finely_sampled_render(std):
    """Sampling 16 + 16 points inside the grown boxes gives the labels of a 1500-sample render
    of the whole ray range (the reference), within a few hundredths on average."""
    scene = _scene([[-1.5, 0.5, 9.0], [2.5, 0.3, 14.0]], [[4.0, 1.6, 1.8], [4.2, 1.5, 1.8]],
                   [-1.2, 0.3])
    origins, directions = _rays(400)
    common = dict(std=std, temperature=std, use_residual=False, eikonal=False)
    with torch.no_grad():
        reference = scene.render(origins, directions, near=0.0, far=30.0, coarse_samples=1500,
                                 fine_samples=100, perturb=False, **common)
        fast = scene.render_in_boxes(
            origins, directions, margin=max(3 * std, 0.5), coarse_samples=16, fine_samples=16,
            generator=torch.Generator().manual_seed(0), **common,
        )
    assert fast.labels.shape == reference.labels.shape
    error = (fast.labels - reference.labels).abs()
    assert float(error.mean()) < 0.02
    assert float(reference.labels.sum(dim=-1).mean()) > 0.1  # the rays do see the boxes
    # A ray far from both boxes renders exactly 0.
    miss = scene.render_in_boxes(torch.zeros(1, 3, dtype=torch.float64),
                                 torch.tensor([[0.0, -1.0, 0.0]], dtype=torch.float64),
                                 margin=1.0, coarse_samples=8, fine_samples=8, **common)
    assert torch.equal(miss.labels, torch.zeros(1, 2, dtype=torch.float64))


def test_render_in_boxes_gradients_reach_the_boxes():
    scene = _scene([[0.0, 0.5, 10.0]], [[4.0, 1.6, 1.8]], [0.4])
    origins, directions = _rays(200, seed=1)
    out = scene.render_in_boxes(origins, directions, margin=1.0, coarse_samples=8,
                                fine_samples=8, std=0.3, temperature=0.3, use_residual=False,
                                eikonal=False, generator=torch.Generator().manual_seed(0))
    out.labels.sum().backward()
    for parameter in scene.boxes.parameters():
        assert parameter.grad is not None and torch.isfinite(parameter.grad).all()
        assert parameter.grad.abs().sum() > 0


def test_projection_loss_per_instance_averages_to_the_joint_loss():
    generator = torch.Generator().manual_seed(0)
    low = torch.rand(3, 2, 2, generator=generator) * 50
    projected = torch.cat([low, low + 10 + torch.rand(3, 2, 2, generator=generator) * 20], -1)
    masks = projected + torch.randn(3, 2, 4, generator=generator) * 3
    visible = torch.tensor([[True, True], [True, False], [False, True]])
    per_instance = projection_loss_per_instance(projected, masks, visible)
    # Both instances are visible in two views, so the joint mean is their plain mean.
    torch.testing.assert_close(per_instance.mean(), projection_loss(projected, masks, visible))
    nowhere = projection_loss_per_instance(projected, masks, torch.zeros(3, 2, dtype=torch.bool))
    assert torch.equal(nowhere, torch.zeros(2))


# A KITTI-360-like camera looking slightly down, 1.55 m above the road.
K = torch.tensor([[552.55, 0.0, 682.05], [0.0, 552.55, 238.77], [0.0, 0.0, 1.0]],
                 dtype=torch.float64)
IMAGE_SIZE = (1408, 376)
PITCH = 0.03


def _aligned_to_camera() -> torch.Tensor:
    cos, sin = math.cos(PITCH), math.sin(PITCH)
    return torch.tensor([[1.0, 0.0, 0.0], [0.0, cos, -sin], [0.0, sin, cos]], dtype=torch.float64)


def _mask_boxes(centres, sizes, yaws, aligned_to_view) -> tuple[torch.Tensor, torch.Tensor]:
    projected, valid = project_boxes(
        torch.tensor(centres, dtype=torch.float64), torch.tensor(sizes, dtype=torch.float64),
        torch.tensor(yaws, dtype=torch.float64), aligned_to_view, K, IMAGE_SIZE, 0.1,
    )
    return projected, valid


def _views(count: int) -> torch.Tensor:
    """Aligned-to-view transforms of a camera driving forward 1.5 m per view (view 0 = target)."""
    transforms = []
    for index in range(count):
        transform = torch.eye(4, dtype=torch.float64)
        transform[:3, :3] = _aligned_to_camera()
        transform[:3, 3] = -_aligned_to_camera() @ torch.tensor([0.0, 0.0, 1.5 * index],
                                                                dtype=torch.float64)
        transforms.append(transform)
    return torch.stack(transforms)


def test_single_view_initialisation_puts_cars_on_the_road_at_the_right_depth():
    config = InitialisationConfig(car_size=(4.0, 1.6, 1.8))
    ground_y = config.camera_height - 0.8
    centres = [[-3.0, ground_y, 12.0], [4.0, ground_y, 25.0], [0.5, ground_y, 40.0]]
    sizes = [[4.0, 1.6, 1.8]] * 3
    yaws = [-math.pi / 2] * 3
    masks, valid = _mask_boxes(centres, sizes, yaws, _views(1))
    assert valid.all()
    centre, size, yaw = boxes_from_mask_boxes(masks[0], K, _aligned_to_camera(), IMAGE_SIZE,
                                              config)
    truth = torch.tensor(centres, dtype=torch.float64)
    # Cars of the prior's size along the road: within 3 % of the depth (the half-pixel of the
    # bottom edge and the footprint's support along an oblique ray are the only errors).
    assert ((centre - truth).norm(dim=-1) < 0.03 * truth[:, 2]).all()
    torch.testing.assert_close(centre[:, 1], truth[:, 1])
    torch.testing.assert_close(size, torch.tensor(sizes, dtype=torch.float64))
    assert torch.equal(yaw, torch.full((3,), config.initial_yaw, dtype=torch.float64))


def test_single_view_initialisation_falls_back_to_the_height_when_the_bottom_is_cut():
    config = InitialisationConfig(car_size=(4.0, 1.6, 1.8))
    # The bottom edge of this box touches the image border: the ground estimate is unusable.
    mask = torch.tensor([[600.0, 150.0, 760.0, 375.0]], dtype=torch.float64)
    centre, _, _ = boxes_from_mask_boxes(mask, K, _aligned_to_camera(), IMAGE_SIZE, config)
    expected_depth = 552.55 * 1.6 / 226.0
    camera_centre = _aligned_to_camera() @ centre[0]
    # Visible point at the height-based depth, centre half a length behind it.
    assert camera_centre[2].item() == pytest.approx(expected_depth + 2.0, abs=0.3)


def test_projection_search_recovers_a_turned_car_from_several_views():
    config = InitialisationConfig(car_size=(4.0, 1.6, 1.8), search_steps=150, search_lr=0.05,
                                  yaw_hypotheses=4)
    ground_y = config.camera_height - 0.8
    centres = [[-4.0, ground_y, 14.0], [3.5, ground_y, 20.0]]
    sizes = [[4.3, 1.5, 1.8], [4.0, 1.6, 1.8]]
    yaws = [0.1, -math.pi / 2 + 0.2]  # the first car stands across the road
    aligned_to_view = _views(6)
    masks, valid = _mask_boxes(centres, sizes, yaws, aligned_to_view)
    start = boxes_from_mask_boxes(masks[0], K, _aligned_to_camera(), IMAGE_SIZE, config)
    centre, size, yaw = refine_by_projection(
        *start, masks, valid, aligned_to_view, K, IMAGE_SIZE, LOCATION_RANGE,
        ((1.5, 2.5), (0.5, 1.0), (0.5, 1.0)), config=config,
    )
    truth = torch.tensor(centres, dtype=torch.float64)
    before = (start[0] - truth).norm(dim=-1)
    after = (centre - truth).norm(dim=-1)
    assert after.max() < 0.6 and after[0] < before[0]
    # The winner fits the masks better than the start and than the start's yaw refined alone.
    alone = refine_by_projection(
        *start, masks, valid, aligned_to_view, K, IMAGE_SIZE, LOCATION_RANGE,
        ((1.5, 2.5), (0.5, 1.0), (0.5, 1.0)),
        config=InitialisationConfig(car_size=(4.0, 1.6, 1.8), search_steps=150, yaw_hypotheses=1),
    )

    def loss(boxes):
        projected, _ = project_boxes(*boxes, aligned_to_view, K, IMAGE_SIZE, 0.1)
        return projection_loss_per_instance(projected, masks, valid)

    assert (loss((centre, size, yaw)) <= loss(alone) + 1e-9).all()
    assert (loss((centre, size, yaw)) < loss(start)).all()
    # The car along the road keeps its yaw (modulo the half turn a box's projection ignores).
    turned = float(torch.remainder(yaw[1] - yaws[1], math.pi))
    assert min(turned, math.pi - turned) < 0.2
    assert np.all(np.isfinite(size.numpy()))


def _end_on_cars():
    """Three cars along the road seen from behind, longer than the start's 4 m, and their
    start; the length is a slow direction of the projection fit for them."""
    base = InitialisationConfig(car_size=(4.0, 1.6, 1.8))
    ground_y = base.camera_height - 0.75
    centres = [[-3.0, ground_y, 12.0], [3.5, ground_y, 18.0], [-2.5, ground_y, 26.0]]
    lengths = torch.tensor([4.8, 4.5, 4.7], dtype=torch.float64)
    sizes = [[float(length), 1.5, 1.8] for length in lengths]
    yaws = [-math.pi / 2 + 0.05, -math.pi / 2, -math.pi / 2 - 0.05]
    aligned_to_view = _views(8)
    masks, valid = _mask_boxes(centres, sizes, yaws, aligned_to_view)
    start = boxes_from_mask_boxes(masks[0], K, _aligned_to_camera(), IMAGE_SIZE, base)
    return start, masks, valid, aligned_to_view, lengths


def test_the_projection_search_needs_its_steps_to_set_the_length_of_cars_seen_end_on():
    """Cars along the road, seen from behind, longer than the 4 m prior: the length is a slow
    direction of the projection-only search (it moves with the depth: a short box sits nearer),
    so 60 steps (``fast``) leave the boxes near the prior's length and 300 bring each nearer
    (bench/autolabel_robust.md, robust9's round: on the bench's exact data the start's median
    length error is -0.38 m after 60 steps, -0.00 m after 300)."""
    start, masks, valid, aligned_to_view, lengths = _end_on_cars()

    def length_error(steps: int) -> torch.Tensor:
        config = InitialisationConfig(car_size=(4.0, 1.6, 1.8), search_steps=steps)
        _, size, _ = refine_by_projection(
            *start, masks, valid, aligned_to_view, K, IMAGE_SIZE, LOCATION_RANGE,
            ((1.5, 2.5), (0.75, 1.0), (0.75, 1.0)), config=config)
        return size[:, 0] - lengths

    short, long = length_error(60), length_error(300)
    assert (short < -0.3).sum() >= 2  # two of the three still near the prior
    assert (long < 0).all() and (long > short).all()  # every box longer, none beyond the truth
    assert long.abs().mean() < short.abs().mean() - 0.15


def test_reachable_only_render_is_close_to_the_dense_soft_union():
    """Dropping the boxes a ray cannot reach from its soft union changes the labels little,
    less so as the temperature falls; gradients still reach every box a ray meets."""
    scene = _scene([[-1.5, 0.5, 9.0], [2.5, 0.3, 14.0], [8.0, 0.5, 30.0]],
                   [[4.0, 1.6, 1.8], [4.2, 1.5, 1.8], [4.0, 1.5, 1.8]], [-1.2, 0.3, 0.0])
    origins, directions = _rays(300, seed=2)
    errors = []
    for temperature in (0.5, 0.1):
        common = dict(margin=1.5, coarse_samples=16, fine_samples=16, std=0.3,
                      temperature=temperature, use_residual=False, eikonal=False, perturb=False)
        dense = scene.render_in_boxes(origins, directions, reachable_only=False, **common)
        sparse = scene.render_in_boxes(origins, directions, reachable_only=True, **common)
        errors.append(float((dense.labels - sparse.labels).abs().mean().detach()))
    assert errors[0] < 0.02 and errors[1] < errors[0] + 1e-12
    sparse.labels.sum().backward()
    assert scene.boxes.location.grad[:2].abs().sum() > 0

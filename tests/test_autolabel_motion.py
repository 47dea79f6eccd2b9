"""The motion model of moving cars: CTRV poses, ground contact, per-view projection, per-ray
rendering of moved boxes, and the static-or-moving decision on projection-only fits."""

import math

import numpy as np
import pytest
import torch

from vsrd.autolabel.fields import BoxParameters
from vsrd.autolabel.config import MotionConfig
from vsrd.autolabel.motion import (
    MotionParameters,
    boxes_at_views,
    ctrv_poses,
    on_ground,
    project_boxes_per_view,
    ray_box_poses,
    travel_forward,
)
from vsrd.autolabel.motion_decision import (
    choose_motion,
    fit_moving_hypothesis,
    static_projection_loss,
)
from vsrd.autolabel.scene import SilhouetteScene
from vsrd.geometry import box_corners, project_boxes, project_points, rotation_y

LOCATION_RANGE = ((-20.0, 20.0), (-5.0, 5.0), (0.0, 60.0))
HALF_SIZE_RANGE = ((1.5, 2.5), (0.5, 1.0), (0.5, 1.0))
INTRINSICS = torch.tensor([[500.0, 0.0, 320.0], [0.0, 500.0, 120.0], [0.0, 0.0, 1.0]])
IMAGE_SIZE = (640, 240)
CAMERA_HEIGHT = 1.55


def test_ctrv_matches_a_numerically_integrated_turn():
    """Constant speed and yaw rate: the closed form equals many small Euler steps along the
    heading ``(cos psi, 0, -sin psi)``; without a turn it is a straight line."""
    centre = torch.tensor([[1.0, 0.5, 10.0], [0.0, 0.7, 20.0]], dtype=torch.float64)
    yaw = torch.tensor([-math.pi / 2, 0.3], dtype=torch.float64)
    speed = torch.tensor([8.0, -5.0], dtype=torch.float64)
    yaw_rate = torch.tensor([0.4, 0.0], dtype=torch.float64)
    dt = torch.tensor([-1.5, 0.0, 2.0], dtype=torch.float64)
    moved, moved_yaw = ctrv_poses(centre, yaw, speed, yaw_rate, dt)
    for view, duration in enumerate(dt.tolist()):
        steps = 20_000
        tau = duration / steps
        position, heading = centre.clone(), yaw.clone()
        for _ in range(steps):
            middle = heading + yaw_rate * tau / 2
            position = position + torch.stack(
                [speed * tau * torch.cos(middle), torch.zeros(2, dtype=torch.float64),
                 -speed * tau * torch.sin(middle)], dim=-1)
            heading = heading + yaw_rate * tau
        torch.testing.assert_close(moved[view], position, atol=1e-6, rtol=0)
        torch.testing.assert_close(moved_yaw[view], heading)
    # The misreading "heading = (cos, 0, sin)" would send the forward-facing box (yaw -pi/2)
    # backwards: after 2 s at 8 m/s it must be further ahead, not closer.
    assert moved[2, 0, 2] > centre[0, 2] + 10


def test_on_ground_puts_moving_bottoms_on_the_road():
    centre = torch.tensor([[0.0, -3.0, 10.0], [0.0, -3.0, 10.0]])
    size = torch.tensor([[4.0, 1.6, 1.8], [4.0, 1.6, 1.8]])
    grounded = on_ground(centre, size, torch.tensor([True, False]), CAMERA_HEIGHT)
    assert grounded[0, 1] + size[0, 1] / 2 == pytest.approx(CAMERA_HEIGHT)
    assert grounded[1, 1] == -3.0


def _views(count: int, step: float) -> torch.Tensor:
    """Cameras driving forward along +z by ``step`` metres per view (aligned = camera frame)."""
    transforms = torch.eye(4).repeat(count, 1, 1)
    transforms[:, 2, 3] = -step * torch.arange(count, dtype=torch.float32)
    return transforms


def test_projected_corners_at_each_view_time():
    """A car driving ahead at 8 m/s, seen by 5 views 0.1 s apart of a camera driving at
    10 m/s: the projected box of view v equals the projection of the corners moved by
    ``8 * dt_v`` along the heading, computed by hand here; the static box would differ."""
    centre = torch.tensor([[1.5, 0.0, 15.0]])
    size = torch.tensor([[4.2, 1.5, 1.8]])
    yaw = torch.tensor([-math.pi / 2])
    dt = torch.tensor([0.0, -0.2, -0.1, 0.1, 0.2])
    aligned_to_view = _views(5, 1.0)[[0, 0, 0, 0, 0]]
    aligned_to_view[:, 2, 3] = -10.0 * dt
    view_centre, view_yaw = boxes_at_views(
        centre, size, yaw, torch.tensor([8.0]), torch.tensor([0.0]), torch.tensor([True]), dt,
        CAMERA_HEIGHT,
    )
    projected, valid = project_boxes_per_view(
        view_centre, size, view_yaw, aligned_to_view, INTRINSICS, IMAGE_SIZE, 0.1
    )
    assert bool(valid.all())
    bottom = CAMERA_HEIGHT - size[0, 1] / 2
    for view in range(5):
        by_hand = torch.tensor([1.5, bottom, 15.0 + 8.0 * float(dt[view])])
        corners = box_corners(by_hand, size[0], yaw[0]) + aligned_to_view[view, :3, 3]
        pixels = project_points(corners, INTRINSICS)
        expected = torch.cat([pixels.min(dim=0).values, pixels.max(dim=0).values])
        torch.testing.assert_close(projected[view, 0], expected, atol=1e-3, rtol=0)
    static, _ = project_boxes(view_centre[0], size, yaw, aligned_to_view, INTRINSICS,
                              IMAGE_SIZE, 0.1)
    assert (static[1, 0] - projected[1, 0]).abs().max() > 5.0


def test_motion_parameters_keep_static_boxes_still():
    motion = MotionParameters(torch.tensor([True, False]), 30.0, 0.6,
                              initial_speed=torch.tensor([5.0, 5.0]),
                              initial_yaw_rate=torch.tensor([0.1, 0.1]))
    speed, yaw_rate = motion.decode()
    torch.testing.assert_close(speed, torch.tensor([5.0, 0.0]), atol=1e-4, rtol=0)
    torch.testing.assert_close(yaw_rate, torch.tensor([0.1, 0.0]), atol=1e-4, rtol=0)
    (speed.sum() + yaw_rate.sum()).backward()
    assert motion.speed.grad[1] == 0


def test_travel_forward_keeps_the_motion():
    yaw, speed = torch.tensor([0.2, -1.0]), torch.tensor([-4.0, 3.0])
    turned, forward = travel_forward(yaw, speed)
    dt = torch.tensor([1.3])
    zeros = torch.zeros(2)
    a, _ = ctrv_poses(torch.zeros(2, 3), yaw, speed, zeros, dt)
    b, _ = ctrv_poses(torch.zeros(2, 3), turned, forward, zeros, dt)
    torch.testing.assert_close(a, b, atol=1e-5, rtol=0)
    assert bool((forward > 0).all())


def test_rays_see_moved_boxes_at_their_view_time():
    """The renderer with per-ray poses: a ray of view 1 aimed at where the box is at view 1's
    time sees it; aimed at its target-time position it sees nothing; with static poses
    everywhere the render equals the plain render."""
    boxes = BoxParameters(1, LOCATION_RANGE, HALF_SIZE_RANGE, torch.tensor([[0.0, 0.0, 20.0]]),
                          torch.tensor([[4.0, 1.6, 1.8]]), torch.tensor([0.0]))
    scene = SilhouetteScene(boxes, None)
    view_centre = torch.tensor([[[0.0, 0.0, 20.0]], [[8.0, 0.0, 20.0]]])
    view_yaw = torch.zeros(2, 1)
    ray_views = torch.tensor([1, 1, 0])
    origins = torch.zeros(3, 3)
    directions = torch.nn.functional.normalize(
        torch.tensor([[8.0, 0.0, 20.0], [0.0, 0.0, 1.0], [0.0, 0.0, 1.0]]), dim=-1)
    kwargs = dict(margin=0.5, coarse_samples=16, fine_samples=16, std=0.05, temperature=0.1,
                  use_residual=False, eikonal=False, perturb=False)
    moved = scene.render_in_boxes(origins, directions, **kwargs,
                                  poses=ray_box_poses(view_centre, view_yaw, ray_views))
    assert moved.opacity.tolist() == pytest.approx([1.0, 0.0, 1.0], abs=0.02)
    still = ray_box_poses(view_centre[[0, 0]], view_yaw, ray_views)
    plain = scene.render_in_boxes(origins, directions, **kwargs)
    same = scene.render_in_boxes(origins, directions, **kwargs, poses=still)
    torch.testing.assert_close(same.labels, plain.labels)
    grid_same = scene.render(origins, directions, near=0.0, far=40.0, coarse_samples=32,
                             fine_samples=16, std=0.05, temperature=0.1, use_residual=False,
                             eikonal=False, perturb=False, poses=still)
    grid_plain = scene.render(origins, directions, near=0.0, far=40.0, coarse_samples=32,
                              fine_samples=16, std=0.05, temperature=0.1, use_residual=False,
                              eikonal=False, perturb=False)
    torch.testing.assert_close(grid_same.labels, grid_plain.labels)


def _mask_boxes_of(centre, size, yaw, speed, dt, aligned_to_view, moving):
    view_centre, view_yaw = boxes_at_views(centre, size, yaw, speed, torch.zeros_like(speed),
                                           moving, dt, CAMERA_HEIGHT)
    boxes, valid = project_boxes_per_view(view_centre, size, view_yaw, aligned_to_view,
                                          INTRINSICS, IMAGE_SIZE, 0.1)
    return boxes, valid


def test_fit_finds_the_speed_and_the_decision_keeps_parked_cars_parked():
    """Projection-only fits on mask boxes made by projecting two cars (one parked, one driving
    ahead at 9 m/s) into 9 views of a camera driving at 10 m/s: the moving hypothesis of the
    driving car recovers its speed and wins; the parked car stays static (speed 0)."""
    dt = torch.linspace(-0.4, 0.4, 9)
    dt = torch.cat([dt[4:5], dt[:4], dt[5:]])
    aligned_to_view = torch.eye(4).repeat(9, 1, 1)
    aligned_to_view[:, 2, 3] = -10.0 * dt
    size = torch.tensor([[4.2, 1.5, 1.8], [4.4, 1.6, 1.8]])
    truth = torch.tensor([[-4.0, CAMERA_HEIGHT - 0.75, 14.0], [2.0, CAMERA_HEIGHT - 0.8, 18.0]])
    yaw = torch.tensor([-math.pi / 2, -math.pi / 2])
    mask_boxes, visible = _mask_boxes_of(truth, size, yaw, torch.tensor([0.0, 9.0]), dt,
                                         aligned_to_view, torch.tensor([False, True]))
    # Both hypotheses start from a perturbed box (as from a single-view estimate).
    start = truth + torch.tensor([[0.3, 0.0, 1.5], [-0.3, 0.0, -1.5]])
    start_size = torch.tensor([[4.0, 1.6, 1.8], [4.0, 1.6, 1.8]])
    static_fit = (truth.clone(), size.clone(), yaw.clone())
    static_loss = static_projection_loss(*static_fit, mask_boxes, visible, aligned_to_view,
                                         INTRINSICS, IMAGE_SIZE)
    config = MotionConfig(camera_height=CAMERA_HEIGHT)
    *moving_fit, moving_loss = fit_moving_hypothesis(
        start, start_size, yaw, mask_boxes, visible, aligned_to_view, INTRINSICS, IMAGE_SIZE, dt,
        LOCATION_RANGE, HALF_SIZE_RANGE, config=config,
    )
    chosen = choose_motion(static_fit, static_loss, tuple(moving_fit), moving_loss, config)
    assert chosen.moving.tolist() == [False, True]
    assert float(chosen.speed[0]) == 0.0
    yaw_fit, speed_fit = travel_forward(chosen.yaw, chosen.speed)
    assert float(speed_fit[1]) == pytest.approx(9.0, abs=0.7)
    heading = torch.stack([torch.cos(yaw_fit[1]), -torch.sin(yaw_fit[1])])
    assert float(heading[1]) > 0.95  # drives forward (+z)
    assert float(chosen.centre[1, 2]) == pytest.approx(18.0, abs=1.0)


def test_moving_hypothesis_of_a_parked_car_stays_near_zero_speed():
    """A parked car seen by a moving camera: the moving hypothesis itself fits ~0 m/s."""
    dt = torch.tensor([0.0, -0.4, -0.2, 0.2, 0.4])
    aligned_to_view = torch.eye(4).repeat(5, 1, 1)
    aligned_to_view[:, 2, 3] = -10.0 * dt
    size = torch.tensor([[4.2, 1.5, 1.8]])
    truth = torch.tensor([[-4.0, CAMERA_HEIGHT - 0.75, 16.0]])
    yaw = torch.tensor([-math.pi / 2])
    mask_boxes, visible = _mask_boxes_of(truth, size, yaw, torch.zeros(1), dt, aligned_to_view,
                                         torch.tensor([False]))
    *fit, loss = fit_moving_hypothesis(
        truth + torch.tensor([[0.2, 0.0, 1.0]]), size, yaw, mask_boxes, visible, aligned_to_view,
        INTRINSICS, IMAGE_SIZE, dt, LOCATION_RANGE, HALF_SIZE_RANGE,
        config=MotionConfig(camera_height=CAMERA_HEIGHT),
    )
    assert abs(float(fit[3][0])) < 0.7
    assert float(fit[0][0, 2]) == pytest.approx(16.0, abs=0.7)
    assert np.isfinite(float(loss[0]))


def _group_views(dt: torch.Tensor):
    from vsrd.autolabel.views import TargetViews

    count = dt.shape[0]
    return TargetViews(
        frames=tuple(range(10, 10 + count)), instance_ids=(1, 2), intrinsics=INTRINSICS,
        image_size=IMAGE_SIZE, aligned_to_camera=torch.eye(3),
        aligned_to_view=torch.eye(4).repeat(count, 1, 1),
        mask_boxes=torch.zeros(count, 2, 4), mask_visible=torch.ones(count, 2, dtype=torch.bool),
        instance_sdfs=None, timestamps=dt,
    )


def _optimised(moving: bool):
    from vsrd.autolabel.loop import OptimisedBoxes

    return OptimisedBoxes(
        instance_ids=(1, 2),
        centre=np.array([[2.0, CAMERA_HEIGHT - 0.75, 15.0], [-4.0, 0.7, 20.0]]),
        size=np.array([[4.2, 1.5, 1.8], [4.0, 1.6, 1.8]]),
        yaw=np.array([-math.pi / 2, -math.pi / 2]),
        moving=np.array([True, False]) if moving else None,
        speed=np.array([10.0, 0.0]) if moving else None,
        yaw_rate=np.zeros(2) if moving else None,
        view_times=np.array([0.0, -0.2, 0.2]),
    )


def test_per_frame_labels_of_a_moving_box_follow_its_motion():
    """Group frames 0.1 s apart, camera still: the moving box's label moves 1 m along z per
    frame (10 m/s forward), the parked box's label stays; the record carries the motion."""
    from vsrd.autolabel.outputs import group_labels, motion_fields
    from vsrd.autolabel.scoring import project_group

    views = _group_views(torch.tensor([-0.1, 0.0, 0.1]))
    boxes = _optimised(moving=True)
    projection = project_group(boxes, views, 0.1)
    labels = group_labels(boxes, np.ones(2), views, projection)
    moving_z = [labels[frame][0].location[2] for frame in (10, 11, 12)]
    parked_z = [labels[frame][1].location[2] for frame in (10, 11, 12)]
    assert moving_z == pytest.approx([14.0, 15.0, 16.0], abs=1e-5)
    assert parked_z == pytest.approx([20.0, 20.0, 20.0], abs=1e-9)
    assert projection.boxes2d[0, 0, 0] != projection.boxes2d[2, 0, 0]  # the 2D box moves too
    static = project_group(_optimised(moving=False), views, 0.1)
    torch.testing.assert_close(static.boxes2d[0], static.boxes2d[2])
    fields = motion_fields(boxes, torch.eye(4, dtype=torch.float64))
    assert fields[0]["moving"] and fields[0]["speed"] == 10.0 and not fields[1]["moving"]
    track = np.array(fields[0]["track_camera"])
    np.testing.assert_allclose(track[:, 2], [13.0, 15.0, 17.0], atol=1e-6)
    assert "track_camera" not in fields[1]


from box_scene import one_thread, scene  # noqa: E402,F401  (fixtures)


@pytest.mark.parametrize("loop", ["paper", "fast"])
def test_parked_cars_stay_parked_on_a_static_scene(scene, loop):  # noqa: F811
    """The hand-made static box scene (exact silhouettes, camera driving 0.4 m per frame)
    labeled with the motion model on: every box is decided static, its speed and yaw rate are
    exactly 0 and its labels do not drift between the group's frames."""
    import dataclasses

    from vsrd.autolabel.config import FastConfig
    from vsrd.autolabel.loop import optimise_target
    from vsrd.autolabel.views import load_views

    sequence, config, targets = scene
    target = targets[0]
    config = config.with_steps(30).with_motion(True)
    if loop == "fast":
        config = dataclasses.replace(config, fast=FastConfig())
    views = load_views(sequence, target, target.view_frames, config.targets)
    assert views.timestamps is not None and float(views.timestamps.abs().max()) > 0.3
    result = optimise_target(views, config)
    assert result.moving is not None and not result.moving.any()
    assert (result.speed == 0).all() and (result.yaw_rate == 0).all()

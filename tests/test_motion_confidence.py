"""Confidence of moving boxes: the ground-contact depth factor falls with distance and with a
poor fit of the bottom edges across views; static boxes keep the paper confidence."""

import numpy as np
import pytest
import torch

from vsrd.autolabel.motion import ctrv_poses, project_boxes_per_view
from vsrd.autolabel.motion_confidence import ground_contact_factor, moving_confidence

INTRINSICS = torch.tensor([[500.0, 0.0, 320.0], [0.0, 500.0, 120.0], [0.0, 0.0, 1.0]])
IMAGE_SIZE = (640, 240)
CAMERA_HEIGHT = 1.55
SIZE = torch.tensor([[4.0, 1.5, 1.8]])


def factor_of(depth: float, yaw: float, bottom_shift_px: float = 0.0, views: int = 5) -> float:
    """Factor of one car on the road ``depth`` m ahead, driving along its heading at 5 m/s, seen
    by a still camera; the mask boxes are the box's own projections with their bottom edges
    moved by ``bottom_shift_px`` in alternate views (a fit that disagrees across views)."""
    centre = torch.tensor([[0.0, CAMERA_HEIGHT - 0.75, depth]])
    dt = torch.linspace(-0.4, 0.4, views)
    view_centre, view_yaw = ctrv_poses(centre, torch.tensor([yaw]), torch.tensor([5.0]),
                                       torch.zeros(1), dt)
    aligned_to_view = torch.eye(4).expand(views, 4, 4)
    projected, valid = project_boxes_per_view(view_centre, SIZE, view_yaw, aligned_to_view,
                                              INTRINSICS, IMAGE_SIZE, 0.1)
    masks = projected.clone()
    masks[::2, :, 3] -= bottom_shift_px
    factor = ground_contact_factor(view_centre, SIZE, view_yaw, projected, valid, masks,
                                   torch.ones(views, 1, dtype=torch.bool), aligned_to_view,
                                   INTRINSICS, IMAGE_SIZE[1], CAMERA_HEIGHT, 1.0)
    return float(factor[0])


def test_factor_matches_the_ground_contact_depth_error():
    """A car ahead (length along the ray) at 20 m: sigma = Z^2 / (f h) * 1 px = 400 / 775 m,
    factor (l - sigma) / (l + sigma) (the views' depths differ by at most 2 m: median ~ 20 m)."""
    sigma = 20.0**2 / (500.0 * CAMERA_HEIGHT)
    assert factor_of(20.0, -np.pi / 2) == pytest.approx((4.0 - sigma) / (4.0 + sigma), abs=0.01)


def test_far_cars_and_crossing_cars_rank_lower():
    near, far = factor_of(10.0, -np.pi / 2), factor_of(40.0, -np.pi / 2)
    crossing = factor_of(20.0, 0.0)
    ahead = factor_of(20.0, -np.pi / 2)
    assert near > 0.85 and far < 0.4 and near > ahead > far
    # Crossing: only the width (1.8 m) lies along the ray, so the same depth error costs more.
    assert crossing < ahead


def test_factor_falls_when_the_views_disagree():
    """The same car, bottom edges off by 4 px in alternate views: a poor fit across views."""
    good, poor = factor_of(15.0, -np.pi / 2), factor_of(15.0, -np.pi / 2, bottom_shift_px=4.0)
    assert poor < 0.75 * good


def test_masks_cut_by_the_image_bottom_do_not_count():
    """A car so near that its mask touches the image bottom: no view counts, factor 1."""
    assert factor_of(3.0, -np.pi / 2) == 1.0


def test_static_boxes_keep_the_paper_confidence():
    confidence = np.array([0.9, 0.8, 0.7])
    moving = np.array([True, False, False])
    result = moving_confidence(confidence, moving, np.array([0.5, 0.1, 0.1]))
    np.testing.assert_allclose(result, [0.45, 0.8, 0.7])
    np.testing.assert_array_equal(moving_confidence(confidence, None, np.zeros(3)), confidence)


def test_decision_compares_moving_with_a_parked_car_on_the_ground():
    """decide_motion on hand-built views (a camera driving at 10 m/s; one parked car, one car
    driving ahead at 9 m/s) whose free static start is poor (3 m off in depth, as a truncated
    or far car's can be): the grounded static hypothesis explains the parked car as well as
    the moving one does, so it stays parked; the driving car is still called moving."""
    import dataclasses

    from driving_scene import driving_scene

    from vsrd.autolabel.config import MotionConfig, fast_preset
    from vsrd.autolabel.motion_decision import decide_motion

    scene = driving_scene()
    views, truth, size, yaw = scene.views, scene.truth, scene.size, scene.yaw
    poor_static = (truth + torch.tensor([[0.0, -0.3, -3.0], [0.0, 0.0, -3.0]]), size, yaw)
    base = fast_preset()
    chosen = {}
    for grounded in (False, True):
        config = dataclasses.replace(base, motion=MotionConfig(camera_height=CAMERA_HEIGHT,
                                                               grounded_static=grounded))
        chosen[grounded] = decide_motion(poor_static, views, config, True)
    assert chosen[True].moving.tolist() == [False, True]
    assert float(chosen[True].speed[0]) == 0.0
    # The evidence: the grounded static loss of the parked car is near its moving loss and far
    # below the poor free static fit; the driving car's static loss stays well above its moving one.
    assert float(chosen[True].static_loss[0]) < 0.5 * float(chosen[False].static_loss[0])
    assert float(chosen[True].static_loss[0]) < float(chosen[True].moving_loss[0]) + 0.5
    assert float(chosen[True].static_loss[1]) > 3 * float(chosen[True].moving_loss[1])


def test_decision_fits_wheel_contact_masks_with_the_wheel_contact_projection():
    """Mask boxes made as a car's mask has them (body above 0.25 m, wheel contacts inset from
    the ends; :func:`vsrd.autolabel.robust.project_mask_boxes`) of a car driving ahead at 9 m/s:
    with ``robust.ground_clearance`` the decision's moving fit uses the same projection and puts
    the car at its true depth; without it the box's end is fitted to the wheel contact and the
    box lands further away."""
    import dataclasses
    import math

    from vsrd.autolabel.config import MotionConfig, RobustConfig, fast_preset
    from vsrd.autolabel.motion import boxes_at_views
    from vsrd.autolabel.motion_decision import decide_motion
    from vsrd.autolabel.robust import project_mask_boxes
    from vsrd.autolabel.views import TargetViews

    dt = torch.tensor([0.0, -0.4, -0.3, -0.2, -0.1, 0.1, 0.2, 0.3, 0.4])
    aligned_to_view = torch.eye(4).repeat(9, 1, 1)
    aligned_to_view[:, 2, 3] = -10.0 * dt
    size = torch.tensor([[4.4, 1.6, 1.8]])
    truth = torch.tensor([[0.5, CAMERA_HEIGHT - 0.8, 10.0]])
    yaw = torch.tensor([-math.pi / 2])
    robust = RobustConfig(ground_clearance=0.25)
    view_centre, view_yaw = boxes_at_views(truth, size, yaw, torch.tensor([9.0]), torch.zeros(1),
                                           torch.tensor([True]), dt, CAMERA_HEIGHT)
    mask_boxes, visible = project_mask_boxes(view_centre, size, view_yaw, aligned_to_view,
                                             INTRINSICS, IMAGE_SIZE, 0.1, robust)
    views = TargetViews(frames=tuple(range(9)), instance_ids=(1,), intrinsics=INTRINSICS,
                        image_size=IMAGE_SIZE, aligned_to_camera=torch.eye(3),
                        aligned_to_view=aligned_to_view, mask_boxes=mask_boxes,
                        mask_visible=visible, instance_sdfs=None, timestamps=dt)
    static = (truth + torch.tensor([[0.0, 0.0, 5.0]]), size, yaw)
    depth_error = {}
    for clearance in (0.0, 0.25):
        config = dataclasses.replace(
            fast_preset(), motion=MotionConfig(camera_height=CAMERA_HEIGHT),
            robust=RobustConfig(ground_clearance=clearance))
        chosen = decide_motion(static, views, config, True)
        assert chosen.moving.tolist() == [True]
        depth_error[clearance] = float(chosen.centre[0, 2] - truth[0, 2])
    assert abs(depth_error[0.25]) < 0.25
    assert depth_error[0.0] > depth_error[0.25] + 0.2


def test_the_scoring_hook_scales_only_moving_boxes():
    """ground_contact_confidence on the scoring route's objects (project_group): a far moving
    car's confidence falls, a parked car's stays the paper value, and the paper option leaves
    both alone (run.py applies the hook only for confidence="ground-contact")."""
    import dataclasses
    import math

    from vsrd.autolabel.config import MotionConfig
    from vsrd.autolabel.loop import OptimisedBoxes
    from vsrd.autolabel.motion_confidence import ground_contact_confidence
    from vsrd.autolabel.scoring import project_group
    from vsrd.autolabel.views import TargetViews

    dt = torch.tensor([0.0, -0.2, 0.2])
    boxes = OptimisedBoxes(
        instance_ids=(1, 2),
        centre=np.array([[2.0, CAMERA_HEIGHT - 0.75, 40.0], [-4.0, CAMERA_HEIGHT - 0.75, 40.0]]),
        size=np.array([[4.2, 1.5, 1.8], [4.2, 1.5, 1.8]]),
        yaw=np.array([-math.pi / 2, -math.pi / 2]),
        moving=np.array([True, False]), speed=np.array([8.0, 0.0]), yaw_rate=np.zeros(2),
        view_times=dt.numpy(),
    )
    empty = TargetViews(frames=(10, 9, 11), instance_ids=(1, 2), intrinsics=INTRINSICS,
                        image_size=IMAGE_SIZE, aligned_to_camera=torch.eye(3),
                        aligned_to_view=torch.eye(4).repeat(3, 1, 1),
                        mask_boxes=torch.zeros(3, 2, 4),
                        mask_visible=torch.ones(3, 2, dtype=torch.bool), instance_sdfs=None,
                        timestamps=dt)
    masks = project_group(boxes, empty, 0.1).boxes2d
    views = dataclasses.replace(empty, mask_boxes=masks)
    projection = project_group(boxes, views, 0.1)
    paper = np.array([0.9, 0.9])
    scaled = ground_contact_confidence(paper, boxes, projection, views,
                                       MotionConfig(camera_height=CAMERA_HEIGHT))
    assert scaled[0] < 0.5 * paper[0]
    assert scaled[1] == paper[1]

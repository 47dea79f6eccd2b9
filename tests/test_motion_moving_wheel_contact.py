"""MotionConfig.moving_ground_clearance: wheel contacts for the boxes the decision calls moving
only; boxes kept static keep the plain projection."""

from __future__ import annotations

import dataclasses
import functools

import torch
from driving_scene import CAMERA_HEIGHT, IMAGE_SIZE, INTRINSICS, driving_scene

from vsrd.autolabel.components import ViewBoxes, project_view_boxes
from vsrd.autolabel.config import MotionConfig, RobustConfig, fast_preset
from vsrd.autolabel.loop import optimise_target, project_for_masks
from vsrd.autolabel.robust import project_mask_boxes

CLEARANCE = 0.25


def _scene():
    """:func:`driving_scene` whose masks' 2D boxes are those of body and wheel contacts (0.25 m
    clearance), as a real car's mask is: views, truth, view centres, size, view yaws."""
    scene = driving_scene(functools.partial(project_mask_boxes,
                                            config=RobustConfig(ground_clearance=CLEARANCE)))
    return scene.views, scene.truth, scene.view_centre, scene.size, scene.view_yaw


def _config(clearance: float):
    base = fast_preset()
    return dataclasses.replace(
        base, motion=MotionConfig(camera_height=CAMERA_HEIGHT, moving_ground_clearance=clearance),
        losses=dataclasses.replace(base.losses, use_silhouette=False)).with_steps(150)


def test_only_moving_boxes_are_projected_with_wheel_contacts():
    views, _, view_centre, size, view_yaw = _scene()
    boxes = ViewBoxes(view_centre, size, view_yaw)
    moving = torch.tensor([False, True])
    plain, _ = project_view_boxes(boxes, views, 0.1)
    wheels, _ = project_mask_boxes(view_centre, size, view_yaw, views.aligned_to_view,
                                   INTRINSICS, IMAGE_SIZE, 0.1,
                                   RobustConfig(ground_clearance=CLEARANCE))
    mixed, _ = project_for_masks(boxes, views, _config(CLEARANCE), moving)
    torch.testing.assert_close(mixed[:, 0], plain[:, 0])  # parked: today's projection
    torch.testing.assert_close(mixed[:, 1], wheels[:, 1])  # moving: body and wheel contacts
    assert bool((wheels[:, 1, 3] < plain[:, 1, 3] - 1.0).all())  # the bottom is higher
    # Off (the default) or without moving boxes: the plain projection for every box.
    off, _ = project_for_masks(boxes, views, _config(0.0), moving)
    torch.testing.assert_close(off, plain)
    none_moving, _ = project_for_masks(boxes, views, _config(CLEARANCE), torch.tensor([False, False]))
    torch.testing.assert_close(none_moving, plain)


def test_the_moving_car_is_placed_at_its_depth_and_the_parked_car_is_unchanged():
    views, truth, _, _, _ = _scene()
    results = {clearance: optimise_target(views, _config(clearance)) for clearance in (0.0, CLEARANCE)}
    for result in results.values():
        assert result.moving.tolist() == [False, True]
    error = {c: abs(float(r.centre[1, 2]) - float(truth[1, 2])) for c, r in results.items()}
    # The plain projection reads the mask bottom as the box's end and puts the car too far.
    assert error[CLEARANCE] < 0.5 * error[0.0]
    assert error[CLEARANCE] < 0.3
    # The parked car's fit is exactly today's.
    torch.testing.assert_close(torch.from_numpy(results[CLEARANCE].centre[0]),
                               torch.from_numpy(results[0.0].centre[0]))


def test_fast_has_wheel_contacts_for_moving_boxes_and_paper_with_motion_does_not():
    from vsrd.autolabel.config import paper_preset

    assert fast_preset().motion.moving_ground_clearance == CLEARANCE
    assert paper_preset().motion is None  # paper stays the released code's static model
    assert paper_preset().with_motion(True).motion.moving_ground_clearance == 0.0

"""The decision's moving fit and its parked-on-the-ground fit in one batched run
(motion_decision.fit_ground_hypotheses) equal the two runs made one after the other."""

from __future__ import annotations

import dataclasses
import math

import torch

from vsrd.autolabel.config import MotionConfig
from vsrd.autolabel.motion import boxes_at_views, project_boxes_per_view
from vsrd.autolabel.motion_decision import fit_ground_hypotheses, fit_moving_hypothesis

LOCATION_RANGE = ((-20.0, 20.0), (-5.0, 5.0), (0.0, 60.0))
HALF_SIZE_RANGE = ((1.5, 2.5), (0.5, 1.0), (0.5, 1.0))
INTRINSICS = torch.tensor([[500.0, 0.0, 320.0], [0.0, 500.0, 120.0], [0.0, 0.0, 1.0]])
IMAGE_SIZE = (640, 240)
CAMERA_HEIGHT = 1.55


def _problem():
    dt = torch.tensor([0.0, -0.4, -0.2, 0.2, 0.4])
    aligned_to_view = torch.eye(4).repeat(5, 1, 1)
    aligned_to_view[:, 2, 3] = -10.0 * dt
    size = torch.tensor([[4.2, 1.5, 1.8], [4.4, 1.6, 1.8], [4.0, 1.5, 1.7]])
    truth = torch.tensor([[-4.0, CAMERA_HEIGHT - 0.75, 14.0], [2.0, CAMERA_HEIGHT - 0.8, 18.0],
                          [6.0, CAMERA_HEIGHT - 0.75, 25.0]])
    yaw = torch.tensor([-math.pi / 2, -math.pi / 2, 0.4])
    speed = torch.tensor([0.0, 9.0, -4.0])
    view_centre, view_yaw = boxes_at_views(truth, size, yaw, speed, torch.zeros(3),
                                           torch.ones(3, dtype=torch.bool), dt, CAMERA_HEIGHT)
    mask_boxes, visible = project_boxes_per_view(view_centre, size, view_yaw, aligned_to_view,
                                                 INTRINSICS, IMAGE_SIZE, 0.1)
    start = truth + torch.tensor([[0.3, 0.0, 1.5], [-0.3, 0.0, -1.5], [0.2, 0.0, 1.0]])
    return (start, torch.tensor([[4.0, 1.6, 1.8]]).repeat(3, 1), yaw, mask_boxes, visible,
            aligned_to_view, INTRINSICS, IMAGE_SIZE, dt, LOCATION_RANGE, HALF_SIZE_RANGE)


def test_one_batched_run_equals_the_moving_and_the_held_runs():
    problem = _problem()
    config = MotionConfig(camera_height=CAMERA_HEIGHT, search_steps=60)
    moving, held = fit_ground_hypotheses(*problem, (False, True), config=config)
    alone = fit_moving_hypothesis(*problem, config=config)
    parked = fit_moving_hypothesis(*problem, config=dataclasses.replace(
        config, max_speed=0.0, max_yaw_rate=0.0))
    for mine, theirs in zip(moving, alone):
        torch.testing.assert_close(mine, theirs, rtol=1e-5, atol=1e-5)
    for mine, theirs in zip(held, parked):
        torch.testing.assert_close(mine, theirs, rtol=1e-5, atol=1e-5)
    assert bool((held[3] == 0).all()) and bool((held[4] == 0).all())
    assert float(moving[3].abs().max()) > 2.0  # the free copy did move
    # Held parked, the driving car cannot explain its masks as well as when it moves.
    assert float(held[5][1]) > float(moving[5][1])

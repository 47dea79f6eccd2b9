"""``MotionConfig.turn_min_gain``: a moving box keeps a free yaw rate only where turning pays."""

from __future__ import annotations

import dataclasses
import math

import torch
from driving_scene import CAMERA_HEIGHT, views_of_cars

from vsrd.autolabel.config import MotionConfig, fast_preset
from vsrd.autolabel.motion import MotionParameters
from vsrd.autolabel.motion_decision import motion_start


def _two_moving_cars():
    """The camera drives forward at 10 m/s; car 1 drives straight ahead at 8 m/s (4 m left, 16 m
    ahead), car 2 turns at 0.35 rad/s at 6 m/s (4 m right, 20 m ahead). Nine views from -0.8 s to
    +0.8 s; masks = the boxes' own 2D boxes."""
    dt = torch.tensor([0.0, -0.8, -0.6, -0.4, -0.2, 0.2, 0.4, 0.6, 0.8])
    size = torch.tensor([[4.2, 1.5, 1.8], [4.4, 1.6, 1.8]])
    truth = torch.tensor([[-4.0, CAMERA_HEIGHT - 0.75, 16.0], [4.0, CAMERA_HEIGHT - 0.8, 20.0]])
    yaw = torch.tensor([-math.pi / 2, -math.pi / 2 + 0.3])
    views, _, _ = views_of_cars(truth, size, yaw, torch.tensor([8.0, 6.0]),
                                torch.tensor([0.0, 0.35]), torch.ones(2, dtype=torch.bool), dt)
    return views, (truth, size, yaw)


def _start(turn_min_gain: float):
    views, start = _two_moving_cars()
    torch.manual_seed(0)
    config = dataclasses.replace(fast_preset(), motion=MotionConfig(
        camera_height=CAMERA_HEIGHT, turn_min_gain=turn_min_gain))
    return motion_start(start, views, config, start_is_static_fit=False)[1]


def test_the_straight_car_drives_straight_and_the_turning_car_keeps_its_turn():
    off, on = _start(0.0), _start(0.3)
    assert off.moving.tolist() == [True, True] and on.moving.tolist() == [True, True]
    assert off.turning.tolist() == [True, True]
    assert on.turning.tolist() == [False, True]
    speed, yaw_rate = on.decode()
    assert float(yaw_rate[0]) == 0.0 and 6.0 < float(speed[0].abs()) < 10.0
    assert 0.2 < float(yaw_rate[1].abs()) < 0.48
    # The straight car cannot turn in the loop, whatever its raw yaw rate becomes.
    with torch.no_grad():
        on.yaw_rate.fill_(2.0)
    assert float(on.decode()[1][0]) == 0.0


def test_turning_flags_default_to_all_turning():
    motion = MotionParameters(torch.tensor([True, False]), 30.0, 0.6)
    assert motion.turning.tolist() == [True, True]
    with torch.no_grad():
        motion.yaw_rate.fill_(1.0)
    assert float(motion.decode()[1][0].detach()) > 0.4

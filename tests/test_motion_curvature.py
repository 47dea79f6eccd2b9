"""``MotionConfig.max_curvature``: the turn is a curvature, so a car cannot turn in place."""

import dataclasses

import torch

from vsrd.autolabel.config import MotionConfig
from vsrd.autolabel.motion import MotionParameters
from vsrd.autolabel.motion_decision import select_moving


def test_a_parked_box_cannot_turn_whatever_its_raw_turn():
    motion = MotionParameters(torch.ones(2, dtype=torch.bool), 30.0, 0.6, max_curvature=0.2)
    with torch.no_grad():
        motion.speed.zero_()  # speed 0 ...
        motion.yaw_rate.fill_(5.0)  # ... and the largest raw turn
    speed, yaw_rate = motion.decode()
    assert speed.abs().max() == 0.0 and yaw_rate.abs().max() == 0.0
    # Without the curvature the same raw turn spins the parked box at the bound.
    spinning = MotionParameters(torch.ones(2, dtype=torch.bool), 30.0, 0.6)
    with torch.no_grad():
        spinning.yaw_rate.fill_(5.0)
    assert float(spinning.decode()[1].detach().min()) > 0.59


def test_the_turning_car_keeps_its_turn_above_the_yaw_rate_bound():
    """The bench's turning car: 4.6 m/s at -0.63 rad/s (curvature 0.137 1/m, 7.3 m radius); the
    yaw-rate bound 0.6 rad/s cannot hold it, the curvature bound 0.2 1/m can."""
    speed, yaw_rate = torch.tensor([4.6, -4.6]), torch.tensor([-0.63, 0.63])
    curved = MotionParameters(torch.ones(2, dtype=torch.bool), 30.0, 0.6, initial_speed=speed,
                              initial_yaw_rate=yaw_rate, max_curvature=0.2)
    decoded_speed, decoded_yaw_rate = curved.decode()
    torch.testing.assert_close(decoded_speed, speed, atol=1e-3, rtol=0)
    torch.testing.assert_close(decoded_yaw_rate, yaw_rate, atol=1e-3, rtol=0)
    bounded = MotionParameters(torch.ones(2, dtype=torch.bool), 30.0, 0.6, initial_speed=speed,
                               initial_yaw_rate=yaw_rate)
    assert float(bounded.decode()[1].abs().max()) < 0.6
    # Static boxes stay still with the curvature too.
    still = MotionParameters(torch.tensor([True, False]), 30.0, 0.6, initial_speed=speed,
                             initial_yaw_rate=yaw_rate, max_curvature=0.2)
    assert still.decode()[1][1] == 0.0 and still.decode()[0][1] == 0.0


def test_the_saturation_rule_reads_the_curvature_with_a_curvature_bound():
    static_loss, moving_loss = torch.full((3,), 10.0), torch.full((3,), 1.0)
    # the turning car (0.137 1/m), the demo's parked car's fit (2.79 m/s, -0.55 rad/s: 0.197 1/m),
    # a fast car turning gently at 0.55 rad/s (12 m/s: 0.046 1/m)
    speed, yaw_rate = torch.tensor([4.6, 2.79, 12.0]), torch.tensor([-0.63, -0.55, 0.55])
    config = MotionConfig(max_curvature=0.2)  # saturated at 0.8 * 0.2 = 0.16 1/m
    assert select_moving(static_loss, moving_loss, speed, config, yaw_rate).tolist() == [
        True, False, True]
    # The yaw-rate rule holds all three static (|omega| >= 0.48 rad/s).
    assert not select_moving(static_loss, moving_loss, speed, MotionConfig(), yaw_rate).any()
    off = dataclasses.replace(config, saturated_yaw_rate=0.0)
    assert select_moving(static_loss, moving_loss, speed, off, yaw_rate).all()

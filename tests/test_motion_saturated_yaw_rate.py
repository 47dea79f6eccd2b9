"""``MotionConfig.saturated_yaw_rate``: a moving hypothesis turning at its model's bound stays static."""

import torch

from vsrd.autolabel.config import MotionConfig
from vsrd.autolabel.motion_decision import choose_motion, select_moving


def test_a_turn_at_the_bound_is_not_called_moving():
    static_loss, moving_loss = torch.full((4,), 10.0), torch.full((4,), 1.0)  # all clearly better
    speed = torch.tensor([8.0, 2.5, 2.5, 6.0])
    yaw_rate = torch.tensor([0.0, -0.55, 0.31, 0.47])  # bound 0.6 rad/s; 0.8 of it is 0.48
    config = MotionConfig()  # the default: saturated_yaw_rate=0.8
    assert select_moving(static_loss, moving_loss, speed, config, yaw_rate).tolist() == [
        True, False, True, True]
    # Off, or without the yaw rates: the plain rule.
    off = MotionConfig(saturated_yaw_rate=0.0)
    assert select_moving(static_loss, moving_loss, speed, off, yaw_rate).all()
    assert select_moving(static_loss, moving_loss, speed, config).all()
    # The share scales with the bound.
    wide = MotionConfig(max_yaw_rate=1.2)
    assert select_moving(static_loss, moving_loss, speed, wide, yaw_rate).all()


def test_the_rejected_box_keeps_its_static_hypothesis_at_zero_speed():
    static = (torch.zeros(2, 3), torch.ones(2, 3), torch.zeros(2))
    moving = (torch.full((2, 3), 5.0), torch.ones(2, 3), torch.ones(2), torch.full((2,), 2.5),
              torch.tensor([0.1, -0.59]))
    chosen = choose_motion(static, torch.full((2,), 10.0), moving, torch.full((2,), 1.0),
                           MotionConfig())
    assert chosen.moving.tolist() == [True, False]
    assert chosen.speed.tolist() == [2.5, 0.0] and chosen.yaw_rate[1] == 0.0
    assert chosen.centre[1].tolist() == [0.0, 0.0, 0.0]

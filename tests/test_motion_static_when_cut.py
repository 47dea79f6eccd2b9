"""``MotionConfig.static_when_cut``: a box cut by the image border in the target view stays static."""

import torch

from vsrd.autolabel.config import MotionConfig
from vsrd.autolabel.motion_decision import choose_motion, cut_by_image_border


def test_cut_boxes_are_those_reaching_a_border():
    boxes = torch.tensor([[0.5, 40, 60, 80], [20, 40, 60, 80], [20, 40, 199, 80], [20, 40, 60, 99]])
    assert cut_by_image_border(boxes, (200, 100)).tolist() == [True, False, True, True]


def test_an_ineligible_box_keeps_its_static_hypothesis():
    static = (torch.zeros(2, 3), torch.ones(2, 3), torch.zeros(2))
    moving = (torch.full((2, 3), 5.0), torch.ones(2, 3), torch.ones(2), torch.full((2,), 8.0),
              torch.zeros(2))
    losses = (torch.tensor([10.0, 10.0]), torch.tensor([1.0, 1.0]))  # both clearly moving
    free = choose_motion(static, *losses[:1], moving, losses[1], MotionConfig())
    held = choose_motion(static, losses[0], moving, losses[1], MotionConfig(),
                         eligible=torch.tensor([True, False]))
    assert free.moving.tolist() == [True, True]
    assert held.moving.tolist() == [True, False]
    assert held.speed.tolist() == [8.0, 0.0] and held.centre[1].tolist() == [0.0, 0.0, 0.0]

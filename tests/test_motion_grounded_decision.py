"""``MotionConfig.decision_static="grounded"``: the moving hypothesis must beat the static fit
on the ground, not a free static fit that trades the car's motion for a wrong depth."""

from __future__ import annotations

import dataclasses
import math

import torch
from driving_scene import CAMERA_HEIGHT, views_of_cars

from vsrd.autolabel.config import MotionConfig, fast_preset
from vsrd.autolabel.motion_decision import decide_motion


def _slow_oncoming_scene():
    """The camera drives forward at 10 m/s; a van comes the other way at 2.4 m/s, 3.5 m left,
    20 m ahead; a car is parked 4 m right at the same depth. Nine views from -0.8 s to +0.8 s
    (view 0 at 0 s); masks = the boxes' own 2D boxes."""
    dt = torch.tensor([0.0, -0.8, -0.6, -0.4, -0.2, 0.2, 0.4, 0.6, 0.8])
    size = torch.tensor([[4.6, 2.0, 1.9], [4.2, 1.5, 1.8]])
    truth = torch.tensor([[-3.5, CAMERA_HEIGHT - 1.0, 20.0], [4.0, CAMERA_HEIGHT - 0.75, 20.0]])
    yaw = torch.tensor([math.pi / 2, -math.pi / 2])  # the van heads towards the camera
    views, _, _ = views_of_cars(truth, size, yaw, torch.tensor([2.4, 0.0]), torch.zeros(2),
                                torch.tensor([True, False]), dt)
    return views, (truth, size, yaw)


def _decide(decision_static: str):
    views, start = _slow_oncoming_scene()
    torch.manual_seed(0)
    config = dataclasses.replace(fast_preset(), motion=MotionConfig(
        camera_height=CAMERA_HEIGHT, decision_static=decision_static))
    return decide_motion(start, views, config, start_is_static_fit=False)


def test_the_slow_oncoming_car_is_moving_against_the_grounded_static_fit():
    best, grounded = _decide("best"), _decide("grounded")
    # Against the better static fit (the free one here), the van's moving fit gains too little.
    assert best.moving.tolist() == [False, False]
    assert float(best.static_loss[0] - best.moving_loss[0]) < MotionConfig().min_loss_gain
    # That free fit explains the masks by floating off the road, nearer than the van is.
    centre, size = best.centre[0], best.size[0]
    assert abs(float(centre[1] + size[1] / 2) - CAMERA_HEIGHT) > 0.1
    assert float(centre[2]) < 19.0
    # On the ground it cannot: the moving fit wins, at about the van's speed; the parked car
    # stays parked, at exactly zero speed.
    assert grounded.moving.tolist() == [True, False]
    assert 1.5 < float(grounded.speed[0].abs()) < 3.5
    assert float(grounded.speed[1]) == 0.0
    # The same moving fit in both (only the static side of the comparison changed).
    torch.testing.assert_close(grounded.moving_loss, best.moving_loss)


def test_the_float_gate_compares_only_floating_free_fits_with_the_grounded_one():
    """``grounded_decision_float``: the van's free fit floats ``above`` metres over the road; a
    gate below that keeps the grounded comparison (moving), one above it the better of both
    (static, as ``"best"``)."""
    best = _decide("best")
    above = CAMERA_HEIGHT - float(best.centre[0, 1] + best.size[0, 1] / 2)
    assert above > 0.1
    views, start = _slow_oncoming_scene()
    for gate, moving in ((above / 2, True), (above + 0.5, False)):
        torch.manual_seed(0)
        config = dataclasses.replace(fast_preset(), motion=MotionConfig(
            camera_height=CAMERA_HEIGHT, decision_static="grounded",
            grounded_decision_float=gate))
        chosen = decide_motion(start, views, config, start_is_static_fit=False)
        assert chosen.moving.tolist() == [moving, False]


def test_fast_has_the_round_6_decision_and_paper_plus_motion_keeps_the_class_defaults():
    from vsrd.autolabel.config import paper_preset

    motion = fast_preset().motion
    assert (motion.decision_static, motion.grounded_decision_float, motion.turn_min_gain) == (
        "grounded", 0.25, 1.0)
    paper = paper_preset().with_motion(True).motion
    assert (paper.decision_static, paper.grounded_decision_float, paper.turn_min_gain,
            paper.max_curvature) == ("best", 0.0, 0.0, 0.0)

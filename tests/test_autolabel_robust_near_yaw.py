"""Yaw hypotheses for near cars (``RobustConfig.near_yaw_hypotheses``): a near box whose start
is turned by 90 degrees is refitted from several yaws and takes the one of clearly lower
projection loss; far boxes and the option off leave the start alone. The box scene has no 3D
ground truth on disk; the true yaws below come from its definition and only evaluate."""

from __future__ import annotations

import dataclasses
import math

import torch

import box_scene
from box_scene import one_thread, scene  # noqa: F401  (fixtures)
from vsrd.autolabel.components import mask_start
from vsrd.autolabel.config import RobustConfig, fast_preset, paper_preset, robust_preset
from vsrd.autolabel.loop import with_near_yaw_hypotheses
from vsrd.autolabel.robust import near_yaw_choice
from vsrd.autolabel.views import load_views


def _fold_deg(a: float) -> float:
    return math.degrees(abs((a + math.pi / 2) % math.pi - math.pi / 2))


def _config(hypotheses: int, depth: float = 15.0):
    fast = fast_preset()
    base = dataclasses.replace(box_scene.scene_config(), fast=fast.fast, losses=fast.losses)
    return dataclasses.replace(base, robust=RobustConfig(
        near_yaw_hypotheses=hypotheses, near_yaw_depth=depth, near_yaw_margin=0.1))


def test_a_near_box_started_turned_by_90_degrees_is_turned_back(scene):
    sequence, _, targets = scene
    target = next(t for t in targets if t.instance_ids == (26003, 26008))
    config = _config(4)
    views = load_views(sequence, target, target.view_frames, config.targets, with_sdfs=False)
    centre, size, yaw = mask_start(views, config)
    distance = torch.linalg.vector_norm(centre[:, [0, 2]], dim=-1)
    assert distance[0] + 2 < distance[1], "car 3 nearer than car 8"
    config = _config(4, depth=float(distance[0] + distance[1]) / 2)  # car 3 near, car 8 far
    turned = yaw.clone()
    turned += math.pi / 2
    start = (centre, size, turned)
    truth = [box_scene.car_in_camera(car, target.target_frame)[2] for car in box_scene.CARS]
    assert _fold_deg(float(turned[0]) - truth[0]) > 60
    out = with_near_yaw_hypotheses(start, views, config)
    assert _fold_deg(float(out[2][0]) - truth[0]) < 15, "the near box is turned back"
    assert float(out[2][1]) == float(turned[1]) and torch.equal(out[0][1], centre[1]), \
        "the far box keeps its start"
    off = with_near_yaw_hypotheses(start, views, _config(0, depth=100.0))
    assert off is start


def test_near_yaw_choice_needs_a_near_box_and_a_clearly_lower_loss():
    loss = torch.tensor([[10.0, 10.0, 10.0, 10.0], [8.0, 9.95, 5.0, 12.0]])
    near = torch.tensor([True, True, False, True])
    assert near_yaw_choice(loss, near, 0.1).tolist() == [1, 0, 0, 0]
    assert near_yaw_choice(loss, near, 0.0).tolist() == [1, 1, 0, 0]


def test_near_yaw_hypotheses_are_off_in_paper_and_fast_and_on_in_robust():
    assert robust_preset().robust.near_yaw_hypotheses == 4
    assert robust_preset().robust.near_yaw_depth == 10.0
    assert RobustConfig().near_yaw_hypotheses == 0
    assert paper_preset().robust.near_yaw_hypotheses == 0
    assert fast_preset().robust.near_yaw_hypotheses == 0


def test_an_own_yaw_refit_that_turned_is_taken_with_near_yaw_refit_turn(scene):
    """Near starts off by 30 degrees: of two hypotheses (their yaw, their yaw + 90 degrees) the
    own yaw wins; its refit turns back toward the truth. Without ``near_yaw_refit_turn`` the
    starts are kept as they were; with it the boxes whose refit turned by more than the
    threshold take that refit (pose noise left target 5's near car of the pose data 52 degrees
    off although its own-yaw refit had turned back); a threshold above the refit's turn keeps
    the start."""
    sequence, _, targets = scene
    target = next(t for t in targets if t.instance_ids == (26003, 26008))
    config = _config(2, depth=100.0)
    views = load_views(sequence, target, target.view_frames, config.targets, with_sdfs=False)
    centre, size, yaw = mask_start(views, config)
    truth = [box_scene.car_in_camera(car, target.target_frame)[2] for car in box_scene.CARS]
    start = (centre, size, yaw + math.radians(30))
    before = [_fold_deg(float(start[2][n]) - truth[n]) for n in range(2)]
    assert min(before) > 20
    assert with_near_yaw_hypotheses(start, views, config) is start, "no turn beats the own yaw"

    def with_turn(degrees: float):
        robust = dataclasses.replace(config.robust, near_yaw_refit_turn=degrees)
        return with_near_yaw_hypotheses(start, views, dataclasses.replace(config, robust=robust))

    out = with_turn(10.0)
    after = [_fold_deg(float(out[2][n]) - truth[n]) for n in range(2)]
    assert all(a < b - 10 for a, b in zip(after, before)), (before, after)
    assert with_turn(80.0) is start

"""MotionConfig.grounded_static_start: a box kept static starts the loop from the grounded
static fit where that fit explains the masks about as well as the free one."""

from __future__ import annotations

import dataclasses

import torch
from driving_scene import CAMERA_HEIGHT, driving_scene

from vsrd.autolabel.config import MotionConfig, fast_preset
from vsrd.autolabel.motion_decision import motion_start


def _views_and_truth():
    """:func:`driving_scene` (masks = the boxes' own 2D boxes): views, truth, size, yaw."""
    scene = driving_scene()
    return scene.views, scene.truth, scene.size, scene.yaw


def test_a_floating_static_start_is_replaced_by_the_grounded_fit_only_when_asked():
    views, truth, size, yaw = _views_and_truth()
    # The free static start of the parked car floats 0.3 m up and 3 m short (a poor free fit).
    poor = (truth + torch.tensor([[0.0, -0.3, -3.0], [0.0, 0.0, -3.0]]), size, yaw)
    starts = {}
    for factor in (0.0, 1.1):
        config = dataclasses.replace(fast_preset(), motion=MotionConfig(
            camera_height=CAMERA_HEIGHT, grounded_static_start=factor))
        (centre, fitted_size, _), motion = motion_start(poor, views, config,
                                                        start_is_static_fit=True)
        assert motion.moving.tolist() == [False, True]
        starts[factor] = centre
        sizes = fitted_size
    # Off: the parked car keeps the initialiser's start exactly.
    torch.testing.assert_close(starts[0.0][0], poor[0][0])
    # On: it starts on the ground near its true place; the moving car is unaffected.
    parked = starts[1.1][0]
    assert abs(float(parked[1] + sizes[0, 1] / 2) - CAMERA_HEIGHT) < 1e-4
    assert abs(float(parked[2] - truth[0, 2])) < 0.7
    torch.testing.assert_close(starts[1.1][1], starts[0.0][1])


def test_a_good_free_static_start_is_kept():
    """Where the free fit is already exact, the grounded one is no better than 1.1 times it only
    if it is as exact; a start at the truth stays (to within the fit's precision)."""
    views, truth, size, yaw = _views_and_truth()
    config = dataclasses.replace(fast_preset(), motion=MotionConfig(
        camera_height=CAMERA_HEIGHT, grounded_static_start=1.1))
    (centre, _, _), _ = motion_start((truth.clone(), size, yaw), views, config, True)
    assert float((centre[0] - truth[0]).abs().max()) < 0.3


def test_a_free_start_already_on_the_ground_keeps_its_place_with_a_float_threshold():
    """With grounded_static_start_float, only a free fit floating off the ground is replaced:
    the parked car's poor start floats 0.3 m up (replaced at 0.1 m, kept at 0.5 m)."""
    views, truth, size, yaw = _views_and_truth()
    poor = (truth + torch.tensor([[0.0, -0.3, -3.0], [0.0, 0.0, -3.0]]), size, yaw)
    for threshold, replaced in ((0.1, True), (0.5, False)):
        config = dataclasses.replace(fast_preset(), motion=MotionConfig(
            camera_height=CAMERA_HEIGHT, grounded_static_start=1.1,
            grounded_static_start_float=threshold))
        (centre, _, _), _ = motion_start(poor, views, config, True)
        assert bool((centre[0] - poor[0][0]).abs().max() > 0.5) == replaced

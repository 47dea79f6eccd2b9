"""Held start matching (``RobustConfig.hold_start_matching``): with the mask start, box ``n``
was started from (and fitted to) instance column ``n``'s masks, so the loop keeps it there
instead of re-matching in the target view. On the pose data two overlapping cars (a near one
cut by the border in front of another) swapped boxes at every re-matching and the returned ids
depended on the parity of the last step (bench/autolabel_robust.md, robust11's round). Here the
swap is forced by a start with its two boxes exchanged: re-matching renames the boxes, the hold
keeps every box on its column. The box scene has no 3D ground truth on disk."""

from __future__ import annotations

import dataclasses

import pytest

import box_scene as scene
from box_scene import one_thread  # noqa: F401  (autouse fixture)
from vsrd.autolabel.components import INITIALISERS, mask_start
from vsrd.autolabel.config import RobustConfig, fast_preset, paper_preset, robust_preset
from vsrd.autolabel.loop import optimise_target
from vsrd.autolabel.run import plan_targets
from vsrd.autolabel.views import load_views
from vsrd.data.kitti360 import read_kitti360


@pytest.fixture(scope="module")
def views(tmp_path_factory):
    root = scene.write_box_scene(tmp_path_factory.mktemp("hold_matching"))
    sequence = read_kitti360(root, scene.SEQUENCE)
    config = _config(hold=False)
    target = next(t for t in plan_targets(sequence, config)[0] if len(t.instance_ids) == 2)
    return load_views(sequence, target, target.view_frames, config.targets)


def _config(hold: bool, steps: int = 2):
    """The box scene's settings with the fast loop's parts (mask start), static world."""
    fast = fast_preset()
    config = dataclasses.replace(scene.scene_config(), fast=fast.fast, losses=fast.losses,
                                 robust=RobustConfig(hold_start_matching=hold))
    return config.with_steps(steps)


def _swapped_start(views, config):
    """The mask start with its two boxes exchanged (box 0 at column 1's car and back)."""
    return tuple(value.flip(0) for value in mask_start(views, config))


def test_hold_start_matching_is_off_in_every_preset():
    for preset in (paper_preset, fast_preset, robust_preset):
        assert preset().robust.hold_start_matching is False


def test_held_matching_keeps_each_box_on_its_start_column(views, monkeypatch):
    monkeypatch.setitem(INITIALISERS, "mask_start", _swapped_start)
    rematched = optimise_target(views, _config(hold=False))
    assert rematched.instance_ids == views.instance_ids[::-1], "re-matching renames the boxes"
    held = optimise_target(views, _config(hold=True))
    assert held.instance_ids == views.instance_ids


def test_held_matching_changes_nothing_where_the_matching_is_the_identity(views):
    off = optimise_target(views, _config(hold=False, steps=20))
    on = optimise_target(views, _config(hold=True, steps=20))
    assert off.instance_ids == on.instance_ids == views.instance_ids
    assert (off.centre == on.centre).all() and (off.yaw == on.yaw).all()

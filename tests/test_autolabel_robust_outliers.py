"""Masks that are outliers of their own track (``RobustConfig.track_outlier_growth``): a source
view whose mask box suddenly grew beyond the same id's boxes in the neighbouring views (a
merge that swallowed a neighbour) is unknown for that car."""

from __future__ import annotations

import dataclasses

import numpy as np
import torch

from vsrd.autolabel.loop import loss_terms, optimise_target, step_schedule, with_track_outliers
from vsrd.autolabel.outputs import target_record
from vsrd.autolabel.robust import track_outlier_views
from vsrd.autolabel.run import plan_targets
from vsrd.geometry import project_boxes

from box_scene import one_thread  # noqa: F401  (autouse fixture)
from test_autolabel_robust import IMAGE, K, TRUE_BOX, driving_views
from test_autolabel_robust_loop import (  # noqa: F401  (fixture)
    ROBUST, _config, _one_car_views, _silhouette_gradient, box_scene,
)


def approaching_track(count: int = 9) -> torch.Tensor:
    """(V, 1, 4) mask boxes of one car the camera drives towards (its box grows each frame)."""
    boxes, _ = project_boxes(*TRUE_BOX, driving_views(count), K, IMAGE, 0.1)
    return boxes


def test_a_suddenly_wider_box_is_a_track_outlier_and_growth_by_approach_is_not():
    boxes = approaching_track()
    frames = tuple(range(0, 18, 2))
    visible = torch.ones(9, 1, dtype=torch.bool)
    assert not track_outlier_views(frames, boxes, visible, 0.25).any()
    merged = boxes.clone()
    merged[4, 0, 2] += 120.0  # swallowed the neighbour to its right (309 -> 429 px)
    flagged = track_outlier_views(frames, merged, visible, 0.25)
    assert flagged[:, 0].tolist() == [v == 4 for v in range(9)]
    assert not track_outlier_views(frames, merged, visible, 0.0).any(), "0 = off"
    shrunk = boxes.clone()
    shrunk[4, 0, 2] -= 120.0  # cut short (an occluder): not this rule's business
    assert not track_outlier_views(frames, shrunk, visible, 0.25).any()
    taller = boxes.clone()
    taller[4, 0, 1] -= 40.0
    assert bool(track_outlier_views(frames, taller, visible, 0.25)[4, 0])


def test_far_views_and_invisible_views_give_no_trend():
    boxes = approaching_track(3)
    boxes[1, 0, 2] += 200.0
    visible = torch.ones(3, 1, dtype=torch.bool)
    # Neighbours 20 frames away are outside the window: nothing to compare with.
    assert not track_outlier_views((0, 20, 40), boxes, visible, 0.25, window=8).any()
    visible[0, 0] = False  # one neighbour left: too few for a trend
    assert not track_outlier_views((0, 1, 2), boxes, visible, 0.25).any()


def merged_views(views, view: int):
    """``views`` with the car's mask box in ``view`` 60 % wider (a swallowed neighbour)."""
    boxes = views.mask_boxes.clone()
    boxes[view, 0, 2] += 0.6 * (boxes[view, 0, 2] - boxes[view, 0, 0])
    return dataclasses.replace(views, mask_boxes=boxes)


def test_a_merged_source_view_is_unknown_in_the_loop(box_scene):
    """With the option the merged view adds no projection term and no silhouette gradient; the
    record lists it; without it both pull."""
    _, sequence = box_scene
    on = _config(dataclasses.replace(ROBUST, track_outlier_growth=0.25))
    off = _config(ROBUST)
    clean = _one_car_views(sequence, on)
    view = len(clean.frames) // 2
    assert bool(clean.mask_visible[view, 0])
    damaged = merged_views(clean, view)
    assert with_track_outliers(clean, on).unknown is None, "a clean track has no outlier"
    flagged = with_track_outliers(damaged, on)
    assert flagged.unknown[:, 0].tolist() == [v == view for v in range(len(clean.frames))]
    assert with_track_outliers(damaged, off) is damaged

    projected, _ = project_boxes(*TRUE_BOX, damaged.aligned_to_view, damaged.intrinsics,
                                 damaged.image_size, 0.1)
    without = dataclasses.replace(clean, mask_visible=clean.mask_visible.clone())
    without.mask_visible[view, 0] = False
    term = lambda v, c: float(loss_terms(  # noqa: E731
        projected, v, torch.arange(1), None, None, step_schedule(0, c), c)["projection"])
    assert term(flagged, on) == term(without, on)
    assert term(damaged, off) != term(without, off)

    assert _silhouette_gradient(flagged, view, on, clean) == 0.0
    assert _silhouette_gradient(damaged, view, off, clean) > 1e-3

    boxes = optimise_target(damaged, on.with_steps(5))
    assert boxes.unknown_views == {clean.instance_ids[0]: [clean.frames[view]]}
    (target,), _ = plan_targets(sequence, on)
    record = target_record(target, boxes, np.ones(1), damaged, on)
    assert record["track_outlier_views"] == {str(clean.instance_ids[0]): [clean.frames[view]]}
    assert optimise_target(damaged, off.with_steps(5)).unknown_views is None


def test_with_spike_a_step_up_is_not_an_outlier_but_a_spike_is():
    """A car seen whole from view 4 on (cut by an occluder before): a step, not a merge."""
    boxes = approaching_track()
    frames = tuple(range(0, 18, 2))
    visible = torch.ones(9, 1, dtype=torch.bool)
    step = boxes.clone()
    step[:4, 0, 0] += 150.0  # left end hidden before view 4
    assert bool(track_outlier_views(frames, step, visible, 0.25)[4, 0]), "growth alone flags it"
    assert not track_outlier_views(frames, step, visible, 0.25, spike=0.1).any()
    spiked = boxes.clone()
    spiked[4, 0, 2] += 120.0
    assert track_outlier_views(frames, spiked, visible, 0.25, spike=0.1)[:, 0].tolist() == [
        v == 4 for v in range(9)]
    assert not track_outlier_views(frames[:5], spiked[:5], visible[:5], 0.25, spike=0.1).any(), \
        "the last view has no view after it"

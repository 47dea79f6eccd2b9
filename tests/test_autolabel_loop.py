"""The one optimisation loop: parity with the two loops it replaced, presets that differ only
where their configs differ, the released code's source-view rule and the per-frame mask cache.

Parity numbers were recorded with the two old loops (``autolabel/optimize.py`` and
``autolabel/fast.py`` at commit 4a1c53a, one CPU thread) on the scene below; the refactored loop
reproduced them bit for bit on the recording machine. Tolerance: 1e-3 m / rad, to absorb
float32 rounding differences of other CPUs and BLAS builds that a few dozen Adam steps may
amplify; a behavioural change (another start, margin, matching or stopping step) moves the
boxes by centimetres or more.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from vsrd.autolabel.components import components_for
from vsrd.autolabel.config import (
    FastConfig,
    InitialisationConfig,
    MotionConfig,
    RayConfig,
    TargetConfig,
    fast_preset,
    paper_preset,
    quick_preset,
)
from vsrd.autolabel.loop import optimise_target
from vsrd.autolabel.run import plan_targets
from vsrd.autolabel.targets import Target
from vsrd.autolabel.views import RefinedMasks, load_views
from vsrd.data.kitti360 import read_kitti360

PARITY_TOLERANCE = 1e-3
"""Metres (centres, sizes) and radians (yaws); see the module docstring."""

OLD_SOURCE_RULE = dict(source_min_mask_area=128, source_min_box_side=16.0)
"""Every view filtered with the target limits (the rule before the released code's)."""

PINNED = {
    # quick preset (40 steps, residual on after 20), silhouette on, target frame 5.
    "paper": dict(
        steps=40,
        centre=[[-2.2730886936187744, 0.8532919883728027, 47.655330657958984],
                [-2.2749900817871094, 0.8567317724227905, 47.667442321777344]],
        size=[[4.046027183532715, 1.7587776184082031, 1.7612638473510742],
              [4.045640468597412, 1.7587040662765503, 1.7603821754455566]],
        yaw=[-1.517274022102356, -1.5168602466583252],
    ),
    # fast preset cut to 80 steps (stopped by the motion test at 61), 2 yaw hypotheses.
    "fast": dict(
        steps=61, ids=(26002, 26004),
        centre=[[-6.401735305786133, 0.9346821308135986, 19.787458419799805],
                [-9.329160690307617, 0.7018425464630127, 14.387907028198242]],
        size=[[3.8519201278686523, 1.5406829118728638, 1.7971450090408325],
              [4.048639297485352, 1.610089659690857, 1.8244777917861938]],
        yaw=[-0.19528518617153168, -1.4995596408843994],
    ),
}


@pytest.fixture(autouse=True)
def one_thread():
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


@pytest.fixture(scope="module")
def sequence(tmp_path_factory):
    from vsrd.data.synthetic import SynthConfig, generate_sequence

    root = tmp_path_factory.mktemp("loop_parity")
    config = SynthConfig(frames=12, parked_cars=4, moving_cars=0, half_resolution=True,
                         progress=False, workers=1, seed=5)
    generate_sequence(root, config)
    return read_kitti360(root, config.sequence_name)


def _old_rule(config):
    return dataclasses.replace(config, targets=dataclasses.replace(config.targets, **OLD_SOURCE_RULE))


def _parity_configs():
    fast = fast_preset()
    fast = dataclasses.replace(
        fast.with_steps(80), targets=TargetConfig(num_sources=4), rays=RayConfig(rays_per_step=128),
        # the samples `fast` drew when these numbers were pinned (8 + 8 since issue 13)
        render=dataclasses.replace(fast.render, coarse_samples=16, fine_samples=16),
        fast=dataclasses.replace(
            fast.fast, initialisation=InitialisationConfig(yaw_hypotheses=2, search_steps=30),
            min_steps=20, stop_window=10,
        ),
    )
    return {"paper": _old_rule(quick_preset()), "fast": _old_rule(fast)}


@pytest.mark.parametrize("name", ["paper", "fast"])
def test_the_one_loop_reproduces_the_old_loops(sequence, name):
    config = _parity_configs()[name]
    targets, _ = plan_targets(sequence, config)
    target = targets[0]
    assert target.target_frame == 5
    views = load_views(sequence, target, target.view_frames, config.targets)
    result = optimise_target(views, config)
    pinned = PINNED[name]
    assert result.steps == pinned["steps"]
    for field in ("centre", "size", "yaw"):
        np.testing.assert_allclose(getattr(result, field), pinned[field], rtol=0,
                                   atol=PARITY_TOLERANCE, err_msg=field)
    if "ids" in pinned:
        assert result.instance_ids == pinned["ids"]


def test_returned_matching_is_the_one_after_the_last_update(sequence):
    """Both presets return the matching of the returned boxes: re-matching them in the target
    view gives the same instance order."""
    from vsrd.autolabel.matching import match_instances
    from vsrd.geometry import project_boxes

    config = _parity_configs()["paper"]
    target = plan_targets(sequence, config)[0][0]
    views = load_views(sequence, target, target.view_frames, config.targets)
    result = optimise_target(views, config.with_steps(5))
    projected, _ = project_boxes(*(torch.from_numpy(v).float() for v in
                                   (result.centre, result.size, result.yaw)),
                                 views.aligned_to_view[:1], views.intrinsics, views.image_size,
                                 config.optim.projection_near)
    columns = match_instances(projected[0], views.mask_boxes[0])
    assert result.instance_ids == tuple(views.instance_ids[int(c)] for c in columns)


def _differing_keys(a: dict, b: dict, prefix: str = "") -> set[str]:
    keys = set()
    for key in sorted(set(a) | set(b)):
        left, right = a.get(key), b.get(key)
        if isinstance(left, dict) and isinstance(right, dict):
            keys |= _differing_keys(left, right, f"{prefix}{key}.")
        elif left != right:
            keys.add(prefix + key)
    return keys


def test_presets_differ_only_where_their_configs_differ():
    paper, fast, quick = paper_preset().to_dict(), fast_preset().to_dict(), quick_preset().to_dict()
    assert _differing_keys(paper, fast) == {
        "preset", "rays.rays_per_step", "render.coarse_samples", "render.fine_samples",
        "losses.use_residual", "optim.steps", "optim.warmup_steps", "optim.log_every", "fast",
        "motion",
        "robust.confidence",  # fast takes the view-consistency confidence (docs/decisions.md)
        "render.ray_chunk",  # paper renders its 1000 rays in chunks (same numbers)
        "render.residual_softmin_cutoff",  # paper skips residuals of weight < e^-20 (same numbers)
        "render.compiled_residual",  # paper's residual through one compiled kernel (same numbers)
    }
    assert _differing_keys(paper, quick) == {
        "preset", "targets.num_sources", "rays.rays_per_step", "residual.embedding_dim",
        "render.ray_chunk", "render.residual_softmin_cutoff", "render.compiled_residual",
        "residual.hidden_dim", "residual.hidden_layers", "residual.octaves",
        "render.coarse_samples", "render.fine_samples", "optim.steps", "optim.warmup_steps",
        "optim.log_every",
    }


def test_the_loop_picks_its_components_from_the_fast_field_only():
    paper, fast = components_for(paper_preset()), components_for(fast_preset())
    assert (paper.initialiser, paper.renderer, paper.motion, paper.stopping,
            paper.rematch_every) == ("shared_start", "dense", "static", "never", 1)
    assert (fast.initialiser, fast.renderer, fast.motion, fast.stopping,
            fast.rematch_every) == ("mask_start", "in_boxes", "ctrv", "settled", 10)
    # Everything but `fast` and `motion` (schedule, samples, losses, name) leaves the components
    # alone...
    assert components_for(quick_preset()) == paper
    assert components_for(dataclasses.replace(fast_preset(), fast=None, motion=None)) == paper
    # ...the fast field alone switches the loop's parts, its rematch_every included, and the
    # motion field the motion model.
    assert components_for(dataclasses.replace(paper_preset(), fast=FastConfig(),
                                              motion=MotionConfig())) == fast
    assert components_for(dataclasses.replace(fast_preset(), motion=None)).motion == "static"
    assert components_for(dataclasses.replace(
        paper_preset(), fast=FastConfig(rematch_every=3))).rematch_every == 3


def test_in_box_residual_margin_follows_the_render_config(monkeypatch):
    """The fast renderer's residual margin: RenderConfig.residual_margin when set, else the
    slab margin max(margin_min, margin_std_factor * std) (FastConfig's docstring)."""
    from vsrd.autolabel import components
    from vsrd.autolabel.loop import build_scene, step_schedule

    seen = {}

    def record(self, origins, directions, **kwargs):
        seen.update(kwargs)
        return components.SceneRender(torch.zeros(1, 2), torch.zeros(1), torch.zeros(()))

    monkeypatch.setattr(components.SilhouetteScene, "render_in_boxes", record)
    config = dataclasses.replace(paper_preset(), fast=FastConfig(margin_min=0.5,
                                                                 margin_std_factor=3.0))
    scene = build_scene((torch.zeros(2, 3), torch.full((2, 3), 2.0), torch.zeros(2)), config)
    schedule = dataclasses.replace(step_schedule(0, config), std=0.1)
    rays = torch.zeros(1, 3)
    components.render_in_boxes(scene, rays, rays, schedule, config, torch.Generator())
    assert seen["margin"] == 0.5 and seen["residual_margin"] == 0.5  # margin_min wins over 0.3
    config = dataclasses.replace(config, render=dataclasses.replace(config.render,
                                                                    residual_margin=0.2))
    components.render_in_boxes(scene, rays, rays, schedule, config, torch.Generator())
    assert seen["margin"] == 0.5 and seen["residual_margin"] == 0.2


def test_source_views_count_a_target_car_from_one_pixel(sequence):
    """A target instance smaller than the target limits in a source view is visible there (the
    released code's source rule) unless the old rule is asked for; the target view keeps the
    target limits."""
    config = quick_preset().targets
    target_frame = 5
    masks = RefinedMasks(sequence, config.class_name)
    ids = tuple(sorted(masks(target_frame)))
    # A source frame in which one of the target's cars is small: shrink the limit to find one.
    sizes = {f: {i: inst.area for i, inst in masks(f).items()} for f in sequence.frame_indices}
    instance, source = min(((i, f) for f in sizes for i in ids if i in sizes[f] and f != target_frame),
                           key=lambda pair: sizes[pair[1]][pair[0]])
    area = sizes[source][instance]
    target = Target(sequence.name, target_frame, (target_frame,), (source,), ids)
    limits = dataclasses.replace(config, min_mask_area=area + 1)
    views = load_views(sequence, target, target.view_frames, limits, with_sdfs=False, masks=masks)
    column = ids.index(instance)
    assert bool(views.mask_visible[1, column])  # source view: 1-pixel rule
    old = dataclasses.replace(limits, source_min_mask_area=area + 1)
    views_old = load_views(sequence, target, target.view_frames, old, with_sdfs=False, masks=masks)
    assert not bool(views_old.mask_visible[1, column])
    assert views.mask_boxes[1, column].abs().sum() > 0 and views_old.mask_boxes[1, column].abs().sum() == 0


def test_each_frame_is_refined_once_per_target(sequence, monkeypatch, tmp_path):
    """Labeling one target refines each frame it reads once (views and group views share it)."""
    import vsrd.autolabel.targets as targets_module
    from vsrd.autolabel.run import label_target

    config = _parity_configs()["fast"].with_steps(3)
    target = plan_targets(sequence, config)[0][0]
    calls: list[int] = []
    refine = targets_module.refined_instances
    monkeypatch.setattr(targets_module, "refined_instances",
                        lambda seq, frame, *rest: calls.append(frame) or refine(seq, frame, *rest))
    import vsrd.autolabel.views as views_module
    monkeypatch.setattr(views_module, "refined_instances", targets_module.refined_instances)
    label_target(sequence, target, tmp_path, config)
    read = set(target.view_frames) | set(target.group_frames)
    assert sorted(calls) == sorted(read)

"""The fast labeling loop end to end on a tiny synthetic sequence (ground truth read only to
evaluate), its stopping rule and its parity with the paper loop's outputs."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from vsrd.autolabel.config import InitialisationConfig, RayConfig, TargetConfig, fast_preset
from vsrd.autolabel.components import mask_start, moving_fraction
from vsrd.autolabel.loop import OptimisedBoxes, optimise_target
from vsrd.autolabel.views import load_views
from vsrd.autolabel.run import plan_targets
from vsrd.data.kitti360 import read_kitti360, read_kitti360_ground_truth
from vsrd.geometry import transform_boxes
from vsrd.iou import bev_iou


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    from vsrd.data.synthetic import SynthConfig, generate_sequence

    root = tmp_path_factory.mktemp("fast_loop")
    config = SynthConfig(frames=12, parked_cars=4, moving_cars=0, half_resolution=True,
                         progress=False, workers=1, seed=5)
    generate_sequence(root, config)
    return root, config.sequence_name


def _small_fast(steps: int, **fast_changes):
    config = fast_preset()
    fast = dataclasses.replace(
        config.fast, initialisation=InitialisationConfig(yaw_hypotheses=2, search_steps=30),
        min_steps=20, stop_window=10, **fast_changes,
    )
    return dataclasses.replace(
        config.with_steps(steps), targets=TargetConfig(num_sources=4),
        rays=RayConfig(rays_per_step=128), fast=fast,
    )


def _bev_ious(sequence, ground_truth, target, views, result) -> np.ndarray:
    """BEV IoU of each optimised box with its instance's ground truth (evaluation only)."""
    camera = torch.eye(4, dtype=torch.float64)
    camera[:3, :3] = views.aligned_to_camera.double()
    centre, yaw = transform_boxes(camera, torch.from_numpy(result.centre),
                                  torch.from_numpy(result.yaw))
    truth = {box.instance_id: box for box in ground_truth.in_camera(
        target.target_frame, sequence.frame(target.target_frame).cam_to_world)}
    ious = []
    for n, instance_id in enumerate(result.instance_ids):
        box = truth[instance_id]
        ours = np.array([*centre[n].tolist(), *result.size[n], float(yaw[n])])
        theirs = np.array([*box.centre, *box.size_lhw, box.yaw])
        ious.append(float(bev_iou(ours, theirs)))
    return np.array(ious)


def test_fast_loop_fits_the_static_cars_of_a_tiny_sequence(tiny):
    root, name = tiny
    config = _small_fast(steps=60)
    sequence = read_kitti360(root, name)
    ground_truth = read_kitti360_ground_truth(root, name)  # evaluation only
    targets, _ = plan_targets(sequence, config)
    target = targets[0]
    views = load_views(sequence, target, target.view_frames, config.targets)
    result = optimise_target(views, config)
    assert sorted(result.instance_ids) == sorted(target.instance_ids)
    assert 20 <= result.steps <= 60 and len(result.loss_history) >= 2
    assert np.isfinite(result.centre).all() and np.isfinite(result.yaw).all()
    ious = _bev_ious(sequence, ground_truth, target, views, result)
    start = OptimisedBoxes(target.instance_ids, *(
        value.double().numpy() for value in mask_start(views, config)))
    start_ious = _bev_ious(sequence, ground_truth, target, views, start)
    # The optimisation improves on its (already fair) mask initialisation.
    assert start_ious.mean() > 0.2 and ious.mean() > start_ious.mean() + 0.02, (start_ious, ious)
    # The projection loss fell from the start.
    history = result.loss_history
    assert history[-1]["projection"] < history[0]["projection"]


def test_moving_fraction_counts_boxes_over_either_tolerance():
    before = (torch.zeros(4, 3), torch.zeros(4))
    after = (torch.tensor([[0.0, 0.0, 0.05], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]]),
             torch.tensor([0.0, 0.02, 2 * torch.pi - 0.001, 0.0]))
    # Box 0 moved 5 cm, box 1 turned 0.02 rad; box 2's turn wraps to 0.001 rad.
    assert moving_fraction(before, after, 0.02, 0.01) == 0.5
    assert moving_fraction(before, after, 0.1, 0.1) == 0.0


def test_fast_loop_stops_early_once_the_boxes_settle(tiny):
    root, name = tiny
    # Generous tolerances: a settled scene stops at the first check after min_steps.
    config = _small_fast(steps=400, stop_translation=10.0, stop_rotation=10.0)
    sequence = read_kitti360(root, name)
    targets, _ = plan_targets(sequence, config)
    config = dataclasses.replace(config, losses=dataclasses.replace(config.losses,
                                                                    use_silhouette=False))
    views = load_views(sequence, targets[0], targets[0].view_frames, config.targets,
                       with_sdfs=False)
    result = optimise_target(views, config)
    assert result.steps == config.fast.min_steps + 1
    assert result.loss_history[-1]["step"] == config.fast.min_steps


def test_fast_is_the_default_preset_and_paper_is_unchanged():
    import dataclasses

    from vsrd.autolabel.config import (
        PAPER_RAY_CHUNK,
        PAPER_RESIDUAL_CUTOFF,
        AutolabelConfig,
        paper_preset,
        preset,
    )
    from vsrd.commands.autolabel import Autolabel

    from pathlib import Path

    assert Autolabel(root=Path("r"), out=Path("o")).config.preset == "fast"
    fast = preset("fast")
    assert fast.preset == "fast" and fast.fast is not None
    # The paper preset keeps the released code's values and its own loop; its rays are rendered
    # in chunks, a residual is skipped where its soft-union weight is below e^-20 and the
    # residual's double backward runs compiled, which changes how the loss is computed, not its
    # value (to float round-off).
    paper = paper_preset()
    released = AutolabelConfig(preset="paper")
    assert paper.fast is None and paper == dataclasses.replace(
        released, render=dataclasses.replace(released.render, ray_chunk=PAPER_RAY_CHUNK,
                                             residual_softmin_cutoff=PAPER_RESIDUAL_CUTOFF,
                                             compiled_residual=True))
    assert (paper.optim.steps, paper.rays.rays_per_step, paper.render.coarse_samples,
            paper.render.fine_samples, paper.losses.use_residual) == (3000, 1000, 100, 100, True)
    # The fast preset shares the paper's target rules, losses, box ranges and learning rates.
    assert fast.targets == paper.targets and fast.boxes == paper.boxes
    assert (fast.optim.box_lr, fast.losses.projection_weight, fast.losses.silhouette_weight) == (
        paper.optim.box_lr, paper.losses.projection_weight, paper.losses.silhouette_weight)
    assert fast.to_dict()["fast"]["initialisation"]["camera_height"] == 1.55


def test_label_sequence_runs_the_fast_loop(tiny, tmp_path):
    import json

    from vsrd.autolabel.run import label_sequence

    root, name = tiny
    # Static world: the saved scene state then holds the boxes only (a motion model adds its
    # speed and yaw-rate parameters; test_autolabel_motion covers that route).
    config = dataclasses.replace(_small_fast(steps=25), motion=None)
    sequence = read_kitti360(root, name)
    summary = label_sequence(sequence, tmp_path / "out", config, max_targets=1, progress=False)
    assert summary.labeled == 1
    record = json.loads(next((tmp_path / "out" / "targets" / name).glob("*.json")).read_text())
    assert record["preset"] == "fast" and record["config"]["fast"]["min_steps"] == 20
    assert record["steps"] <= 25 and record["boxes"]
    # The optimised scene is saved beside the record and reproduces its boxes.
    from vsrd.autolabel.loop import build_scene
    from vsrd.autolabel.run import scene_state_path

    state = torch.load(scene_state_path(tmp_path / "out", name, record["target_frame"]))
    count = len(record["boxes"])
    scene = build_scene((torch.zeros(count, 3), torch.full((count, 3), 2.0), torch.zeros(count)),
                        config)
    scene.load_state_dict(state)
    centre, _, _ = scene.boxes.decode()
    np.testing.assert_allclose(centre.detach().numpy(),
                               [box["centre"] for box in record["boxes"]], atol=1e-5)

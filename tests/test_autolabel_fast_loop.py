"""The fast labeling loop end to end on a tiny synthetic sequence (ground truth read only to
evaluate), its stopping rule and its parity with the paper loop's outputs."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from vsrd.autolabel.config import RayConfig, TargetConfig
from vsrd.autolabel.fast import fast_preset, initial_boxes, moving_fraction, optimise_target_fast
from vsrd.autolabel.initialisation import InitialisationConfig
from vsrd.autolabel.optimize import OptimisedBoxes, load_views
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


def _small_fast(steps: int) -> tuple:
    config, fast = fast_preset()
    config = dataclasses.replace(
        config.with_steps(steps), targets=TargetConfig(num_sources=4),
        rays=RayConfig(rays_per_step=128),
    )
    fast = dataclasses.replace(
        fast, initialisation=InitialisationConfig(yaw_hypotheses=2, search_steps=30),
        min_steps=20, stop_window=10,
    )
    return config, fast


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
    config, fast = _small_fast(steps=60)
    sequence = read_kitti360(root, name)
    ground_truth = read_kitti360_ground_truth(root, name)  # evaluation only
    targets, _ = plan_targets(sequence, config)
    target = targets[0]
    views = load_views(sequence, target, target.view_frames, config.targets)
    result = optimise_target_fast(views, config, fast)
    assert sorted(result.instance_ids) == sorted(target.instance_ids)
    assert 20 <= result.steps <= 60 and len(result.loss_history) >= 2
    assert np.isfinite(result.centre).all() and np.isfinite(result.yaw).all()
    ious = _bev_ious(sequence, ground_truth, target, views, result)
    start = OptimisedBoxes(target.instance_ids, *(
        value.double().numpy() for value in initial_boxes(views, config, fast)))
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
    config, fast = _small_fast(steps=400)
    # Generous tolerances: a settled scene stops at the first check after min_steps.
    fast = dataclasses.replace(fast, stop_translation=10.0, stop_rotation=10.0)
    sequence = read_kitti360(root, name)
    targets, _ = plan_targets(sequence, config)
    config = dataclasses.replace(config, losses=dataclasses.replace(config.losses,
                                                                    use_silhouette=False))
    views = load_views(sequence, targets[0], targets[0].view_frames, config.targets,
                       with_sdfs=False)
    result = optimise_target_fast(views, config, fast)
    assert result.steps == fast.min_steps + 1
    assert result.loss_history[-1]["step"] == fast.min_steps

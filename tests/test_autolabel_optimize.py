"""One target's optimisation on a hand-made box scene (masks = filled hulls of projected boxes).

The scene (``box_scene.py``) is a tiny KITTI-360-layout sequence whose car masks are the exact
silhouettes of cuboids, so a labeler that works must recover the cuboids. Ground truth is used
only to *evaluate* the result.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import torch

from box_scene import (  # noqa: F401  (one_thread, scene: fixtures)
    CARS,
    FRAME_STEP,
    HEIGHT,
    WIDTH,
    bev_iou,
    car_in_camera,
    one_thread,
    scene,
    scene_config,
)
from vsrd.autolabel.loop import cosine_anneal, optimise_target
from vsrd.autolabel.scoring import project_group, score_boxes
from vsrd.autolabel.views import load_views
from vsrd.geometry import boxes_in_camera, project_boxes
from vsrd.iou import bev_and_3d_iou


def test_scene_yields_one_target_with_both_cars(scene):
    _, _, targets = scene
    assert len(targets) == 1
    assert targets[0].instance_ids == (3 + 26000, 8 + 26000)
    assert len(targets[0].source_frames) == 6


def test_load_views_relative_poses_and_boxes(scene):
    sequence, config, targets = scene
    target = targets[0]
    views = load_views(sequence, target, target.view_frames, config.targets)
    assert views.aligned_to_view.shape == (7, 4, 4)
    assert views.instance_sdfs.shape == (7, 2, HEIGHT, WIDTH)
    assert views.mask_visible.all()
    # The camera has no roll or pitch: aligned frame = target camera; views shift along -z.
    assert torch.allclose(views.aligned_to_camera, torch.eye(3), atol=1e-6)
    offset = views.aligned_to_view[1, 2, 3]
    expected = -FRAME_STEP * (target.source_frames[0] - target.target_frame)
    assert abs(float(offset) - expected) < 1e-5
    # Projecting the true boxes reproduces the mask boxes within a pixel of rounding.
    truth = [car_in_camera(car, target.target_frame) for car in CARS]
    centre = torch.tensor(np.stack([t[0] for t in truth]), dtype=torch.float32)
    size = torch.tensor(np.stack([t[1] for t in truth]), dtype=torch.float32)
    yaw = torch.tensor([t[2] for t in truth], dtype=torch.float32)
    projected, valid = project_boxes(centre, size, yaw, views.aligned_to_view, views.intrinsics,
                                     views.image_size, near=0.1)
    assert valid.all()
    assert (projected - views.mask_boxes).abs().max() < 1.5


def test_cosine_anneal_end_points():
    assert cosine_anneal(1.0, 0.1, 0.0) == 1.0
    assert abs(cosine_anneal(1.0, 0.1, 1.0) - 0.1) < 1e-12
    assert abs(cosine_anneal(1.0, 0.1, 0.5) - 0.55) < 1e-12


def _mean_ious(result, target) -> tuple[float, float]:
    """Mean BEV and 3D IoU of the optimised boxes with the truth (``vsrd.iou``), after checking
    the BEV values against the independent raster estimate above."""
    camera = torch.eye(4, dtype=torch.float64)
    centre, yaw = boxes_in_camera(torch.from_numpy(result.centre), torch.from_numpy(result.yaw),
                                  camera)
    centre, yaw = centre.numpy(), yaw.numpy()
    bevs, ious = [], []
    for box, instance_id in enumerate(result.instance_ids):
        car = next(c for c in CARS if c[0] + 26000 == instance_id)
        t_centre, t_size, t_yaw = car_in_camera(car, target.target_frame)
        estimate = np.array([[*centre[box], *result.size[box], yaw[box]]])
        truth = np.array([[*t_centre, *t_size, t_yaw]])
        bev, iou3d = bev_and_3d_iou(estimate, truth)
        raster = bev_iou(centre[box], result.size[box], yaw[box], t_centre, t_size, t_yaw)
        assert abs(float(np.ravel(bev)[0]) - raster) < 0.02
        bevs.append(float(np.ravel(bev)[0]))
        ious.append(float(np.ravel(iou3d)[0]))
    return float(np.mean(bevs)), float(np.mean(ious))


def test_optimisation_raises_iou_with_truth(scene):
    sequence, config, targets = scene
    target = targets[0]
    views = load_views(sequence, target, target.view_frames, config.targets)
    config = config.with_steps(1)
    initial = optimise_target(views, config)
    assert _mean_ious(initial, target) == (0.0, 0.0)  # all boxes start 50 m ahead
    config = scene_config().with_steps(200)
    result = optimise_target(views, config)
    assert sorted(result.instance_ids) == sorted(target.instance_ids)
    bev, iou3d = _mean_ious(result, target)
    assert bev > 0.45 and iou3d > 0.35
    history = result.loss_history
    assert history[0]["step"] == 0 and history[-1]["step"] == 199 and result.steps == 200
    assert history[-1]["projection"] < 0.2 * history[0]["projection"]
    assert all(math.isfinite(r["total"]) for r in history)
    warmup = config.optim.warmup_steps
    assert all(r["eikonal"] == 0 for r in history if r["step"] < warmup)
    assert any(r["eikonal"] > 0 for r in history if r["step"] >= warmup)
    group = load_views(sequence, target, target.group_frames, config.targets, with_sdfs=False)
    confidence = score_boxes(project_group(result, group, near=0.1), group)
    assert confidence.shape == (2,) and (confidence > 0.7).all()


@pytest.mark.filterwarnings("ignore:Detected call of `lr_scheduler.step")  # every step skipped
def test_steps_with_nonfinite_gradients_are_skipped(scene, monkeypatch):
    import vsrd.autolabel.loop as loop

    sequence, config, targets = scene
    target = targets[0]
    views = load_views(sequence, target, target.view_frames, config.targets, with_sdfs=False)
    config = dataclasses.replace(config, losses=dataclasses.replace(config.losses,
                                                                    use_silhouette=False))
    # sqrt at 0 has an infinite derivative: every gradient of this loss is 0 * inf = NaN.
    monkeypatch.setattr(loop, "projection_loss",
                        lambda projected, *args, **kwargs: torch.sqrt((projected * 0).sum()))
    result = optimise_target(views, config.with_steps(3))
    assert result.nonfinite_steps == 3
    assert np.isfinite(result.centre).all() and np.isfinite(result.yaw).all()
    np.testing.assert_allclose(result.centre[:, 2], 50.0, atol=1e-4)  # never moved

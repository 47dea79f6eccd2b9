"""One target's optimisation on a hand-made box scene (masks = filled hulls of projected boxes).

The helpers below also serve ``test_autolabel_run.py``: they write a tiny KITTI-360-layout
sequence whose car masks are the exact silhouettes of cuboids, so a labeler that works must
recover the cuboids. Ground truth is used only to *evaluate* the result.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch
from PIL import Image

from vsrd import geometry
from vsrd.autolabel.config import AutolabelConfig, RenderConfig, TargetConfig, quick_preset
from vsrd.autolabel.loop import cosine_anneal, optimise_target
from vsrd.autolabel.scoring import project_group, score_boxes
from vsrd.autolabel.views import load_views
from vsrd.geometry import boxes_in_camera, project_boxes
from vsrd.autolabel.targets import find_targets, visible_ids_by_frame
from vsrd.data.kitti360 import read_kitti360
from vsrd.iou import bev_and_3d_iou

SEQUENCE = "2013_05_28_drive_0000_sync"
WIDTH, HEIGHT = 240, 100
INTRINSICS = np.array([[160.0, 0.0, 120.0], [0.0, 160.0, 50.0], [0.0, 0.0, 1.0]])
CAMERA_AXES = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])  # cam -> world
CAMERA_HEIGHT = 1.55
FRAME_STEP = 0.4  # metres driven per frame along world +x
NUM_FRAMES = 20
# Static cars: (instance id, centre x, centre y (left), yaw about world z, length, width, height).
CARS = ((3, 13.0, -2.6, 0.2, 4.2, 1.8, 1.5), (8, 16.5, 3.2, -0.1, 3.9, 1.7, 1.6))


def camera_to_world(frame: int) -> np.ndarray:
    pose = np.eye(4)
    pose[:3, :3] = CAMERA_AXES
    pose[:3, 3] = [FRAME_STEP * frame, 0.0, CAMERA_HEIGHT]
    return pose


def car_in_camera(car, frame: int) -> tuple[np.ndarray, np.ndarray, float]:
    """(centre, size (l, h, w), yaw) of a car in a frame's camera frame."""
    _, x, y, yaw_world, length, width, height = car
    world_to_camera = np.linalg.inv(camera_to_world(frame))
    centre = world_to_camera[:3, :3] @ np.array([x, y, height / 2]) + world_to_camera[:3, 3]
    heading = world_to_camera[:3, :3] @ np.array([math.cos(yaw_world), math.sin(yaw_world), 0.0])
    return centre, np.array([length, height, width]), float(math.atan2(-heading[2], heading[0]))


def instance_map(frame: int) -> np.ndarray:
    """KITTI-360 instance values: filled hulls of the projected cars, far ones painted first."""
    instance = np.full((HEIGHT, WIDTH), 7000, dtype=np.uint16)
    order = sorted(CARS, key=lambda car: -car_in_camera(car, frame)[0][2])
    for car in order:
        centre, size, yaw = car_in_camera(car, frame)
        corners = geometry.box_corners(torch.tensor(centre), torch.tensor(size), torch.tensor(yaw, dtype=torch.float64))
        pixels = geometry.project_points(corners, torch.tensor(INTRINSICS)).numpy()
        hull = cv2.convexHull(np.round(pixels).astype(np.int32))
        canvas = np.zeros((HEIGHT, WIDTH), np.uint8)
        cv2.fillConvexPoly(canvas, hull, 1)
        instance[canvas.astype(bool)] = 26 * 1000 + car[0]
    return instance


def write_box_scene(root: Path) -> Path:
    """Write the scene in the KITTI-360 layout (no 3D box XML: labeling must not need it)."""
    numbers = lambda values: " ".join(f"{v:.12e}" for v in np.ravel(values))  # noqa: E731
    projection = np.hstack([INTRINSICS, np.zeros((3, 1))])
    calibration = root / "calibration"
    calibration.mkdir(parents=True)
    (calibration / "perspective.txt").write_text(
        f"P_rect_00: {numbers(projection)}\nR_rect_00: {numbers(np.eye(3))}\n"
        f"S_rect_00: {WIDTH:.6e} {HEIGHT:.6e}\n"
    )
    poses = root / "data_poses" / SEQUENCE
    poses.mkdir(parents=True)
    (poses / "cam0_to_world.txt").write_text(
        "".join(f"{f} {numbers(camera_to_world(f))}\n" for f in range(NUM_FRAMES))
    )
    images = root / "data_2d_raw" / SEQUENCE / "image_00" / "data_rect"
    masks = root / "data_2d_semantics" / "train" / SEQUENCE / "image_00" / "instance"
    images.mkdir(parents=True)
    masks.mkdir(parents=True)
    for frame in range(NUM_FRAMES):
        Image.fromarray(instance_map(frame)).save(masks / f"{frame:010d}.png")
        Image.fromarray(np.full((HEIGHT, WIDTH, 3), 90, np.uint8)).save(images / f"{frame:010d}.png")
    return root


def scene_config() -> AutolabelConfig:
    """The quick preset on this scene: small thresholds (small images), a short ray segment."""
    config = quick_preset()
    return dataclasses.replace(
        config,
        targets=TargetConfig(min_mask_area=50, min_box_side=8, num_sources=6),
        rays=dataclasses.replace(config.rays, soft_mask_temperature=2.0, rays_per_step=64),
        render=dataclasses.replace(config.render, near=1.0, far=40.0, coarse_samples=16,
                                   fine_samples=16),
        optim=dataclasses.replace(config.optim, box_lr=0.1, final_lr_factor=0.1),
    )


def bev_iou(a_centre, a_size, a_yaw, b_centre, b_size, b_yaw) -> float:
    """Rotated BEV IoU (camera x-z plane) by rasterising both footprints on a 1 cm grid."""
    def footprint(centre, size, yaw):
        corners = geometry.box_corners(torch.tensor(centre), torch.tensor(size),
                                       torch.tensor(float(yaw), dtype=torch.float64))
        return corners[:4, [0, 2]].numpy()
    a, b = footprint(a_centre, a_size, a_yaw), footprint(b_centre, b_size, b_yaw)
    low = np.minimum(a.min(0), b.min(0)) - 0.1
    scale = 100.0
    shape = tuple(np.ceil((np.maximum(a.max(0), b.max(0)) + 0.1 - low) * scale).astype(int) + 1)
    masks = []
    for polygon in (a, b):
        canvas = np.zeros(shape[::-1], np.uint8)
        cv2.fillConvexPoly(canvas, np.round((polygon - low) * scale).astype(np.int32), 1)
        masks.append(canvas.astype(bool))
    return float((masks[0] & masks[1]).sum() / (masks[0] | masks[1]).sum())


@pytest.fixture(autouse=True)
def one_thread():
    """Tiny tensors: one intra-op thread is fastest, and far faster on a shared, loaded CPU."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    root = write_box_scene(tmp_path_factory.mktemp("boxes"))
    sequence = read_kitti360(root, SEQUENCE)
    config = scene_config()
    targets, _ = find_targets(visible_ids_by_frame(sequence, config.targets), config.targets,
                              sequence.name)
    return sequence, config, targets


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

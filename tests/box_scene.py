"""A hand-made box scene for the auto-labeling tests (masks = filled hulls of projected boxes).

``write_box_scene`` writes a tiny KITTI-360-layout sequence whose car masks are the exact
silhouettes of cuboids, so a labeler that works must recover the cuboids; ``scene`` is that
sequence with its config and targets, ``one_thread`` the autouse fixture the tests that use it
import. Ground truth is used only to *evaluate* results.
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
from vsrd.autolabel.config import AutolabelConfig, TargetConfig, quick_preset
from vsrd.autolabel.targets import find_targets, visible_ids_by_frame
from vsrd.data.kitti360 import read_kitti360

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

"""A toy scene for detector tests and smoke checks: flat-shaded boxes on a plain background.

Writes a sequence in the plain folder layout (:mod:`vsrd.data.folder`) and KITTI labels for it.
Each car is a box standing on the ground plane, drawn face by face far-to-near with one colour per
face kind (front, back, sides, top), so depth, size and heading are all visible in the image.
Camera frame (x right, y down, z forward), metres, radians, pixels.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import torch
from PIL import Image

from vsrd.data.kitti_labels import kitti_object_from_box, write_kitti_labels, write_text_atomic
from vsrd.geometry import box_corners, project_points, projected_box_2d

FACES: tuple[tuple[tuple[int, ...], tuple[int, int, int]], ...] = (
    ((0, 1, 5, 4), (220, 40, 40)),  # front (local +x): red
    ((3, 2, 6, 7), (40, 40, 220)),  # back: blue
    ((0, 3, 7, 4), (40, 180, 40)),  # side (local +z): green
    ((1, 2, 6, 5), (40, 120, 40)),  # side (local -z): dark green
    ((4, 5, 6, 7), (200, 200, 200)),  # top: light grey
)
"""Box faces (corner indices, :data:`vsrd.conventions.CORNER_SIGNS` order) and their colours."""


@dataclass(frozen=True)
class ToySceneConfig:
    """What the toy scene contains."""

    image_size: tuple[int, int] = (160, 64)
    """(W, H) pixels."""
    focal: float = 100.0
    """Focal length, pixels."""
    camera_height: float = 1.55
    """Height of the camera above the ground plane, metres."""
    cars_per_frame: tuple[int, int] = (1, 3)
    """Inclusive range of the number of cars in a frame."""
    depth_range: tuple[float, float] = (6.0, 20.0)
    """Depth range of car centres, metres."""
    lateral_range: tuple[float, float] = (-4.0, 4.0)
    """Range of x of car centres, metres."""
    size_low: tuple[float, float, float] = (3.5, 1.5, 1.6)
    """Smallest (length, height, width), metres."""
    size_high: tuple[float, float, float] = (4.5, 1.8, 1.9)
    """Largest (length, height, width), metres."""
    background: tuple[int, int, int] = (110, 110, 110)
    """Background colour."""


def toy_intrinsics(config: ToySceneConfig) -> np.ndarray:
    width, height = config.image_size
    return np.array(
        [[config.focal, 0, (width - 1) / 2], [0, config.focal, (height - 1) / 3], [0, 0, 1]],
        dtype=np.float64,
    )


def draw_boxes(
    centres: np.ndarray, sizes: np.ndarray, yaws: np.ndarray, intrinsics: np.ndarray,
    config: ToySceneConfig,
) -> tuple[np.ndarray, np.ndarray]:
    """RGB image (H, W, 3) uint8 and instance ids (H, W) uint16 (car k has id k + 1)."""
    width, height = config.image_size
    image = np.empty((height, width, 3), dtype=np.uint8)
    image[:] = config.background
    ids = np.zeros((height, width), dtype=np.uint16)
    corners = box_corners(torch.from_numpy(centres), torch.from_numpy(sizes), torch.from_numpy(yaws))
    camera = torch.from_numpy(intrinsics).expand(len(centres), 3, 3)
    pixels = project_points(corners, camera).numpy()
    corners = corners.numpy()
    faces = []
    for car in range(len(centres)):
        for indices, colour in FACES:
            depth = corners[car, list(indices), 2].mean()
            faces.append((depth, car, indices, colour))
    for _, car, indices, colour in sorted(faces, key=lambda face: -face[0]):
        polygon = np.round(pixels[car, list(indices)] * 16).astype(np.int32)
        cv2.fillConvexPoly(image, polygon, colour, lineType=cv2.LINE_AA, shift=4)
        cv2.fillConvexPoly(ids, polygon, car + 1, shift=4)
    return image, ids


def write_toy_sequence(
    folder: Path, labels_root: Path, frames: int, seed: int, config: ToySceneConfig = ToySceneConfig()
) -> None:
    """Write ``folder`` (plain layout: images/, instances/, poses.txt, intrinsics.txt) and
    ``labels_root/<folder name>/<frame:010d>.txt`` (15-column ground truth)."""
    rng = np.random.default_rng(seed)
    folder = Path(folder)
    intrinsics = toy_intrinsics(config)
    (folder / "images").mkdir(parents=True, exist_ok=True)
    (folder / "instances").mkdir(parents=True, exist_ok=True)
    write_text_atomic(folder / "intrinsics.txt", " ".join(f"{v:.6f}" for v in intrinsics.ravel()) + "\n")
    pose_lines = []
    for frame in range(frames):
        count = int(rng.integers(config.cars_per_frame[0], config.cars_per_frame[1] + 1))
        sizes = rng.uniform(config.size_low, config.size_high, size=(count, 3))
        depth = rng.uniform(*config.depth_range, size=count)
        lateral = rng.uniform(*config.lateral_range, size=count)
        centres = np.stack([lateral, config.camera_height - sizes[:, 1] / 2, depth], axis=-1)
        yaws = rng.uniform(-math.pi, math.pi, size=count)
        image, ids = draw_boxes(centres, sizes, yaws, intrinsics, config)
        name = f"{frame:010d}.png"
        Image.fromarray(image).save(folder / "images" / name)
        Image.fromarray(ids).save(folder / "instances" / name)
        pose = np.eye(4)
        pose[:3, :3] = [[1, 0, 0], [0, 0, 1], [0, -1, 0]]  # camera y down = world -z
        pose_lines.append(" ".join([str(frame), *(f"{v:.6f}" for v in pose.ravel())]))
        boxes, valid = projected_box_2d(
            box_corners(torch.from_numpy(centres), torch.from_numpy(sizes), torch.from_numpy(yaws)),
            torch.from_numpy(intrinsics).expand(count, 3, 3), config.image_size,
        )
        objects = [
            kitti_object_from_box(centres[k], sizes[k], float(yaws[k]), tuple(boxes[k].tolist()))
            for k in range(count) if bool(valid[k])
        ]
        write_kitti_labels(Path(labels_root) / folder.name / f"{frame:010d}.txt", objects)
    write_text_atomic(folder / "poses.txt", "\n".join(pose_lines) + "\n")

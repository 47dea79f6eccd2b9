"""A small hand-made scene in the documented file formats, for report tests and visual checks.

A camera drives along world +x (1 m per frame, no pitch or roll, 1.55 m above the ground) past
parked cars. Instance maps are the exact cuboid silhouettes of the ground-truth boxes; pseudo
labels and predictions are the ground truth moved by known offsets. Nothing here is the
synthetic benchmark generator (``vsrd synth``): it only feeds the pictures.

Run ``python -m vsrd.report.example OUT`` to write the scene and its report under ``OUT``.
"""

from __future__ import annotations

import json
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from PIL import Image

from vsrd.data.kitti360 import decode_kitti360_instances
from vsrd.data.kitti_labels import kitti_object_from_box, write_kitti_labels
from vsrd.data.sequence import CameraBox, Frame, GroundTruth, GroundTruthBox, Sequence
from vsrd.report.masks import box_silhouette_renderer, pixel_rays, render_label_map

SEQUENCE_NAME = "2013_05_28_drive_0000_sync"
CAMERA_AXES = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
"""Columns = camera x, y, z in the world: camera forward = world +x, camera down = world -z."""

CAMERA_HEIGHT = 1.55
CAR_SEMANTIC_ID = 26

# (world x, world y, yaw about world z, length, width, height): parked cars on both sides.
CARS: tuple[tuple[float, float, float, float, float, float], ...] = (
    (12.0, -3.2, 0.05, 4.2, 1.8, 1.5),
    (20.0, 3.5, -0.1, 4.0, 1.75, 1.45),
    (26.0, -3.0, 1.2, 4.4, 1.85, 1.6),
    (36.0, 0.5, 0.0, 4.0, 1.8, 1.5),
)
PSEUDO_OFFSET = np.array([0.3, 0.0, 0.6])
"""Pseudo labels = ground truth + this (camera frame, metres)."""
PREDICTION_OFFSET = np.array([-0.4, 0.0, -0.8])
"""Predictions = ground truth + this (camera frame, metres)."""


@dataclass(frozen=True)
class ExampleScene:
    """What :func:`write_example` wrote: the sequence model, its ground truth (never given to a
    labeler: this is a report fixture), and the folders of the documented outputs."""

    sequence: Sequence
    ground_truth: GroundTruth
    labels_dir: Path
    predictions_dir: Path
    evaluation_path: Path
    target_frames: list[int]


def intrinsics_for(width: int, height: int) -> np.ndarray:
    """KITTI-360-like pinhole matrix scaled to an image of ``width`` x ``height``."""
    scale = width / 1408.0
    return np.array([[552.55 * scale, 0.0, 682.05 * scale], [0.0, 552.55 * scale, 238.77 * height / 376.0], [0.0, 0.0, 1.0]])


def camera_to_world(frame: int) -> np.ndarray:
    pose = np.eye(4)
    pose[:3, :3] = CAMERA_AXES
    pose[:3, 3] = [float(frame), 0.0, CAMERA_HEIGHT]
    return pose


def instance_value(index: int) -> int:
    return CAR_SEMANTIC_ID * 1000 + index + 1


def ground_truth() -> GroundTruth:
    boxes = []
    for index, (x, y, yaw, length, width, height) in enumerate(CARS):
        c, s = np.cos(yaw), np.sin(yaw)
        rotation = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        boxes.append(GroundTruthBox(instance_value(index), rotation, np.array([x, y, height / 2]),
                                    np.array([length, height, width]), None, False))
    return GroundTruth(boxes)


def write_example(root: Path, width: int = 1408, height: int = 376, frames: int = 12) -> ExampleScene:
    """Write images, instance maps, labels, target records, predictions and an evaluation JSON."""
    root = Path(root)
    intrinsics = intrinsics_for(width, height)
    truth = ground_truth()
    frame_list = []
    for frame in range(frames):
        cam_to_world = camera_to_world(frame)
        boxes = truth.in_camera(frame, cam_to_world)
        ids = _instance_map(boxes, intrinsics, width, height)
        image_path = root / "images" / f"{frame:010d}.png"
        instance_path = root / "instances" / f"{frame:010d}.png"
        image_path.parent.mkdir(parents=True, exist_ok=True)
        instance_path.parent.mkdir(parents=True, exist_ok=True)
        Image.fromarray(_picture(ids, height, width)).save(image_path)
        Image.fromarray(ids.astype(np.uint16)).save(instance_path)
        frame_list.append(Frame(frame, image_path, instance_path, cam_to_world))
    sequence = Sequence(SEQUENCE_NAME, intrinsics, (width, height), frame_list, decode_kitti360_instances)

    labels_dir, predictions_dir = root / "autolabel", root / "predictions"
    targets = [frames // 4, (3 * frames) // 4]
    for frame in range(frames):
        boxes = truth.in_camera(frame, camera_to_world(frame))
        visible = set(sequence.instances(frame))
        pseudo = [b for b in boxes if b.instance_id in visible]
        confidences = [0.95 - 0.2 * i for i in range(len(pseudo))]
        write_kitti_labels(labels_dir / "labels" / SEQUENCE_NAME / f"{frame:010d}.txt", [
            kitti_object_from_box(b.centre + PSEUDO_OFFSET, b.size_lhw, b.yaw + 0.1, (0, 0, 1, 1), score)
            for b, score in zip(pseudo, confidences)
        ])
        write_kitti_labels(predictions_dir / SEQUENCE_NAME / f"{frame:010d}.txt", [
            kitti_object_from_box(b.centre + PREDICTION_OFFSET, b.size_lhw, b.yaw, (0, 0, 1, 1), 0.7)
            for b in pseudo
        ])
        if frame in targets:
            _write_record(labels_dir, sequence, frame, pseudo, confidences, frames)
    evaluation = {
        "Car": {kind: {metric: {str(t): {"easy": 50.0 + t, "moderate": 40.0 + t, "hard": 40.0 + t}
                                for t in (0.7, 0.5, 0.3)} for metric in ("3d", "bev", "2d")}
                for kind in ("AP40", "AP11")},
        "frames": frames, "gt": 30, "predictions": 30,
    }
    evaluation_path = root / "evaluation.json"
    evaluation_path.write_text(json.dumps(evaluation))
    return ExampleScene(sequence, truth, labels_dir, predictions_dir, evaluation_path, targets)


def _instance_map(boxes: list[CameraBox], intrinsics: np.ndarray, width: int, height: int) -> np.ndarray:
    """(H, W) KITTI-360 instance values of the boxes' exact silhouettes (7000 = road)."""
    ids = np.full((height, width), 7000, dtype=np.int64)
    if not boxes:
        return ids
    render = box_silhouette_renderer(
        torch.tensor(np.array([b.centre for b in boxes])),
        torch.tensor(np.array([b.size_lhw for b in boxes])),
        torch.tensor([b.yaw for b in boxes], dtype=torch.float64),
    )
    origins, directions, grid = pixel_rays(torch.tensor(intrinsics), torch.eye(4, dtype=torch.float64),
                                           (width, height), 1)
    in_front = torch.tensor([b.centre[2] > 0 for b in boxes])
    labels = render_label_map(render, origins, directions, grid, 65536) * in_front
    hit = labels.sum(dim=-1) > 0
    values = torch.tensor([b.instance_id for b in boxes])
    ids[hit.numpy()] = values[labels.argmax(dim=-1)].numpy()[hit.numpy()]
    return ids


def _picture(ids: np.ndarray, height: int, width: int) -> np.ndarray:
    """A plain street: sky above the horizon, road below, cars in grey shades."""
    rows = np.linspace(0.0, 1.0, height)[:, None, None]
    sky = np.array([150, 180, 215]) * (1 - rows) + np.array([200, 210, 220]) * rows
    road = np.array([95, 95, 100]) * np.ones_like(rows)
    picture = np.where(rows < 0.6, sky, road) * np.ones((1, width, 1))
    cars = ids % 1000 > 0
    picture[cars] = np.array([60, 60, 70]) + (ids[cars, None] % 7) * 12
    return picture.astype(np.uint8)


def _write_record(
    labels_dir: Path, sequence: Sequence, frame: int, boxes: list[CameraBox], confidences: list[float], frames: int
) -> None:
    """A target record in the auto-labeler's format; the target camera has no pitch, so the
    gravity-aligned frame is the camera frame."""
    group = [f for f in range(frame - 2, frame + 3) if 0 <= f < frames]
    steps = np.arange(0, 500, 10)
    record = {
        "sequence": sequence.name, "target_frame": frame, "group_frames": group,
        "source_frames": [f for f in range(frames) if f not in group],
        "instance_ids": [b.instance_id for b in boxes],
        "aligned_to_camera": np.eye(3).tolist(),
        "boxes": [
            {"instance_id": b.instance_id, "centre": (b.centre + PSEUDO_OFFSET).tolist(),
             "size_lhw": b.size_lhw.tolist(), "yaw": b.yaw + 0.1, "confidence": score,
             "centre_camera": (b.centre + PSEUDO_OFFSET).tolist(), "yaw_camera": b.yaw + 0.1}
            for b, score in zip(boxes, confidences)
        ],
        "loss_history": [
            {"step": int(s), "total": float(3 * np.exp(-s / 80) + 0.2), "projection": float(2 * np.exp(-s / 60) + 0.05),
             "silhouette": float(np.exp(-s / 120) + 0.1), "eikonal": float(0.01 + 0.005 * np.exp(-s / 50))}
            for s in steps
        ],
        "steps": 500, "seconds": 12.5, "preset": "paper", "config": {},
    }
    path = labels_dir / "targets" / sequence.name / f"{frame:010d}.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(record))


def main(argv: list[str]) -> None:
    from vsrd.report.build import build_report

    out = Path(argv[0] if argv else "report_example")
    scene = write_example(out / "scene")
    page = build_report(scene.sequence, scene.labels_dir, out / "report", predictions_dir=scene.predictions_dir,
                        ground_truth=scene.ground_truth, evaluation=scene.evaluation_path)
    print(page)


if __name__ == "__main__":
    main(sys.argv[1:])

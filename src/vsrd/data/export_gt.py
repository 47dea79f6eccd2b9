"""Per-frame KITTI ground-truth labels from a KITTI-360 sequence (for evaluation).

A frame's labels are the cars that have both a mask in that frame and a 3D box: 2D box = tight
box of the mask, truncation and occlusion 0 (the paper's protocol: KITTI-360 has neither). The
moving flag of each line goes into ``moving.json`` beside the label files:
``{"<label file stem>": [0 or 1 per line]}``. A synthetic sequence written with mask noise keeps
its noise-free instance maps under ``synthetic/<seq>/instance_exact/``; the ground truth takes
its masks from there (:func:`ground_truth_masks`), so a car the noisy masks miss, merge or
switch is still in the ground truth.
"""

from __future__ import annotations

import dataclasses
import json
import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from tqdm import tqdm

from vsrd.data.kitti360 import poses_path, read_cam0_to_world, read_kitti360, read_kitti360_ground_truth
from vsrd.data.kitti360_layout import exact_instance_dir, frame_file_name
from vsrd.data.kitti_labels import KittiObject, kitti_object_from_box, write_kitti_labels, write_text_atomic
from vsrd.data.sequence import GroundTruth, Sequence

log = logging.getLogger(__name__)

MOVING_FILE = "moving.json"
TRUE_POSES_FILE = "cam0_to_world_true.txt"
"""Noise-free poses beside ``cam0_to_world.txt`` (written by ``vsrd synth`` with pose noise)."""


def read_true_poses(root: Path, sequence: str) -> dict[int, np.ndarray]:
    """The true poses where a synthetic sequence has them (evaluation only), else none."""
    path = poses_path(root, sequence).with_name(TRUE_POSES_FILE)
    return read_cam0_to_world(path) if path.is_file() else {}


def ground_truth_masks(sequence: Sequence, root: Path) -> Sequence:
    """The sequence whose instance maps the ground truth uses (evaluation only).

    A synthetic sequence with mask noise has its noise-free maps under
    ``synthetic/<seq>/instance_exact/`` (one PNG per frame): then a copy of ``sequence`` whose
    frames read those; otherwise (KITTI-360, exact synthetic data) ``sequence`` itself.
    """
    folder = exact_instance_dir(Path(root), sequence.name)
    if not folder.is_dir():
        return sequence
    frames = [dataclasses.replace(frame, instance_path=folder / frame_file_name(frame.index))
              for frame in sequence.frames]
    return Sequence(sequence.name, sequence.intrinsics, sequence.image_size, frames, sequence.decode_instances)


@dataclass(frozen=True)
class ExportSummary:
    directory: Path
    frames: int
    boxes: int
    masks_without_box: int


def frame_ground_truth(
    sequence: Sequence, ground_truth: GroundTruth, frame: int, cam_to_world: np.ndarray | None = None
) -> tuple[list[KittiObject], list[bool], int]:
    """Labels and moving flags of one frame, and the count of car masks with no 3D box.

    ``cam_to_world`` is the frame's true pose: the camera frame is the image's, so ground truth
    goes there by the true pose even where the recorded one is noisy. Default: the recorded pose.
    """
    if cam_to_world is None:
        cam_to_world = sequence.frame(frame).cam_to_world
    instances = sequence.instances(frame)
    boxes = {box.instance_id: box for box in ground_truth.in_camera(frame, cam_to_world)}
    labels, moving, unmatched = [], [], 0
    for instance_id, instance in instances.items():
        box = boxes.get(instance_id)
        if box is None:
            unmatched += 1
            continue
        labels.append(kitti_object_from_box(box.centre, box.size_lhw, box.yaw, instance.box2d))
        moving.append(box.moving)
    return labels, moving, unmatched


def export_ground_truth(
    root: str | Path, sequence_name: str, out: str | Path, progress: bool = True
) -> ExportSummary:
    """Write ``<out>/<sequence>/<frame:010d>.txt`` for every frame and ``moving.json``.

    Every frame is read and checked before the first file is written, so bad input (a corrupt
    instance map, a missing XML) leaves no half-way output.
    """
    from vsrd.validation import ensure_output_folder

    sequence = ground_truth_masks(read_kitti360(root, sequence_name), Path(root))
    ground_truth = read_kitti360_ground_truth(root, sequence_name)
    true_poses = read_true_poses(Path(root), sequence_name)
    ensure_output_folder(Path(out))
    directory = Path(out) / sequence_name
    per_frame: list[tuple[str, list[KittiObject], list[bool]]] = []
    total_unmatched = 0
    for frame in tqdm(sequence.frame_indices, desc=f"export-gt {sequence_name}", unit="frame",
                      disable=not progress):
        pose = true_poses.get(frame, sequence.frame(frame).cam_to_world)
        labels, moving, unmatched = frame_ground_truth(sequence, ground_truth, frame, pose)
        per_frame.append((f"{frame:010d}", labels, moving))
        total_unmatched += unmatched
    for stem, labels, _ in per_frame:
        write_kitti_labels(directory / f"{stem}.txt", labels)
    moving_flags = {stem: [int(flag) for flag in moving] for stem, _, moving in per_frame}
    write_text_atomic(directory / MOVING_FILE, json.dumps(moving_flags, indent=0, sort_keys=True))
    if total_unmatched:
        log.info("%s: %d car masks have no 3D box and were left out", sequence_name, total_unmatched)
    total_boxes = sum(len(labels) for _, labels, _ in per_frame)
    return ExportSummary(directory, len(sequence.frames), total_boxes, total_unmatched)

"""What a labeled target leaves on disk (formats: :mod:`vsrd.autolabel.run`'s docstring).

- :func:`group_labels`: KITTI objects of the boxes in every frame of the target's group
  (:func:`group_labels_by_instance`: the same by instance id, for the record's
  ``label_instance_ids``).
- :func:`target_record`: the JSON record of a finished target.
- :func:`write_target`: labels, then the scene state, then the record (the record last: its
  presence marks the target finished), each written atomically.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import torch

from vsrd.autolabel.config import AutolabelConfig
from vsrd.autolabel.loop import OptimisedBoxes
from vsrd.autolabel.motion import poses_at_times
from vsrd.autolabel.scoring import GroupProjection
from vsrd.autolabel.targets import Target
from vsrd.autolabel.views import TargetViews
from vsrd.conventions import CAR
from vsrd.data.kitti_labels import KittiObject, kitti_object_from_box, write_kitti_labels, write_text_atomic
from vsrd.files import save_torch_atomic
from vsrd.geometry import boxes_in_camera


def target_record_path(out: Path, sequence: str, frame: int) -> Path:
    return Path(out) / "targets" / sequence / f"{frame:010d}.json"


def scene_state_path(out: Path, sequence: str, frame: int) -> Path:
    """The optimised scene's ``state_dict`` (torch.save) beside the target record."""
    return Path(out) / "targets" / sequence / f"{frame:010d}.pt"


def label_path(out: Path, sequence: str, frame: int, folder: str = "labels") -> Path:
    """A frame's KITTI labels; ``folder`` ``labels_per_target`` holds each target's own labels
    where the static tracks are fused (:mod:`vsrd.autolabel.track_fusion`)."""
    return Path(out) / folder / sequence / f"{frame:010d}.txt"


def _in_camera(boxes: OptimisedBoxes, aligned_to_view: torch.Tensor) -> tuple[np.ndarray, np.ndarray]:
    centre, yaw = boxes_in_camera(torch.from_numpy(boxes.centre), torch.from_numpy(boxes.yaw),
                                  aligned_to_view)
    return centre.numpy(), yaw.numpy()


def group_labels(
    boxes: OptimisedBoxes,
    confidence: np.ndarray,
    group_views: TargetViews,
    projection: GroupProjection,
) -> dict[int, list[KittiObject]]:
    """KITTI labels of the boxes in every frame of the group, by frame (see
    :func:`group_labels_by_instance`)."""
    by_instance = group_labels_by_instance(boxes, confidence, group_views, projection)
    return {frame: list(objects.values()) for frame, objects in by_instance.items()}


def group_labels_by_instance(
    boxes: OptimisedBoxes,
    confidence: np.ndarray,
    group_views: TargetViews,
    projection: GroupProjection,
) -> dict[int, dict[int, KittiObject]]:
    """KITTI labels of the boxes in every frame of the group, by frame and instance id (in the
    boxes' order): static boxes carried there by the poses, moving ones at that frame's time
    (``projection.centre``); 2D box = the projected box (``projection``, from
    :func:`~vsrd.autolabel.scoring.project_group`); boxes that do not project into a frame, or
    lie behind its camera, are left out."""
    labels = {}
    for view, frame in enumerate(group_views.frames):
        if projection.centre is None:
            centre, yaw = _in_camera(boxes, group_views.aligned_to_view[view])
        else:
            moved, turned = boxes_in_camera(projection.centre[view], projection.yaw[view],
                                            group_views.aligned_to_view[view])
            centre, yaw = moved.numpy(), turned.numpy()
        objects = {}
        for box in range(len(boxes.instance_ids)):
            if not bool(projection.valid[view, box]) or centre[box, 2] <= 0:
                continue
            objects[int(boxes.instance_ids[box])] = kitti_object_from_box(
                centre[box], boxes.size[box], float(yaw[box]),
                tuple(float(v) for v in projection.boxes2d[view, box]),
                score=float(confidence[box]), type=CAR,
            )
        labels[frame] = objects
    return labels


def target_record(
    target: Target,
    boxes: OptimisedBoxes,
    confidence: np.ndarray,
    views: TargetViews,
    config: AutolabelConfig,
) -> dict:
    """The JSON record of one finished target."""
    target_camera = torch.eye(4, dtype=torch.float64)
    target_camera[:3, :3] = views.aligned_to_camera.double().cpu()
    centre_camera, yaw_camera = _in_camera(boxes, target_camera)
    motion = motion_fields(boxes, target_camera)
    return {
        "sequence": target.sequence,
        "target_frame": target.target_frame,
        "group_frames": list(target.group_frames),
        "source_frames": list(target.source_frames),
        "instance_ids": list(target.instance_ids),
        "dropped_ids": list(target.dropped_ids),
        "gap_filled_ids": list(target.gap_filled_ids),
        "track_filled_ids": list(target.track_filled_ids),
        **({} if boxes.unknown_views is None else {"track_outlier_views": {
            str(i): frames for i, frames in boxes.unknown_views.items()}}),
        **({} if boxes.pose_corrections is None else {"pose_corrections": boxes.pose_corrections}),
        **({} if not config.robust.pose_smoothing_frames else {
            "pose_smoothing_frames": config.robust.pose_smoothing_frames}),
        "aligned_to_camera": views.aligned_to_camera.double().cpu().tolist(),
        "boxes": [
            {
                "instance_id": int(boxes.instance_ids[n]),
                "centre": boxes.centre[n].tolist(),
                "size_lhw": boxes.size[n].tolist(),
                "yaw": float(boxes.yaw[n]),
                "confidence": float(confidence[n]),
                "centre_camera": centre_camera[n].tolist(),
                "yaw_camera": float(yaw_camera[n]),
                **motion[n],
            }
            for n in range(len(boxes.instance_ids))
        ],
        "loss_history": boxes.loss_history,
        "steps": boxes.steps,
        "nonfinite_steps": boxes.nonfinite_steps,
        "seconds": boxes.seconds,
        "preset": config.preset,
        "config": config.to_dict(),
    }


def motion_fields(boxes: OptimisedBoxes, target_camera: torch.Tensor) -> list[dict]:
    """Per box, the record's motion fields (none in a static world): ``moving``, ``speed``
    (m/s along ``heading``, the aligned-frame yaw of the direction of travel), ``yaw_rate``
    (rad/s) and, for a moving box, ``track_camera``: its centre at each optimisation view's
    time, in time order, in the target camera."""
    count = len(boxes.instance_ids)
    if boxes.moving is None:
        return [{} for _ in range(count)]
    times = np.sort(boxes.view_times) if boxes.view_times is not None else np.zeros(1)
    track, yaw = poses_at_times(boxes.centre, boxes.yaw, boxes.speed, boxes.yaw_rate, times)
    fields = []
    for n in range(count):
        entry = {"moving": bool(boxes.moving[n]), "speed": float(boxes.speed[n]),
                 "heading": float(boxes.yaw[n]), "yaw_rate": float(boxes.yaw_rate[n])}
        if boxes.moving[n]:
            points, _ = boxes_in_camera(track[:, n], yaw[:, n], target_camera)
            entry["track_camera"] = points.tolist()
        fields.append(entry)
    return fields


def write_target(
    out: Path,
    target: Target,
    boxes: OptimisedBoxes,
    labels: dict[int, list[KittiObject]],
    record: dict,
    label_folder: str = "labels",
) -> None:
    """Write a target's group labels (to ``OUT/<label_folder>``), its scene state (if any)
    and, last, its record."""
    for frame, objects in labels.items():
        write_kitti_labels(label_path(out, target.sequence, frame, label_folder), objects)
    if boxes.scene_state is not None:
        save_torch_atomic(boxes.scene_state, scene_state_path(out, target.sequence, target.target_frame))
    write_text_atomic(target_record_path(out, target.sequence, target.target_frame),
                      json.dumps(record, indent=1))

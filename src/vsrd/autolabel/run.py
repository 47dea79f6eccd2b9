"""Label a whole sequence: every target (or one shard of them), atomic outputs, resumable.

Outputs under ``out``:

- ``config.json``: the resolved configuration of the run.
- ``targets/<sequence>/<target_frame:010d>.json``: one record per target (boxes in the aligned
  target frame and in the target camera, confidences, loss history, timing, config). Written
  last, so its presence marks the target finished; a rerun skips finished targets.
- ``targets/<sequence>/<target_frame:010d>.pt``: the optimised scene's ``state_dict`` (boxes'
  raw parameters, residual field), for reports; written just before the record.
- ``labels/<sequence>/<frame:010d>.txt``: KITTI labels (16 columns, score = confidence) for every
  frame of the target's group, boxes carried there by the poses (static world assumption), 2D
  box = the projected box clipped to the image; boxes that project outside a frame are left out.

Reads only the :class:`~vsrd.data.sequence.Sequence` (masks, poses, intrinsics), never 3D ground
truth.
"""

from __future__ import annotations

import json
import logging
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from vsrd.autolabel.config import AutolabelConfig
from vsrd.autolabel.fast import optimise_target_fast
from vsrd.autolabel.optimize import (
    OptimisedBoxes,
    TargetViews,
    boxes_in_camera,
    load_views,
    optimise_target,
    score_boxes,
)
from vsrd.autolabel.targets import Target, find_targets, spread_evenly, visible_ids_by_frame
from vsrd.conventions import CAR
from vsrd.data.kitti_labels import KittiObject, kitti_object_from_box, write_kitti_labels, write_text_atomic
from vsrd.data.sequence import DataError, Sequence
from vsrd.files import save_torch_atomic
from vsrd.geometry import project_boxes

log = logging.getLogger(__name__)


def target_record_path(out: Path, sequence: str, frame: int) -> Path:
    return Path(out) / "targets" / sequence / f"{frame:010d}.json"


def scene_state_path(out: Path, sequence: str, frame: int) -> Path:
    """The optimised scene's ``state_dict`` (torch.save) beside the target record."""
    return Path(out) / "targets" / sequence / f"{frame:010d}.pt"


def label_path(out: Path, sequence: str, frame: int) -> Path:
    return Path(out) / "labels" / sequence / f"{frame:010d}.txt"


def restrict_frames(sequence: Sequence, frames: tuple[int, int] | None) -> Sequence:
    """The sequence limited to frames ``a <= index < b`` (targets and sources alike)."""
    if frames is None:
        return sequence
    start, stop = frames
    kept = [frame for frame in sequence.frames if start <= frame.index < stop]
    if not kept:
        raise DataError(f"{sequence.name}: no usable frame in the range {start}:{stop}")
    return Sequence(sequence.name, sequence.intrinsics, sequence.image_size, kept,
                    sequence.decode_instances)


def shard_of(items: list, index: int, count: int) -> list:
    """Items whose position is ``index`` modulo ``count``."""
    if count < 1 or not 0 <= index < count:
        raise ValueError(f"shard {index}/{count}: need 0 <= i < n")
    return items[index::count]


def group_labels(
    boxes: OptimisedBoxes, confidence: np.ndarray, group_views: TargetViews, near: float
) -> dict[int, list[KittiObject]]:
    """KITTI labels of the boxes in every frame of the group (static world), by frame."""
    projected, valid = project_boxes(
        torch.from_numpy(boxes.centre).float(), torch.from_numpy(boxes.size).float(),
        torch.from_numpy(boxes.yaw).float(), group_views.aligned_to_view.cpu(),
        group_views.intrinsics.cpu(), group_views.image_size, near,
    )
    labels = {}
    for view, frame in enumerate(group_views.frames):
        centre, yaw = boxes_in_camera(boxes, group_views.aligned_to_view[view])
        objects = []
        for box in range(len(boxes.instance_ids)):
            if not bool(valid[view, box]) or centre[box, 2] <= 0:
                continue
            objects.append(kitti_object_from_box(
                centre[box], boxes.size[box], float(yaw[box]),
                tuple(float(v) for v in projected[view, box]), score=float(confidence[box]),
                type=CAR,
            ))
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
    centre_camera, yaw_camera = boxes_in_camera(boxes, target_camera)
    return {
        "sequence": target.sequence,
        "target_frame": target.target_frame,
        "group_frames": list(target.group_frames),
        "source_frames": list(target.source_frames),
        "instance_ids": list(target.instance_ids),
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


def label_target(
    sequence: Sequence,
    target: Target,
    out: Path,
    config: AutolabelConfig,
    device: str = "cpu",
    on_log: Callable[[dict[str, float]], None] | None = None,
) -> dict:
    """Optimise one target, write its group's labels, then its record; returns the record."""
    views = load_views(sequence, target, target.view_frames, config.targets,
                       with_sdfs=config.losses.use_silhouette)
    optimise = optimise_target if config.fast is None else optimise_target_fast
    boxes = optimise(views, config, device, on_log=on_log)
    del views
    group_views = load_views(sequence, target, target.group_frames, config.targets, with_sdfs=False)
    confidence = score_boxes(boxes, group_views, config.optim.projection_near)
    for frame, objects in group_labels(
        boxes, confidence, group_views, config.optim.projection_near
    ).items():
        write_kitti_labels(label_path(out, sequence.name, frame), objects)
    record = target_record(target, boxes, confidence, group_views, config)
    if boxes.scene_state is not None:
        save_torch_atomic(boxes.scene_state, scene_state_path(out, sequence.name, target.target_frame))
    write_text_atomic(target_record_path(out, sequence.name, target.target_frame),
                      json.dumps(record, indent=1))
    return record


@dataclass
class RunSummary:
    """What a run did. ``targets``: this shard's targets; ``labeled``: newly finished;
    ``existing``: skipped as already finished; ``skipped``: (frame, reason) of groups without
    enough sources (whole sequence, not only this shard)."""

    targets: int = 0
    labeled: int = 0
    existing: int = 0
    skipped: list[tuple[int, str]] = field(default_factory=list)


def select_targets(
    targets: list, shard: tuple[int, int], max_targets: int | None, spread: bool = False
) -> list:
    """This shard's share of ``targets``, cut to ``max_targets``: the first ones, or with
    ``spread`` ones spread evenly over the shard's list (a preview of a whole sequence).

    >>> select_targets(list(range(10)), (0, 1), 3)
    [0, 1, 2]
    >>> select_targets(list(range(10)), (0, 1), 3, spread=True)
    [1, 5, 8]
    """
    mine = shard_of(targets, *shard)
    if max_targets is None or max_targets >= len(mine):
        return mine
    if not spread:
        return mine[:max_targets]
    return [mine[i] for i in spread_evenly(list(range(len(mine))), max_targets)] if max_targets else []


def plan_targets(
    sequence: Sequence,
    config: AutolabelConfig,
    shard: tuple[int, int] = (0, 1),
    max_targets: int | None = None,
    spread: bool = False,
) -> tuple[list[Target], list[tuple[int, str]]]:
    """This shard's targets (see :func:`select_targets`) and the groups skipped."""
    ids = visible_ids_by_frame(sequence, config.targets)
    targets, skipped = find_targets(ids, config.targets, sequence.name)
    mine = select_targets(targets, shard, max_targets, spread)
    return mine, [(s.target_frame, s.reason) for s in skipped]


def label_sequence(
    sequence: Sequence,
    out: Path,
    config: AutolabelConfig,
    device: str = "cpu",
    shard: tuple[int, int] = (0, 1),
    max_targets: int | None = None,
    progress: bool = True,
    spread: bool = False,
) -> RunSummary:
    """Label this shard's targets of a sequence; finished targets (record present) are skipped."""
    from tqdm import tqdm

    out = Path(out)
    write_text_atomic(out / "config.json", json.dumps(config.to_dict(), indent=1))
    targets, skipped = plan_targets(sequence, config, shard, max_targets, spread)
    for frame, reason in skipped:
        log.info("%s: skipping target frame %d: %s", sequence.name, frame, reason)
    summary = RunSummary(targets=len(targets), skipped=skipped)
    bar = tqdm(targets, desc=f"autolabel {sequence.name}", unit="target", disable=not progress)
    for target in bar:
        if target_record_path(out, sequence.name, target.target_frame).is_file():
            summary.existing += 1
            continue
        bar.set_postfix(frame=target.target_frame)
        on_log = lambda record: bar.set_postfix(  # noqa: E731
            frame=target.target_frame, step=record["step"], loss=f"{record['total']:.3f}")
        label_target(sequence, target, out, config, device, on_log=on_log)
        summary.labeled += 1
    return summary

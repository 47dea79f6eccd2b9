"""AP of a list of frames (:func:`evaluate_frames`) and its text table (:func:`format_table`)."""

from __future__ import annotations

import logging
from collections.abc import Sequence

from vsrd.data.kitti_labels import KittiObject
from vsrd.evaluation.config import EvaluationConfig, EvaluationResult, ObjectKind, overlap_key
from vsrd.evaluation.engine import bucket_frames, frame_arrays, ignore_flags, interpolated_precision, mean_precision
from vsrd.recall_thresholds import small_set_warning

log = logging.getLogger(__name__)


def evaluate_frames(
    gt: Sequence[Sequence[KittiObject]],
    pred: Sequence[Sequence[KittiObject]],
    *,
    gt_moving: Sequence[Sequence[int]] | None = None,
    objects: ObjectKind = "all",
    min_frame_confidence: float | None = None,
    config: EvaluationConfig = EvaluationConfig(),
) -> EvaluationResult:
    """KITTI AP of predictions against ground truth, frame by frame.

    Args:
        gt: per frame, the GT labels (any classes; only ``config.class_name`` and its neighbours
            matter).
        pred: per frame, the predictions; each needs a ``score``.
        gt_moving: per frame and GT label, whether the object moves (bool or 0 / 1); needed
            unless ``objects == "all"``.
        objects: ``"static"`` / ``"moving"`` counts only that kind of GT; the other kind is
            ignored (predictions matched to it are consumed without counting).
        min_frame_confidence: keep only frames whose mean prediction score (class predictions)
            is at least this; a frame without predictions has mean 0, so it is kept only for
            thresholds <= 0. None keeps every frame.
        config: classes, metrics, overlaps, difficulties, recall sets.
    """
    if len(gt) != len(pred):
        raise ValueError(f"{len(gt)} GT frames but {len(pred)} prediction frames")
    if objects not in ("all", "static", "moving"):
        raise ValueError(f"objects must be all, static or moving, not {objects!r}")
    if objects != "all" and gt_moving is None:
        raise ValueError(f"objects={objects!r} needs gt_moving flags")
    if gt_moving is not None:
        if len(gt_moving) != len(gt):
            raise ValueError(f"{len(gt)} GT frames but {len(gt_moving)} moving-flag frames")
        for index, (labels, flags) in enumerate(zip(gt, gt_moving)):
            if len(labels) != len(flags):
                raise ValueError(f"frame {index}: {len(labels)} GT labels, {len(flags)} moving flags")
    for index, detections in enumerate(pred):
        if any(detection.score is None for detection in detections):
            raise ValueError(f"frame {index}: a prediction has no score")

    frames = [
        frame_arrays(
            labels,
            detections,
            None if gt_moving is None else gt_moving[index],
            objects,
            config,
        )
        for index, (labels, detections) in enumerate(zip(gt, pred))
    ]
    if min_frame_confidence is not None:
        frames = [frame for frame in frames if frame.mean_score >= min_frame_confidence]

    buckets = bucket_frames(frames, config)
    ap: dict[str, dict[str, dict[str, dict[str, float | None]]]] = {
        recall_set: {metric: {} for metric in config.metrics} for recall_set in config.recall_sets
    }
    counted_gt: dict[str, int] = {}
    warnings: list[str] = []
    for difficulty in config.difficulties:
        flags = [ignore_flags(bucket, difficulty) for bucket in buckets]
        counted = int(sum((gt_ignore == 0).sum() for gt_ignore, _ in flags))
        counted_gt[difficulty.name] = counted
        warning = small_set_warning(difficulty.name, counted, config.recall_steps)
        if warning is not None and config.recall_thresholds == "devkit":
            log.warning(warning)
            warnings.append(warning)
        for metric in config.metrics:
            for overlap in config.overlaps:
                precision = interpolated_precision(
                    buckets, flags, metric, overlap, counted, config
                )
                for recall_set in config.recall_sets:
                    by_difficulty = ap[recall_set][metric].setdefault(overlap_key(overlap), {})
                    by_difficulty[difficulty.name] = mean_precision(precision, recall_set)
    return EvaluationResult(
        class_name=config.class_name,
        ap=ap,
        frames=len(frames),
        gt=int(sum(frame.counted_kind.sum() for frame in frames)),
        predictions=int(sum(frame.det_is_class.sum() for frame in frames)),
        counted_gt=counted_gt,
        warnings=tuple(warnings),
    )


def format_table(result: EvaluationResult | dict) -> str:
    """A text table per recall set: rows ``metric@overlap``, columns Easy / Moderate / Hard.

    Accepts an :class:`EvaluationResult` or its JSON dict (as :func:`evaluate_directories`
    returns).
    """
    data = result.to_json() if isinstance(result, EvaluationResult) else result
    class_name = next(
        key for key in data if key not in ("frames", "gt", "predictions", "warnings")
    )
    lines = [
        f"{class_name}: {data['frames']} frames, {data['gt']} GT boxes, "
        f"{data['predictions']} predictions"
    ]
    for recall_set, metrics in data[class_name].items():
        difficulties = list(next(iter(next(iter(metrics.values())).values())))
        header = f"{recall_set + ' (%)':<12}" + "".join(
            f"{name.capitalize():>10}" for name in difficulties
        )
        lines += ["", header, "-" * len(header)]
        for metric, by_overlap in metrics.items():
            for overlap, values in by_overlap.items():
                cells = "".join(
                    f"{'n/a':>10}" if value is None else f"{value:>10.2f}"
                    for value in values.values()
                )
                lines.append(f"{metric + '@' + overlap:<12}{cells}")
    if data.get("warnings"):
        lines += [""] + [f"WARNING {text}" for text in data["warnings"]]
    return "\n".join(lines)

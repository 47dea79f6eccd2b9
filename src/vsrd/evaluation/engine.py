"""The vectorised engine: frames as arrays (:class:`FrameArrays`), padded into same-size :class:`Bucket` s,
ignore flags per difficulty, true-positive scores, TP/FP counts per threshold and interpolated precision."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from vsrd.data.kitti_labels import KittiObject
from vsrd.evaluation.config import RECALL_SET_STEPS, Difficulty, EvaluationConfig, ObjectKind
from vsrd.iou import bev_and_3d_iou, iou_2d
from vsrd.recall_thresholds import step_thresholds


@dataclass(frozen=True)
class FrameArrays:
    """One frame's labels as arrays (G ground-truth boxes, D detections)."""

    gt_box2d: np.ndarray  # (G, 4) pixels
    dontcare_box2d: np.ndarray  # (C, 4) pixels
    gt_box3d: np.ndarray  # (G, 7) iou.BOX3D_COLUMNS
    gt_class_state: np.ndarray  # (G,) 1 evaluated class, 0 neighbour class, -1 other
    gt_occlusion: np.ndarray  # (G,)
    gt_truncation: np.ndarray  # (G,)
    counted_kind: np.ndarray  # (G,) bool: evaluated class and of the selected object kind
    det_box2d: np.ndarray  # (D, 4)
    det_box3d: np.ndarray  # (D, 7)
    det_score: np.ndarray  # (D,)
    det_is_class: np.ndarray  # (D,) bool
    mean_score: float


@dataclass(frozen=True)
class Bucket:
    """Frames padded to one size: F frames, Gb GT slots, Db detection slots."""

    gt_present: np.ndarray  # (F, Gb) bool
    gt_height: np.ndarray  # (F, Gb) pixels
    gt_class_state: np.ndarray  # (F, Gb)
    gt_occlusion: np.ndarray  # (F, Gb)
    gt_truncation: np.ndarray  # (F, Gb)
    counted_kind: np.ndarray  # (F, Gb) bool
    det_present: np.ndarray  # (F, Db) bool
    det_height: np.ndarray  # (F, Db) pixels
    det_is_class: np.ndarray  # (F, Db) bool
    det_score: np.ndarray  # (F, Db)
    overlaps: dict[str, np.ndarray]  # metric -> (F, Gb, Db)
    in_dontcare: np.ndarray  # (F, Db): largest share of each detection's 2D box in a DontCare box


def _box3d(label: KittiObject) -> list[float]:
    return [*label.centre, *label.size_lhw, label.rotation_y]


def frame_arrays(
    labels: Sequence[KittiObject],
    detections: Sequence[KittiObject],
    moving: Sequence[int] | None,
    objects: ObjectKind,
    config: EvaluationConfig,
) -> FrameArrays:
    """One frame's GT labels and detections as arrays: class states, difficulty attributes, the
    static / moving exclusion of ``objects`` (``moving``: one 0/1 flag per GT label, or None)."""
    class_name = config.class_name.lower()
    neighbours = {name.lower() for name in config.neighbour_classes}
    dontcare = config.dontcare_class.lower()
    state = [
        1 if label.type.lower() == class_name else 0 if label.type.lower() in neighbours else -1
        for label in labels
    ]
    if objects == "all" or moving is None:
        of_kind = [True] * len(labels)
    else:
        of_kind = [bool(flag) == (objects == "moving") for flag in moving]
    det_is_class = np.array([d.type.lower() == class_name for d in detections], dtype=bool)
    scores = np.array([float(d.score) for d in detections], dtype=np.float64)
    class_scores = scores[det_is_class]
    return FrameArrays(
        gt_box2d=np.array([label.box2d for label in labels], dtype=np.float64).reshape(-1, 4),
        dontcare_box2d=np.array(
            [label.box2d for label in labels if label.type.lower() == dontcare],
            dtype=np.float64,
        ).reshape(-1, 4),
        gt_box3d=np.array([_box3d(label) for label in labels], dtype=np.float64).reshape(-1, 7),
        gt_class_state=np.array(state, dtype=np.int8),
        gt_occlusion=np.array([label.occlusion for label in labels], dtype=np.float64),
        gt_truncation=np.array([label.truncation for label in labels], dtype=np.float64),
        counted_kind=(np.array(state, dtype=np.int8) == 1) & np.array(of_kind, dtype=bool),
        det_box2d=np.array([d.box2d for d in detections], dtype=np.float64).reshape(-1, 4),
        det_box3d=np.array([_box3d(d) for d in detections], dtype=np.float64).reshape(-1, 7),
        det_score=scores,
        det_is_class=det_is_class,
        mean_score=float(class_scores.mean()) if len(class_scores) else 0.0,
    )


def _padded_size(count: int) -> int:
    """Smallest power of two >= count (at least 1): frames of similar sizes share a bucket."""
    return 1 << max(count - 1, 0).bit_length()


_UNIT_BOX3D = np.array([0.0, 0.0, 10.0, 1.0, 1.0, 1.0, 0.0])
_UNIT_BOX2D = np.array([0.0, 0.0, 1.0, 1.0])
_EMPTY_BOX2D = np.array([-1.0, -1.0, -1.0, -1.0])  # padding DontCare slot: contains nothing


def _share_inside(boxes: np.ndarray, regions: np.ndarray) -> np.ndarray:
    """Intersection of 2D boxes with regions over the boxes' own area (the devkit's criterion 0),
    broadcast; 0 for boxes of no area."""
    width = np.minimum(boxes[..., 2], regions[..., 2]) - np.maximum(boxes[..., 0], regions[..., 0])
    height = np.minimum(boxes[..., 3], regions[..., 3]) - np.maximum(boxes[..., 1], regions[..., 1])
    intersection = np.clip(width, 0, None) * np.clip(height, 0, None)
    area = (boxes[..., 2] - boxes[..., 0]) * (boxes[..., 3] - boxes[..., 1])
    return np.where(area > 0, intersection / np.where(area > 0, area, 1.0), 0.0)


def bucket_frames(frames: list[FrameArrays], config: EvaluationConfig) -> list[Bucket]:
    """Frames grouped by padded (GT, detection) counts, each group padded into one :class:`Bucket`
    with its pairwise overlaps, so the matching runs batched over the frames of a bucket."""
    groups: dict[tuple[int, int], list[FrameArrays]] = {}
    for frame in frames:
        size = (_padded_size(len(frame.gt_box2d)), _padded_size(len(frame.det_box2d)))
        groups.setdefault(size, []).append(frame)
    return [_pad_bucket(group, *size, config) for size, group in sorted(groups.items())]


def _pad(values: list[np.ndarray], slots: int, fill: np.ndarray | float) -> np.ndarray:
    fill = np.asarray(fill, dtype=np.float64)
    out = np.empty((len(values), slots, *fill.shape), dtype=np.float64)
    out[...] = fill
    for row, value in enumerate(values):
        out[row, : len(value)] = value
    return out


def _pad_bucket(frames: list[FrameArrays], gt_slots: int, det_slots: int, config: EvaluationConfig) -> Bucket:
    gt_box2d = _pad([f.gt_box2d for f in frames], gt_slots, _UNIT_BOX2D)
    det_box2d = _pad([f.det_box2d for f in frames], det_slots, _UNIT_BOX2D)
    gt_box3d = _pad([f.gt_box3d for f in frames], gt_slots, _UNIT_BOX3D)
    det_box3d = _pad([f.det_box3d for f in frames], det_slots, _UNIT_BOX3D)
    unknown = set(config.metrics) - {"2d", "bev", "3d"}
    if unknown:
        raise ValueError(f"unknown metric(s) {sorted(unknown)}; use 2d, bev or 3d")
    overlaps = {"2d": iou_2d(gt_box2d[:, :, None], det_box2d[:, None, :])}
    if {"bev", "3d"} & set(config.metrics):
        overlaps["bev"], overlaps["3d"] = bev_and_3d_iou(gt_box3d[:, :, None], det_box3d[:, None, :])
    gt_count = np.array([len(f.gt_box2d) for f in frames])
    dontcare_slots = max(len(f.dontcare_box2d) for f in frames)
    dontcare_box2d = _pad([f.dontcare_box2d for f in frames], dontcare_slots, _EMPTY_BOX2D)
    in_dontcare = np.zeros(det_box2d.shape[:2])
    if dontcare_slots:
        in_dontcare = _share_inside(det_box2d[:, None, :], dontcare_box2d[:, :, None]).max(axis=1)
    det_count = np.array([len(f.det_box2d) for f in frames])
    return Bucket(
        gt_present=np.arange(gt_slots)[None, :] < gt_count[:, None],
        gt_height=gt_box2d[..., 3] - gt_box2d[..., 1],
        gt_class_state=_pad([f.gt_class_state for f in frames], gt_slots, -1).astype(np.int8),
        gt_occlusion=_pad([f.gt_occlusion for f in frames], gt_slots, 0.0),
        gt_truncation=_pad([f.gt_truncation for f in frames], gt_slots, 0.0),
        counted_kind=_pad([f.counted_kind for f in frames], gt_slots, 0.0).astype(bool),
        det_present=np.arange(det_slots)[None, :] < det_count[:, None],
        det_height=np.abs(det_box2d[..., 3] - det_box2d[..., 1]),
        det_is_class=_pad([f.det_is_class for f in frames], det_slots, 0.0).astype(bool),
        det_score=_pad([f.det_score for f in frames], det_slots, 0.0),
        overlaps=overlaps,
        in_dontcare=in_dontcare,
    )


def ignore_flags(bucket: Bucket, difficulty: Difficulty) -> tuple[np.ndarray, np.ndarray]:
    """The devkit's ``ignored_gt`` (F, Gb) and ``ignored_det`` (F, Db): 0 counts, 1 ignored,
    -1 not part of the evaluation (other class or padding)."""
    too_hard = (
        (bucket.gt_occlusion > difficulty.max_occlusion)
        | (bucket.gt_truncation > difficulty.max_truncation)
        | (bucket.gt_height <= difficulty.min_height)
    )
    is_class = bucket.gt_class_state == 1
    counts = is_class & bucket.counted_kind & ~too_hard
    ignored = (bucket.gt_class_state == 0) | (is_class & ~counts)
    gt_ignore = np.where(counts, 0, np.where(ignored, 1, -1)).astype(np.int8)
    gt_ignore[~bucket.gt_present] = -1
    det_ignore = np.where(
        bucket.det_height < difficulty.min_height, 1, np.where(bucket.det_is_class, 0, -1)
    ).astype(np.int8)
    det_ignore[~bucket.det_present] = -1
    return gt_ignore, det_ignore


def _true_positive_scores(
    bucket: Bucket, gt_ignore: np.ndarray, det_ignore: np.ndarray, metric: str, overlap: float
) -> np.ndarray:
    """Devkit pass 1 (no score threshold): each GT in order takes the highest-scoring free
    detection above the overlap; returns the scores of the true positives."""
    frames, gt_slots = gt_ignore.shape
    assigned = np.zeros(det_ignore.shape, dtype=bool)
    usable = det_ignore != -1
    rows = np.arange(frames)
    scores = []
    for g in range(gt_slots):
        candidate = usable & ~assigned & (bucket.overlaps[metric][:, g, :] > overlap)
        choice = np.argmax(np.where(candidate, bucket.det_score, -np.inf), axis=1)
        found = candidate.any(axis=1) & (gt_ignore[:, g] != -1)
        true_positive = found & (gt_ignore[:, g] == 0) & (det_ignore[rows, choice] == 0)
        scores.append(bucket.det_score[rows, choice][true_positive])
        assigned[rows[found], choice[found]] = True
    return np.concatenate(scores) if scores else np.zeros(0)


def _counts_at_thresholds(
    bucket: Bucket,
    gt_ignore: np.ndarray,
    det_ignore: np.ndarray,
    metric: str,
    overlap: float,
    thresholds: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """Devkit pass 2 at T score thresholds at once: (true positives, false positives), (T,) each.

    Only detections scoring >= the threshold take part; each GT in order takes the free
    non-ignored detection of largest overlap, else the first free ignored one. For the 2D
    metric, leftover detections inside a DontCare region are no false positives.
    """
    frames, gt_slots = gt_ignore.shape
    above = bucket.det_score[:, None, :] >= thresholds[None, :, None]  # (F, T, D)
    usable = above & (det_ignore != -1)[:, None, :]
    counted_det = (det_ignore == 0)[:, None, :]
    ignored_det = (det_ignore == 1)[:, None, :]
    assigned = np.zeros(above.shape, dtype=bool)
    true_positives = np.zeros(len(thresholds), dtype=np.int64)
    slots = np.arange(above.shape[2])
    for g in range(gt_slots):
        gt_state = gt_ignore[:, g][:, None]  # (F, 1)
        overlap_g = bucket.overlaps[metric][:, g, :][:, None, :]  # (F, 1, D)
        candidate = usable & ~assigned & (overlap_g > overlap)
        counted_candidate = candidate & counted_det
        ignored_candidate = candidate & ignored_det
        best = np.argmax(np.where(counted_candidate, overlap_g, -np.inf), axis=2)
        first_ignored = np.argmax(ignored_candidate, axis=2)
        has_counted = counted_candidate.any(axis=2)
        choice = np.where(has_counted, best, first_ignored)  # (F, T)
        found = (has_counted | ignored_candidate.any(axis=2)) & (gt_state != -1)
        true_positives += (found & has_counted & (gt_state == 0)).sum(axis=0)
        assigned |= found[..., None] & (slots[None, None, :] == choice[..., None])
    leftover = above & counted_det & ~assigned
    if metric == "2d":
        leftover &= ~(bucket.in_dontcare > overlap)[:, None, :]
    false_positives = leftover.sum(axis=(0, 2))
    return true_positives, false_positives


def mean_precision(precision: np.ndarray | None, recall_set: str) -> float | None:
    """AP in percent from the 41 monotone precisions: the mean over the recall set's steps."""
    if precision is None:
        return None
    return float(100.0 * precision[RECALL_SET_STEPS[recall_set]].mean())


def interpolated_precision(
    buckets: list[Bucket],
    flags: list[tuple[np.ndarray, np.ndarray]],
    metric: str,
    overlap: float,
    counted_gt: int,
    config: EvaluationConfig,
) -> np.ndarray | None:
    """The 41 monotone precisions of the recall steps; None without counted GT.

    Thresholds per step from :func:`vsrd.recall_thresholds.step_thresholds` (the devkit walk by
    default); a step without a threshold has precision 0.
    """
    if counted_gt == 0:
        return None
    scores = np.concatenate(
        [np.zeros(0)]
        + [
            _true_positive_scores(bucket, gt_ignore, det_ignore, metric, overlap)
            for bucket, (gt_ignore, det_ignore) in zip(buckets, flags)
        ]
    )
    step_scores, steps = step_thresholds(
        scores, counted_gt, config.recall_steps, config.recall_thresholds
    )
    precision = np.zeros(config.recall_steps + 1)
    if len(steps):
        thresholds, inverse = np.unique(step_scores, return_inverse=True)
        true_positives = np.zeros(len(thresholds), dtype=np.int64)
        false_positives = np.zeros(len(thresholds), dtype=np.int64)
        for bucket, (gt_ignore, det_ignore) in zip(buckets, flags):
            tp, fp = _counts_at_thresholds(bucket, gt_ignore, det_ignore, metric, overlap, thresholds)
            true_positives += tp
            false_positives += fp
        detected = true_positives + false_positives
        at_threshold = np.where(detected > 0, true_positives / np.maximum(detected, 1), 0.0)
        precision[steps] = at_threshold[inverse.reshape(-1)]
    return np.maximum.accumulate(precision[::-1])[::-1]

"""KITTI-style 3D detection AP (Car; 2D, BEV and 3D overlaps; R40 and R11), vectorised in numpy.

Semantics follow the official KITTI object devkit (``evaluate_object.cpp``):

- Ground truth (GT) of the evaluated class counts unless it is too small (2D box height
  ``<= min_height``), too occluded or too truncated for the difficulty; then it is *ignored*.
  GT of a neighbouring class (Van for Car) and GT excluded by ``objects`` (static / moving) are
  ignored too. Other classes play no part.
- Detections of the evaluated class whose 2D box height is ``< min_height`` are ignored.
  (As in the devkit this height rule is checked first, for any class.)
- Matching walks the GT in file order; each GT takes one unassigned detection with overlap
  ``> overlap`` (strictly): when collecting scores, the highest-scoring one; when counting at a
  score threshold, the best-overlapping non-ignored one (else the first ignored one). A detection
  taken by an ignored GT, or an ignored detection taken by any GT, is consumed without counting;
  an ignored GT left without a detection is no false negative; an ignored detection left over is
  no false positive.
- Precision is measured at score thresholds taken from the true-positive scores, one per even
  recall step ``r_k = k / 40`` (41 slots), and made monotone (``p_k = max_{j >= k} p_j``).
  AP_R40 = mean of ``p_1 .. p_40``, AP_R11 = mean of ``p_0, p_4, .., p_40``; in percent.
  The thresholds come from the devkit's walk (:mod:`vsrd.recall_thresholds`), which caps AP40 at
  ``(n - 1) / 40`` when 40 or fewer GT boxes count (a warning says so); the ``uncapped`` option of
  ``EvaluationConfig.recall_thresholds`` takes the highest score reaching each step instead (not
  comparable with papers).

DontCare GT boxes act as in the devkit's 2D evaluation: a leftover detection whose 2D box lies
in a DontCare region by more than the overlap (intersection over the detection's area) is no
false positive. They play no part in BEV and 3D (the devkit's DontCare boxes have no 3D extent).
KITTI-360 ground truth has none.
"""

from __future__ import annotations

import json
import logging
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np

from vsrd.conventions import CAR
from vsrd.data.kitti_labels import KittiObject, read_kitti_labels
from vsrd.data.sequence import DataError
from vsrd.iou import bev_and_3d_iou, iou_2d
from vsrd.recall_thresholds import RecallThresholds, small_set_warning, step_thresholds

log = logging.getLogger(__name__)

ObjectKind = Literal["all", "static", "moving"]
"""Which ground truth counts: all of it, only static objects or only moving ones."""

MOVING_FILE = "moving.json"
"""Sidecar of a GT label directory: ``{"<label file stem>": [0 or 1 per label line], ...}``."""


@dataclass(frozen=True)
class Difficulty:
    """A KITTI difficulty level: which GT counts and which detections are ignored."""

    name: str
    min_height: float
    """GT counts when its 2D box is taller than this (pixels); shorter detections are ignored."""
    max_occlusion: int
    """GT with a larger occlusion level is ignored."""
    max_truncation: float
    """GT with a larger truncation is ignored."""


EASY = Difficulty("easy", min_height=40.0, max_occlusion=0, max_truncation=0.15)
MODERATE = Difficulty("moderate", min_height=25.0, max_occlusion=1, max_truncation=0.30)
HARD = Difficulty("hard", min_height=25.0, max_occlusion=2, max_truncation=0.50)


@dataclass(frozen=True)
class EvaluationConfig:
    """What to evaluate. The defaults are the KITTI protocol of DESIGN.md."""

    class_name: str = CAR
    """The evaluated class (case-insensitive)."""
    neighbour_classes: tuple[str, ...] = ("Van",)
    """GT classes ignored for ``class_name`` (neither true positive nor false negative)."""
    dontcare_class: str = "DontCare"
    """GT class of regions where unmatched detections are no false positives (2D metric only)."""
    metrics: tuple[str, ...] = ("3d", "bev", "2d")
    """Overlap measures: ``3d`` (3D IoU), ``bev`` (bird's-eye-view IoU), ``2d`` (image box IoU)."""
    overlaps: tuple[float, ...] = (0.7, 0.5, 0.3)
    """Minimum overlaps; a match needs an overlap strictly above it. Each applies to every metric."""
    difficulties: tuple[Difficulty, ...] = (EASY, MODERATE, HARD)
    recall_sets: tuple[str, ...] = ("AP40", "AP11")
    """``AP40``: recall steps 1/40 .. 1; ``AP11``: 0, 0.1, .., 1 (every 4th of the 41 steps)."""
    recall_steps: int = 40
    """Number of recall intervals of the threshold grid (41 points, as the devkit)."""
    recall_thresholds: RecallThresholds = "devkit"
    """``devkit``: the official devkit's threshold walk (AP40 capped at (n - 1)/40 with n <= 40
    counted GT boxes, as in papers); ``uncapped``: the highest score reaching each recall step
    (perfect detections give 100 for any n; not comparable with papers)."""


RECALL_SET_STEPS: dict[str, slice] = {"AP40": slice(1, None), "AP11": slice(0, None, 4)}
"""Which of the 41 interpolated precisions each AP averages."""


@dataclass(frozen=True)
class EvaluationResult:
    """AP (percent) of one class, with counts.

    ``ap[recall_set][metric][overlap][difficulty]``: e.g. ``ap["AP40"]["3d"]["0.7"]["easy"]``.
    A value is None where no GT counts at that difficulty (AP undefined).
    """

    class_name: str
    ap: dict[str, dict[str, dict[str, dict[str, float | None]]]]
    frames: int
    """Frames evaluated (after the frame-confidence filter)."""
    gt: int
    """GT boxes of the class and object kind in those frames (before difficulty filtering)."""
    predictions: int
    """Predictions of the class in those frames."""
    counted_gt: dict[str, int] = field(default_factory=dict)
    """Per difficulty, the GT boxes that count (the recall denominator)."""
    warnings: tuple[str, ...] = ()
    """Caveats of the numbers (a difficulty with too few GT boxes for the devkit walk)."""

    def to_json(self) -> dict:
        """The JSON form: ``{class: {recall_set: {metric: {overlap: {difficulty: AP}}}},
        "frames": n, "gt": n, "predictions": n, "warnings": [text, ...]}``."""
        return {
            self.class_name: self.ap,
            "frames": self.frames,
            "gt": self.gt,
            "predictions": self.predictions,
            "warnings": list(self.warnings),
        }


def overlap_key(overlap: float) -> str:
    """The JSON key of an overlap: ``0.7 -> "0.7"``."""
    return f"{overlap:g}"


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
        _frame_arrays(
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

    buckets = _bucket_frames(frames, config)
    ap: dict[str, dict[str, dict[str, dict[str, float | None]]]] = {
        recall_set: {metric: {} for metric in config.metrics} for recall_set in config.recall_sets
    }
    counted_gt: dict[str, int] = {}
    warnings: list[str] = []
    for difficulty in config.difficulties:
        flags = [_ignore_flags(bucket, difficulty) for bucket in buckets]
        counted = int(sum((gt_ignore == 0).sum() for gt_ignore, _ in flags))
        counted_gt[difficulty.name] = counted
        warning = small_set_warning(difficulty.name, counted, config.recall_steps)
        if warning is not None and config.recall_thresholds == "devkit":
            log.warning(warning)
            warnings.append(warning)
        for metric in config.metrics:
            for overlap in config.overlaps:
                precision = _interpolated_precision(
                    buckets, flags, metric, overlap, counted, config
                )
                for recall_set in config.recall_sets:
                    by_difficulty = ap[recall_set][metric].setdefault(overlap_key(overlap), {})
                    by_difficulty[difficulty.name] = _average_precision(precision, recall_set)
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


def evaluate_directories(
    gt_dir: str | Path,
    pred_dir: str | Path,
    *,
    objects: ObjectKind = "all",
    min_frame_confidence: float | None = None,
    config: EvaluationConfig = EvaluationConfig(),
) -> dict:
    """Evaluate a directory of prediction label files against a directory of GT label files.

    Files pair by relative path, numeric stems compared as numbers
    (``gt/seq/0000000012.txt`` pairs with ``pred/seq/000012.txt``). A GT file without a
    prediction file has no detections; a prediction file without GT is an error listing all such
    files. Moving flags come from ``moving.json`` beside the GT files (needed unless
    ``objects == "all"``).

    Returns:
        The JSON dict of :meth:`EvaluationResult.to_json`.
    """
    pairs = pair_label_files(Path(gt_dir), Path(pred_dir))
    gt = [read_kitti_labels(gt_file) for gt_file, _ in pairs]
    pred = [
        [] if pred_file is None else read_prediction_labels(pred_file) for _, pred_file in pairs
    ]
    moving = None
    if objects != "all":
        moving = [read_moving_flags(gt_file, len(labels)) for (gt_file, _), labels in zip(pairs, gt)]
    result = evaluate_frames(
        gt,
        pred,
        gt_moving=moving,
        objects=objects,
        min_frame_confidence=min_frame_confidence,
        config=config,
    )
    return result.to_json()


def label_key(relative_path: Path) -> tuple[str, str]:
    """Pairing key of a label file: (parent folder, stem with leading zeros of a number dropped)."""
    stem = relative_path.stem
    return (relative_path.parent.as_posix(), str(int(stem)) if stem.isdigit() else stem)


def pair_label_files(gt_dir: Path, pred_dir: Path) -> list[tuple[Path, Path | None]]:
    """(GT file, prediction file or None) for every ``*.txt`` under ``gt_dir``, sorted.

    Raises:
        DataError: a directory is missing, two files of one tree share a key, or prediction
            files have no GT (all of them are listed).
    """
    gt_files, pred_files = _label_files(gt_dir), _label_files(pred_dir)
    unmatched = sorted(str(path) for key, path in pred_files.items() if key not in gt_files)
    if unmatched:
        raise DataError(
            f"{len(unmatched)} prediction file(s) without ground truth in {gt_dir}: "
            + ", ".join(unmatched)
        )
    return [(gt_files[key], pred_files.get(key)) for key in sorted(gt_files)]


def read_prediction_labels(path: Path) -> list[KittiObject]:
    """Read a prediction label file; every line needs the 16th column (score)."""
    labels = read_kitti_labels(path)
    lines = [number for number, line in enumerate(path.read_text().splitlines(), 1) if line.strip()]
    for number, label in zip(lines, labels):
        if label.score is None:
            raise DataError(f"{path}:{number}: prediction without a score (16th column)")
    return labels


def read_moving_flags(gt_file: Path, count: int) -> list[bool]:
    """The moving flags of a GT label file from ``moving.json`` in its folder.

    Raises:
        DataError: the sidecar is missing or corrupt, lacks the file's stem, or holds a number of
            flags other than ``count`` (the label lines).
    """
    sidecar = gt_file.parent / MOVING_FILE
    if not sidecar.is_file():
        raise DataError(f"{sidecar}: missing (needed to evaluate static / moving objects)")
    try:
        flags = json.loads(sidecar.read_text())
    except json.JSONDecodeError as error:
        raise DataError(f"{sidecar}: invalid JSON ({error})") from None
    if not isinstance(flags, dict) or gt_file.stem not in flags:
        raise DataError(f"{sidecar}: no entry for {gt_file.stem!r}")
    entry = flags[gt_file.stem]
    if not isinstance(entry, list) or len(entry) != count or any(v not in (0, 1) for v in entry):
        raise DataError(
            f"{sidecar}: entry {gt_file.stem!r} must hold {count} flags (0 or 1), one per line of "
            f"{gt_file.name}"
        )
    return [bool(value) for value in entry]


def _label_files(directory: Path) -> dict[tuple[str, str], Path]:
    if not directory.is_dir():
        raise DataError(f"label directory not found: {directory}")
    files: dict[tuple[str, str], Path] = {}
    for path in sorted(directory.rglob("*.txt")):
        if path.name.startswith(".") or not path.is_file():
            continue
        key = label_key(path.relative_to(directory))
        if key in files:
            raise DataError(f"{files[key]} and {path} name the same frame")
        files[key] = path
    return files


# --- the vectorised engine -------------------------------------------------------------------


@dataclass(frozen=True)
class _Frame:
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
class _Bucket:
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


def _frame_arrays(
    labels: Sequence[KittiObject],
    detections: Sequence[KittiObject],
    moving: Sequence[int] | None,
    objects: ObjectKind,
    config: EvaluationConfig,
) -> _Frame:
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
    return _Frame(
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


def _bucket_frames(frames: list[_Frame], config: EvaluationConfig) -> list[_Bucket]:
    groups: dict[tuple[int, int], list[_Frame]] = {}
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


def _pad_bucket(frames: list[_Frame], gt_slots: int, det_slots: int, config: EvaluationConfig) -> _Bucket:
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
    return _Bucket(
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


def _ignore_flags(bucket: _Bucket, difficulty: Difficulty) -> tuple[np.ndarray, np.ndarray]:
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
    bucket: _Bucket, gt_ignore: np.ndarray, det_ignore: np.ndarray, metric: str, overlap: float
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
    bucket: _Bucket,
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


def _average_precision(precision: np.ndarray | None, recall_set: str) -> float | None:
    """AP in percent from the 41 monotone precisions: the mean over the recall set's steps."""
    if precision is None:
        return None
    return float(100.0 * precision[RECALL_SET_STEPS[recall_set]].mean())


def _interpolated_precision(
    buckets: list[_Bucket],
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

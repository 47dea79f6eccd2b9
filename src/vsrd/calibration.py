"""Does the confidence rank label quality? Matched (confidence, BEV IoU) pairs, Spearman's rank
correlation and a calibration table (mean IoU per confidence bin).

Pure functions over KITTI label objects (``vsrd.data.kitti_labels.KittiObject``). Per frame,
each prediction is paired with at most one ground-truth Car by a Hungarian matching that
maximises the bird's-eye-view IoU (exact rotated overlap, :func:`vsrd.iou.bev_iou`); a
prediction left unmatched, or matched with no overlap, has IoU 0 (a false label is the worst
label). Ground truth enters only here, for evaluation.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.optimize import linear_sum_assignment
from scipy.stats import spearmanr

from vsrd.conventions import CAR
from vsrd.data.kitti_labels import KittiObject, read_kitti_labels
from vsrd.evaluation import MOVING_FILE, pair_label_files, read_moving_flags, read_prediction_labels
from vsrd.iou import bev_iou

DEFAULT_BIN_EDGES = (0.0, 0.2, 0.4, 0.6, 0.7, 0.8, 0.9, 1.0)
"""Confidence bin edges of the calibration table (the last bin includes 1.0)."""


@dataclass(frozen=True)
class MatchedLabel:
    """One prediction and the ground-truth box it was paired with.

    Attributes:
        frame: index into the frame lists given to :func:`match_labels`.
        prediction: index of the prediction in its frame.
        truth: index of the paired ground-truth label in its frame, -1 if none.
        confidence: the prediction's score.
        bev_iou: BEV IoU with the paired ground truth (0 if none).
        moving: the paired ground truth's moving flag (None if unknown or unpaired).
    """

    frame: int
    prediction: int
    truth: int
    confidence: float
    bev_iou: float
    moving: bool | None


def box_row(label: KittiObject) -> list[float]:
    """``(cx, cy, cz, length, height, width, yaw)`` of a label (camera frame, metres, radians)."""
    return [*label.centre, *label.size_lhw, label.rotation_y]


def match_labels(
    truth: Sequence[Sequence[KittiObject]],
    predictions: Sequence[Sequence[KittiObject]],
    truth_moving: Sequence[Sequence[bool]] | None = None,
    class_name: str = CAR,
) -> list[MatchedLabel]:
    """Pair every prediction of ``class_name`` with at most one ground truth of that class per
    frame (Hungarian, maximising BEV IoU).

    Args:
        truth: per frame, the ground-truth labels.
        predictions: per frame (same order), the predicted labels with scores.
        truth_moving: per frame, a moving flag per ground-truth label (optional).

    Returns:
        One :class:`MatchedLabel` per prediction of the class, frame by frame.
    """
    if len(truth) != len(predictions):
        raise ValueError(f"{len(truth)} ground-truth frames but {len(predictions)} prediction frames")
    matched = []
    for frame, (gt, pred) in enumerate(zip(truth, predictions)):
        gt_index = [i for i, label in enumerate(gt) if label.type == class_name]
        pred_index = [i for i, label in enumerate(pred) if label.type == class_name]
        pair_of = {}
        if gt_index and pred_index:
            gt_rows = np.array([box_row(gt[i]) for i in gt_index])
            pred_rows = np.array([box_row(pred[i]) for i in pred_index])
            overlap = bev_iou(pred_rows[:, None, :], gt_rows[None, :, :])
            rows, cols = linear_sum_assignment(-overlap)
            pair_of = {int(r): (int(c), float(overlap[r, c])) for r, c in zip(rows, cols)
                       if overlap[r, c] > 0}
        for row, index in enumerate(pred_index):
            column, iou = pair_of.get(row, (-1, 0.0))
            truth_label = gt_index[column] if column >= 0 else -1
            moving = None
            if truth_moving is not None and truth_label >= 0:
                moving = bool(truth_moving[frame][truth_label])
            score = pred[index].score
            matched.append(MatchedLabel(frame, index, truth_label,
                                        float(score) if score is not None else 1.0, iou, moving))
    return matched


def spearman(confidence: Sequence[float], quality: Sequence[float]) -> float | None:
    """Spearman's rank correlation (ties take their average rank), in [-1, 1]; None for fewer
    than 3 pairs or a constant input (undefined).

    >>> spearman([0.1, 0.5, 0.9, 0.7], [0.0, 0.3, 0.8, 0.9])
    0.8
    """
    x, y = np.asarray(confidence, dtype=float), np.asarray(quality, dtype=float)
    if x.size < 3 or np.ptp(x) == 0 or np.ptp(y) == 0:
        return None
    return round(float(spearmanr(x, y).statistic), 12)


def calibration_table(
    confidence: Sequence[float],
    quality: Sequence[float],
    edges: Sequence[float] = DEFAULT_BIN_EDGES,
) -> list[dict[str, float | int | None]]:
    """Per confidence bin ``[lo, hi)`` (the last one closed): the number of labels, their mean
    confidence, mean BEV IoU and the share with IoU >= 0.5 (None for an empty bin).

    >>> [row["count"] for row in calibration_table([0.1, 0.95, 1.0], [0.0, 0.7, 0.9], (0, 0.5, 1))]
    [1, 2]
    """
    x, y = np.asarray(confidence, dtype=float), np.asarray(quality, dtype=float)
    rows = []
    for number, (lo, hi) in enumerate(zip(edges[:-1], edges[1:])):
        last = number == len(edges) - 2
        inside = (x >= lo) & ((x <= hi) if last else (x < hi))
        count = int(inside.sum())
        rows.append({
            "low": float(lo), "high": float(hi), "count": count,
            "mean_confidence": float(x[inside].mean()) if count else None,
            "mean_bev_iou": float(y[inside].mean()) if count else None,
            "share_iou_0.5": float((y[inside] >= 0.5).mean()) if count else None,
        })
    return rows


def calibration_summary(matched: Sequence[MatchedLabel]) -> dict:
    """The JSON-able summary of matched labels: counts, Spearman (all, static, moving), median
    BEV IoU of the paired static / moving labels, and the calibration table."""
    confidence = [m.confidence for m in matched]
    quality = [m.bev_iou for m in matched]

    def of(kind: bool) -> list[MatchedLabel]:
        return [m for m in matched if m.moving is kind]

    def median(items: list[MatchedLabel]) -> float | None:
        return float(np.median([m.bev_iou for m in items])) if items else None

    return {
        "labels": len(matched),
        "paired": sum(m.truth >= 0 for m in matched),
        "spearman": spearman(confidence, quality),
        "spearman_static": spearman([m.confidence for m in of(False)],
                                    [m.bev_iou for m in of(False)]),
        "median_bev_iou_static": median(of(False)),
        "median_bev_iou_moving": median(of(True)),
        "table": calibration_table(confidence, quality),
    }


def format_calibration(summary: dict) -> str:
    """The calibration summary as a plain-text table."""
    rho = summary["spearman"]
    lines = [f"confidence vs BEV IoU: {summary['labels']} labels, {summary['paired']} paired; "
             f"Spearman {'n/a' if rho is None else f'{rho:.3f}'}",
             f"{'confidence':<14}{'labels':>8}{'mean conf':>11}{'mean IoU':>10}{'IoU>=0.5':>10}"]
    for row in summary["table"]:
        cells = [f"{row['count']:>8}"] + [
            f"{'-':>{w}}" if row[key] is None else f"{row[key]:>{w}.3f}"
            for key, w in (("mean_confidence", 11), ("mean_bev_iou", 10), ("share_iou_0.5", 10))
        ]
        lines.append(f"[{row['low']:.1f}, {row['high']:.1f}{']' if row['high'] == 1.0 else ')'}"
                     f"{'':<4}" + "".join(cells))
    return "\n".join(lines)


def calibrate_directories(gt_dir: str | Path, pred_dir: str | Path) -> dict:
    """:func:`calibration_summary` of a prediction label folder against a ground-truth folder,
    paired as ``vsrd evaluate`` pairs them; moving flags from ``moving.json`` where present."""
    pairs = pair_label_files(Path(gt_dir), Path(pred_dir))
    truth = [read_kitti_labels(gt_file) for gt_file, _ in pairs]
    predictions = [[] if pred is None else read_prediction_labels(pred) for _, pred in pairs]
    moving = None
    if pairs and all((gt_file.parent / MOVING_FILE).is_file() for gt_file, _ in pairs):
        moving = [read_moving_flags(gt_file, len(labels))
                  for (gt_file, _), labels in zip(pairs, truth)]
    return calibration_summary(match_labels(truth, predictions, moving))

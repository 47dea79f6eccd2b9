"""Label directories: pairing GT and prediction files, reading them, the moving-flags sidecar."""

from __future__ import annotations

import json
from pathlib import Path

from vsrd.data.kitti_labels import KittiObject, read_kitti_labels
from vsrd.data.sequence import DataError
from vsrd.evaluation.average_precision import evaluate_frames
from vsrd.evaluation.config import EvaluationConfig, ObjectKind

MOVING_FILE = "moving.json"
"""Sidecar of a GT label directory: ``{"<label file stem>": [0 or 1 per label line], ...}``."""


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

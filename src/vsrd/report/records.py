"""Reading the auto-labeler's per-target JSON record (``<out>/targets/<sequence>/<frame>.json``).

Shape of the record (written by ``vsrd autolabel``)::

    {"sequence", "target_frame", "group_frames", "source_frames", "instance_ids",
     "aligned_to_camera": 3x3,
     "boxes": [{"instance_id", "centre", "size_lhw", "yaw", "confidence",
                "centre_camera", "yaw_camera",
                optional: "moving", "speed", "heading", "yaw_rate", "track_camera"}],
     "loss_history": [{"step", "total", "projection", "silhouette", "eikonal"}],
     "steps", "seconds", "preset", "config",
     "label_instance_ids": {"<frame>": [instance ids of that frame's label lines, in order]}}

``centre`` and ``yaw`` are in the target's gravity-aligned frame, ``centre_camera`` and
``yaw_camera`` in the target camera frame (metres, radians). A moving box (motion model) also
has ``speed`` (m/s along ``heading``, radians, aligned frame), ``yaw_rate`` (rad/s) and
``track_camera``: its centre at each view time of the target, in the target camera (P x 3).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from vsrd.data.sequence import DataError
from vsrd.report.boxes import DrawnBox

LOSS_TERMS: tuple[str, ...] = ("total", "projection", "silhouette", "eikonal")
"""Loss terms a record's history may hold, in plotting order."""


@dataclass(frozen=True)
class RecordBox:
    """One optimised box of a target (see the module docstring for frames)."""

    instance_id: int
    centre: np.ndarray
    size_lhw: np.ndarray
    yaw: float
    confidence: float
    centre_camera: np.ndarray
    yaw_camera: float
    moving: bool = False
    track_camera: np.ndarray | None = None
    """(P, 3) centres of a moving box over the target's view times, target camera frame."""

    def in_camera(self) -> DrawnBox:
        """The box in the target camera frame, scored by its confidence."""
        return DrawnBox(self.centre_camera, self.size_lhw, self.yaw_camera, self.confidence, self.instance_id)

    def in_aligned_frame(self) -> DrawnBox:
        """The box in the target's gravity-aligned frame, scored by its confidence."""
        return DrawnBox(self.centre, self.size_lhw, self.yaw, self.confidence, self.instance_id)


@dataclass(frozen=True)
class TargetRecord:
    """A target's labeling record.

    Attributes:
        path: the JSON file it was read from.
        aligned_to_camera: (3, 3) rotation, ``p_camera = aligned_to_camera @ p_aligned``.
        loss_history: per logged step, the loss terms present (``"step"`` plus
            :data:`LOSS_TERMS`).
    """

    path: Path
    sequence: str
    target_frame: int
    group_frames: list[int]
    source_frames: list[int]
    instance_ids: list[int]
    aligned_to_camera: np.ndarray
    boxes: list[RecordBox]
    loss_history: list[dict[str, float]]
    steps: int | None = None
    seconds: float | None = None
    preset: str | None = None
    config: dict[str, Any] = field(default_factory=dict)
    label_instance_ids: dict[int, list[int]] = field(default_factory=dict)
    """Per group frame, the instance ids of its label lines in order (records of runs since
    2026-12-22; empty in older ones)."""

    @property
    def mean_confidence(self) -> float | None:
        if not self.boxes:
            return None
        return float(np.mean([box.confidence for box in self.boxes]))


def read_target_record(path: Path) -> TargetRecord:
    """Read and check a target record; errors name the file and the field."""
    path = Path(path)
    if not path.is_file():
        raise DataError(f"missing target record: {path}")
    try:
        data = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as error:
        raise DataError(f"{path}: not a readable JSON target record ({error})") from None
    try:
        return _parse_record(path, data)
    except (KeyError, TypeError, ValueError) as error:
        raise DataError(f"{path}: malformed target record ({type(error).__name__}: {error})") from None


def _parse_record(path: Path, data: dict[str, Any]) -> TargetRecord:
    aligned_to_camera = _finite_array(data["aligned_to_camera"], (3, 3), "aligned_to_camera")
    boxes = []
    for number, box in enumerate(data["boxes"]):
        where = f"boxes[{number}]"
        boxes.append(
            RecordBox(
                instance_id=int(box["instance_id"]),
                centre=_finite_array(box["centre"], (3,), f"{where}.centre"),
                size_lhw=_finite_array(box["size_lhw"], (3,), f"{where}.size_lhw"),
                yaw=_finite_float(box["yaw"], f"{where}.yaw"),
                confidence=_finite_float(box["confidence"], f"{where}.confidence"),
                centre_camera=_finite_array(box["centre_camera"], (3,), f"{where}.centre_camera"),
                yaw_camera=_finite_float(box["yaw_camera"], f"{where}.yaw_camera"),
                moving=bool(box.get("moving", False)),
                track_camera=None if box.get("track_camera") is None else _finite_array(
                    box["track_camera"], (len(box["track_camera"]), 3), f"{where}.track_camera"),
            )
        )
    history = [
        {key: float(value) for key, value in entry.items() if key == "step" or key in LOSS_TERMS}
        for entry in data.get("loss_history", [])
    ]
    return TargetRecord(
        path=path,
        sequence=str(data["sequence"]),
        target_frame=int(data["target_frame"]),
        group_frames=[int(frame) for frame in data.get("group_frames", [data["target_frame"]])],
        source_frames=[int(frame) for frame in data.get("source_frames", [])],
        instance_ids=[int(i) for i in data.get("instance_ids", [box.instance_id for box in boxes])],
        aligned_to_camera=aligned_to_camera,
        boxes=boxes,
        loss_history=history,
        steps=None if data.get("steps") is None else int(data["steps"]),
        seconds=None if data.get("seconds") is None else float(data["seconds"]),
        preset=None if data.get("preset") is None else str(data["preset"]),
        config=dict(data.get("config") or {}),
        label_instance_ids={int(frame): [int(i) for i in ids]
                            for frame, ids in (data.get("label_instance_ids") or {}).items()},
    )


def _finite_array(value: Any, shape: tuple[int, ...], name: str) -> np.ndarray:
    array = np.asarray(value, dtype=np.float64)
    if array.shape != shape:
        raise ValueError(f"{name} has shape {array.shape}, expected {shape}")
    if not np.isfinite(array).all():
        raise ValueError(f"{name} holds NaN or infinite values")
    return array


def _finite_float(value: Any, name: str) -> float:
    number = float(value)
    if not math.isfinite(number):
        raise ValueError(f"{name} is NaN or infinite")
    return number


def target_records(targets_dir: Path) -> list[TargetRecord]:
    """All records of a sequence's targets folder, by target frame; none if the folder is absent."""
    if not targets_dir.is_dir():
        return []
    records = [read_target_record(path) for path in sorted(targets_dir.glob("*.json"))]
    return sorted(records, key=lambda record: record.target_frame)

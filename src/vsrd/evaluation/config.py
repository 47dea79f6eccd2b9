"""The evaluator's settings and result: difficulties, :class:`EvaluationConfig`, :class:`EvaluationResult`."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

from vsrd.conventions import CAR
from vsrd.recall_thresholds import RecallThresholds

ObjectKind = Literal["all", "static", "moving"]
"""Which ground truth counts: all of it, only static objects or only moving ones."""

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

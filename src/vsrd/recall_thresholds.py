"""Score thresholds of the recall steps of KITTI AP: the devkit's walk, and an uncapped variant.

KITTI AP measures precision at up to 41 score thresholds, one per recall step ``k / 40``, each
taken from the sorted true-positive scores of the matching pass without a threshold. The two
ways of choosing them (``EvaluationConfig.recall_thresholds``):

- ``devkit`` (default): the official devkit's ``getThresholds`` walk (and its Python port in
  mmdet3d, ``get_thresholds``). It walks the scores from the highest, one recall position
  ``(i + 1) / n`` per score, and takes a score when its recall is at least as near the current
  target ``r`` as the next score's recall; each taken score moves the target by 1/40. Precision
  ``k`` is measured at the ``k``-th taken score, whatever recall that score really reaches; slots
  after the last taken score have precision 0. With 40 or fewer counted ground-truth boxes the
  walk runs out of scores after ``n`` slots, which caps AP40 at ``(n - 1) / 40`` even for
  perfect detections (97.5 % with exactly 40; from 41 boxes on all 41 slots fill): papers'
  numbers carry that cap, so the default keeps it and warns.
- ``uncapped``: the threshold of step k is the highest score at which the recall reaches
  ``k / 40`` (the ``ceil(k n / 40)``-th best true-positive score, at least the first); a step the
  detections never reach has precision 0. Perfect detections give AP 100 for any n. Not the
  devkit, so not comparable with published numbers.

Example (4 counted GT, true-positive scores 0.9 and 0.7): the devkit walk takes 0.9 for target 0
and the last score always, so slots 0 and 1 get thresholds 0.9 and 0.7 and the rest precision 0;
the uncapped variant gives steps 0..10 the threshold 0.9 and 11..20 the 0.7.

>>> devkit_step_thresholds([0.9, 0.7], counted_gt=4)
(array([0.9, 0.7]), array([0, 1]))
>>> thresholds, steps = uncapped_step_thresholds([0.9, 0.7], counted_gt=4)
>>> thresholds[[0, 10, 11, 20]].tolist(), steps[[0, 10, 11, 20]].tolist(), len(steps)
([0.9, 0.9, 0.7, 0.7], [0, 10, 11, 20], 21)
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Literal

import numpy as np

RecallThresholds = Literal["devkit", "uncapped"]
"""How the score threshold of each recall step is chosen (see the module docstring)."""



def devkit_step_thresholds(
    scores: Sequence[float] | np.ndarray, counted_gt: int, recall_steps: int = 40
) -> tuple[np.ndarray, np.ndarray]:
    """The devkit's threshold walk, float for float.

    Args:
        scores: true-positive scores (any order).
        counted_gt: the ground-truth boxes that count (the recall denominator), > 0.
        recall_steps: recall intervals (40: the devkit's 41 sample points).

    Returns:
        (thresholds, steps): the taken scores and the precision slot each fills (0, 1, 2, ...),
        at most ``recall_steps + 1`` of them.
    """
    ordered = np.sort(np.asarray(scores, dtype=np.float64))[::-1]
    thresholds: list[float] = []
    current_recall = 0.0
    last = len(ordered) - 1
    for index, score in enumerate(ordered.tolist()):
        left_recall = (index + 1) / counted_gt
        right_recall = (index + 2) / counted_gt if index < last else left_recall
        if (right_recall - current_recall) < (current_recall - left_recall) and index < last:
            continue
        thresholds.append(score)
        current_recall += 1 / float(recall_steps)
    thresholds = thresholds[: recall_steps + 1]
    return np.array(thresholds, dtype=np.float64), np.arange(len(thresholds))


def uncapped_step_thresholds(
    scores: Sequence[float] | np.ndarray, counted_gt: int, recall_steps: int = 40
) -> tuple[np.ndarray, np.ndarray]:
    """Per recall step k, the highest score at which the recall reaches ``k / recall_steps``.

    Returns:
        (thresholds, steps): for each step the detections reach, its threshold and its index.
    """
    ordered = np.sort(np.asarray(scores, dtype=np.float64))[::-1]
    steps = np.arange(recall_steps + 1)
    needed = np.maximum(1, -(-steps * counted_gt // recall_steps))  # ceil(k n / steps), >= 1
    reached = needed <= len(ordered)
    return ordered[needed[reached] - 1], steps[reached]


def step_thresholds(
    scores: Sequence[float] | np.ndarray,
    counted_gt: int,
    recall_steps: int = 40,
    mode: RecallThresholds = "devkit",
) -> tuple[np.ndarray, np.ndarray]:
    """Dispatch on ``mode``: :func:`devkit_step_thresholds` or :func:`uncapped_step_thresholds`."""
    if mode == "devkit":
        return devkit_step_thresholds(scores, counted_gt, recall_steps)
    if mode == "uncapped":
        return uncapped_step_thresholds(scores, counted_gt, recall_steps)
    raise ValueError(f"recall_thresholds must be devkit or uncapped, not {mode!r}")


def small_set_warning(difficulty: str, counted_gt: int, recall_steps: int = 40) -> str | None:
    """The warning for a difficulty whose counted GT is too few for the devkit walk, or None."""
    if not 0 < counted_gt <= recall_steps:
        return None
    cap = 100 * (counted_gt - 1) / recall_steps
    return (
        f"{difficulty}: only {counted_gt} counted ground-truth boxes (fewer than 41); the KITTI "
        f"devkit's threshold walk caps AP40 at {cap:.1f} % here even for perfect detections (the "
        "default, as in papers); --config.recall-thresholds uncapped gives the uncapped variant (not "
        "comparable with papers)"
    )

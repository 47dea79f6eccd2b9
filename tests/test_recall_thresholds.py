"""The recall-step thresholds: the devkit's walk (default) and the uncapped variant."""

from __future__ import annotations

import logging

import numpy as np
import pytest

from vsrd.data.kitti_labels import KittiObject
from vsrd.evaluation import EvaluationConfig, evaluate_frames
from vsrd.recall_thresholds import (
    devkit_step_thresholds,
    small_set_warning,
    uncapped_step_thresholds,
)


def test_devkit_walk_takes_the_score_nearest_each_recall_target():
    # 53 counted GT, 7 TP scores 1.00, 0.99, .., 0.94: score i has recall (i + 1) / 53, i.e.
    # .0189 .0377 .0566 .0755 .0943 .1132 .1321. The walk takes score 0 for target 0, then per
    # target r = k / 40 the first remaining score at least as near r as the next one:
    # r .025 -> .0377 (i 1), r .05 -> .0566 (i 2), r .075 -> .0755 (i 3), r .1 -> .0943 (i 4:
    # nearer than .1132), r .125 -> skip .1132 (.0118 below, next .0071 above) -> .1321 (i 6).
    # The uncapped variant takes the first score reaching k / 40: ceil(53 k / 40) TPs, i.e.
    # i 0, 1, 2, 3, 5, 6; k = 6 needs 8 TPs: unreached. The difference at k = 4 (recall .0943
    # against the devkit's, .1132 against the uncapped) is what made vsrd's AP lower.
    scores = 1.0 - 0.01 * np.arange(7)
    thresholds, steps = devkit_step_thresholds(scores, counted_gt=53)
    assert np.rint((1.0 - thresholds) / 0.01).astype(int).tolist() == [0, 1, 2, 3, 4, 6]
    assert steps.tolist() == [0, 1, 2, 3, 4, 5]
    thresholds, steps = uncapped_step_thresholds(scores, counted_gt=53)
    assert np.rint((1.0 - thresholds) / 0.01).astype(int).tolist() == [0, 1, 2, 3, 5, 6]
    assert steps.tolist() == [0, 1, 2, 3, 4, 5]


def test_devkit_walk_runs_out_with_fewer_scores_than_steps():
    thresholds, steps = devkit_step_thresholds([0.9, 0.8, 0.7], counted_gt=3)
    assert thresholds.tolist() == [0.9, 0.8, 0.7] and steps.tolist() == [0, 1, 2]
    thresholds, steps = uncapped_step_thresholds([0.9, 0.8, 0.7], counted_gt=3)
    assert len(steps) == 41 and thresholds[-1] == 0.7


def car(slot: int, score: float | None = None) -> KittiObject:
    return KittiObject(type="Car", truncation=0.0, occlusion=0, alpha=0.0,
                       box2d=(200.0 * slot, 100.0, 200.0 * slot + 100.0, 200.0),
                       dimensions=(1.5, 1.8, 4.0), location=(10.0 * slot, 1.6, 20.0),
                       rotation_y=0.3, score=score)


@pytest.mark.parametrize("count, ap40, ap11", [(3, 2 / 40, 1 / 11), (12, 11 / 40, 3 / 11), (40, 39 / 40, 10 / 11), (41, 1.0, 1.0)])
def test_devkit_default_caps_perfect_detections_of_a_small_set(count, ap40, ap11, caplog):
    # n perfect detections: the walk takes n thresholds (slots 0 .. n-1, precision 1), the other
    # slots have precision 0: AP40 = (n - 1) / 40, AP11 = slots 0, 4, .. below n over 11.
    # Even 40 boxes leave slot 40 empty (97.5 %); from 41 on the walk fills all 41 slots.
    gt = [[car(slot)] for slot in range(count)]
    pred = [[car(slot, score=0.9 - 0.001 * slot)] for slot in range(count)]
    with caplog.at_level(logging.WARNING, logger="vsrd.evaluation"):
        result = evaluate_frames(gt, pred)
    assert result.ap["AP40"]["3d"]["0.7"]["easy"] == pytest.approx(100 * ap40)
    assert result.ap["AP11"]["bev"]["0.5"]["hard"] == pytest.approx(100 * ap11)
    if count <= 40:
        assert len(result.warnings) == 3
        assert f"only {count} counted" in caplog.text and "--config.recall-thresholds uncapped" in caplog.text
    else:
        assert result.warnings == () and "counted" not in caplog.text
    uncapped = evaluate_frames(gt, pred, config=EvaluationConfig(recall_thresholds="uncapped"))
    assert uncapped.ap["AP40"]["3d"]["0.7"]["easy"] == pytest.approx(100.0)
    assert uncapped.warnings == ()


def test_small_set_warning_names_the_option_and_is_silent_otherwise():
    assert small_set_warning("easy", 0) is None and small_set_warning("easy", 41) is None
    assert small_set_warning("easy", 40) is not None
    assert "--config.recall-thresholds uncapped" in small_set_warning("hard", 12)

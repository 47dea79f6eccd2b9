"""Confidence calibration: pairing by BEV IoU, Spearman, the per-bin table, `vsrd evaluate`."""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy.stats import spearmanr

from test_evaluate_cli import SEQUENCE, car, folders  # noqa: F401  (fixture)
from vsrd.calibration import calibration_summary, calibration_table, match_labels, spearman
from vsrd.cli import main
from vsrd.data.kitti_labels import KittiObject


def shifted(label: KittiObject, dx: float, score: float) -> KittiObject:
    """``label`` moved by ``dx`` metres along camera x, with a score."""
    x, y, z = label.location
    return KittiObject(label.type, 0.0, 0, 0.0, label.box2d, label.dimensions, (x + dx, y, z),
                       label.rotation_y, score)


def test_match_labels_pairs_by_bev_iou_and_gives_unpaired_predictions_zero():
    truth = [[car(0), car(1)]]
    # Car 1 predicted exactly, car 0 shifted by 1.8 m (its width: the 4 m x 1.8 m footprint at
    # yaw 0.3 still overlaps), plus a false label 100 m away.
    predictions = [[shifted(car(1), 0.0, 0.9), shifted(car(0), 1.0, 0.5), shifted(car(0), 100.0, 0.2)]]
    matched = match_labels(truth, predictions, [[False, True]])
    assert [m.truth for m in matched] == [1, 0, -1]
    assert matched[0].bev_iou == pytest.approx(1.0)
    assert 0.0 < matched[1].bev_iou < 1.0
    assert matched[2].bev_iou == 0.0 and matched[2].moving is None
    assert [m.moving for m in matched[:2]] == [True, False]
    assert [m.confidence for m in matched] == [0.9, 0.5, 0.2]


def test_spearman_matches_scipy_and_handles_degenerate_input():
    rng = np.random.default_rng(0)
    x = rng.random(50)
    y = x + 0.3 * rng.random(50)
    x, y = x.tolist(), y.tolist()
    assert spearman(x, y) == pytest.approx(spearmanr(x, y).statistic)
    # Perfectly ordered, ties included: average ranks give exactly 1.
    assert spearman([0.1, 0.2, 0.2, 0.9], [0.0, 0.5, 0.5, 0.7]) == pytest.approx(1.0)
    assert spearman([0.3, 0.2, 0.1], [0.1, 0.2, 0.3]) == pytest.approx(-1.0)
    assert spearman([0.5, 0.5, 0.5], [0.1, 0.2, 0.3]) is None
    assert spearman([0.1, 0.2], [0.1, 0.2]) is None


def test_calibration_table_bins_and_means():
    confidence = [0.05, 0.15, 0.65, 0.85, 0.95, 1.0]
    iou = [0.0, 0.2, 0.4, 0.6, 0.8, 1.0]
    table = calibration_table(confidence, iou, edges=(0.0, 0.2, 0.8, 1.0))
    assert [row["count"] for row in table] == [2, 1, 3]
    assert table[0]["mean_bev_iou"] == pytest.approx(0.1)
    assert table[2]["mean_bev_iou"] == pytest.approx(0.8)
    assert table[2]["mean_confidence"] == pytest.approx((0.85 + 0.95 + 1.0) / 3)
    assert table[2]["share_iou_0.5"] == pytest.approx(1.0) and table[1]["share_iou_0.5"] == 0.0
    empty = calibration_table([0.9], [0.9], edges=(0.0, 0.5, 1.0))
    assert empty[0]["count"] == 0 and empty[0]["mean_bev_iou"] is None


def test_summary_splits_static_and_moving():
    truth = [[car(0), car(1)], [car(0), car(1)]]
    predictions = [[shifted(car(0), 0.0, 0.9), shifted(car(1), 2.0, 0.3)],
                   [shifted(car(0), 0.5, 0.8), shifted(car(1), 1.0, 0.4)]]
    summary = calibration_summary(match_labels(truth, predictions, [[False, True]] * 2))
    assert summary["labels"] == 4 and summary["paired"] == 4
    assert summary["spearman"] == pytest.approx(1.0)  # higher score, smaller shift
    assert summary["median_bev_iou_static"] > summary["median_bev_iou_moving"]


def test_evaluate_cli_adds_the_calibration(folders, tmp_path, capsys):  # noqa: F811
    gt, pred = folders
    out = tmp_path / "ap.json"
    main(["evaluate", "--gt", str(gt), "--pred", str(pred), "--json", str(out), "--calibration"])
    assert "Spearman" in capsys.readouterr().out
    data = json.loads(out.read_text())
    calibration = data["calibration"]
    assert calibration["labels"] == 1 and calibration["paired"] == 1
    assert calibration["median_bev_iou_static"] == pytest.approx(1.0)
    assert calibration["spearman"] is None  # one label: undefined
    assert sum(row["count"] for row in calibration["table"]) == 1

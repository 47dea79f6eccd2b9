"""``vsrd evaluate`` and :func:`vsrd.evaluation.evaluate_directories`: pairing, JSON, errors."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from vsrd.cli import main
from vsrd.data.kitti_labels import KittiObject, LabelFormatError, write_kitti_labels
from vsrd.data.sequence import DataError
from vsrd.evaluation import EvaluationConfig, evaluate_directories

SEQUENCE = "2013_05_28_drive_0000_sync"


def car(slot: int, score: float | None = None) -> KittiObject:
    """A car at lateral slot ``slot`` (10 m apart: different slots never overlap)."""
    return KittiObject(type="Car", truncation=0.0, occlusion=0, alpha=0.0,
                       box2d=(200.0 * slot, 100.0, 200.0 * slot + 100.0, 200.0),
                       dimensions=(1.5, 1.8, 4.0), location=(10.0 * slot, 1.6, 20.0),
                       rotation_y=0.3, score=score)


@pytest.fixture
def folders(tmp_path: Path) -> tuple[Path, Path]:
    """GT: frame 12 (static car 0, moving car 1) and frame 13 (static car 2), with moving.json;
    predictions: frame 12 only, under a shorter numeric name, exact on car 0 (score 0.9)."""
    gt, pred = tmp_path / "gt", tmp_path / "pred"
    write_kitti_labels(gt / SEQUENCE / "0000000012.txt", [car(0), car(1)])
    write_kitti_labels(gt / SEQUENCE / "0000000013.txt", [car(2)])
    (gt / SEQUENCE / "moving.json").write_text(
        json.dumps({"0000000012": [0, 1], "0000000013": [0]})
    )
    write_kitti_labels(pred / SEQUENCE / "000012.txt", [car(0, score=0.9)])
    return gt, pred


def test_cli_prints_a_table_and_writes_json_of_the_documented_shape(folders, tmp_path, capsys):
    gt, pred = folders
    out = tmp_path / "results" / "ap.json"
    main(["evaluate", "--gt", str(gt), "--pred", str(pred), "--json", str(out)])
    printed = capsys.readouterr().out
    assert "3d@0.7" in printed and "Easy" in printed and "Moderate" in printed
    data = json.loads(out.read_text())
    assert set(data) == {"Car", "frames", "gt", "predictions", "warnings"}
    assert (data["frames"], data["gt"], data["predictions"]) == (2, 3, 1)
    for recall_set in ("AP40", "AP11"):
        assert set(data["Car"][recall_set]) == {"3d", "bev", "2d"}
        for by_overlap in data["Car"][recall_set].values():
            assert set(by_overlap) == {"0.7", "0.5", "0.3"}
            for by_difficulty in by_overlap.values():
                assert set(by_difficulty) == {"easy", "moderate", "hard"}
    # 1 TP of 3 GT (frame 13 has no prediction file: its car is a miss). The devkit's walk
    # takes the one TP score as the threshold of slot 0 (precision 1), every later slot has
    # precision 0: AP40 (slots 1..40) = 0, AP11 (slots 0, 4, .., 40) = 1 / 11. With 3 <= 40
    # counted boxes the table and the JSON warn, naming the uncapped option.
    assert data["Car"]["AP40"]["3d"]["0.7"]["easy"] == 0.0
    assert data["Car"]["AP11"]["bev"]["0.5"]["hard"] == pytest.approx(100 / 11)
    assert len(data["warnings"]) == 3 and "only 3 counted" in data["warnings"][0]
    assert "WARNING" in printed and "--config.recall-thresholds uncapped" in printed


def test_uncapped_option_gives_the_small_set_variant_without_warning(folders, tmp_path, capsys):
    gt, pred = folders
    out = tmp_path / "ap.json"
    main(["evaluate", "--gt", str(gt), "--pred", str(pred), "--json", str(out),
          "--config.recall-thresholds", "uncapped"])
    assert "WARNING" not in capsys.readouterr().out
    data = json.loads(out.read_text())
    # Steps k need ceil(3k/40) TPs: k 0..13 reachable with precision 1, the rest 0.
    # AP40 = 13 / 40 = 32.5 %; AP11 steps 0, 4, 8, 12 reachable: 4 / 11 = 36.36 %.
    assert data["Car"]["AP40"]["3d"]["0.7"]["easy"] == pytest.approx(32.5)
    assert data["Car"]["AP11"]["bev"]["0.5"]["hard"] == pytest.approx(400 / 11)
    assert data["warnings"] == []


def test_objects_subsets_read_moving_json(folders):
    gt, pred = folders
    uncapped = EvaluationConfig(recall_thresholds="uncapped")
    static = evaluate_directories(gt, pred, objects="static", config=uncapped)
    # Static: cars 0 and 2 count, car 0 found: ceil(2k/40) <= 1 for k <= 20 -> AP40 50 %.
    assert static["gt"] == 2
    assert static["Car"]["AP40"]["3d"]["0.7"]["easy"] == pytest.approx(50.0)
    moving = evaluate_directories(gt, pred, objects="moving", config=uncapped)
    # Moving: only car 1, missed; the detection of car 0 is consumed, not a FP.
    assert moving["gt"] == 1
    assert moving["Car"]["AP40"]["3d"]["0.7"]["easy"] == 0.0


def test_min_frame_confidence_drops_frames_without_predictions(folders):
    gt, pred = folders
    confident = evaluate_directories(gt, pred, min_frame_confidence=0.8)
    assert (confident["frames"], confident["gt"]) == (1, 2)  # frame 13 (no predictions) dropped
    assert evaluate_directories(gt, pred, min_frame_confidence=0.0)["frames"] == 2


def test_metric_set_selects_recall_sampling(folders, tmp_path):
    gt, pred = folders
    out = tmp_path / "r11.json"
    main(["evaluate", "--gt", str(gt), "--pred", str(pred), "--json", str(out),
          "--config.recall-sets", "AP11"])
    assert set(json.loads(out.read_text())["Car"]) == {"AP11"}


def test_prediction_without_ground_truth_is_an_error_listing_it(folders):
    gt, pred = folders
    write_kitti_labels(pred / SEQUENCE / "0000000099.txt", [car(0, score=0.5)])
    write_kitti_labels(pred / "other_sequence" / "0000000012.txt", [car(0, score=0.5)])
    with pytest.raises(DataError, match="2 prediction file") as error:
        evaluate_directories(gt, pred)
    assert "0000000099.txt" in str(error.value) and "other_sequence" in str(error.value)


def test_bad_line_names_file_and_line(folders):
    gt, pred = folders
    path = pred / SEQUENCE / "000012.txt"
    path.write_text(car(0, score=0.9).to_line() + "\n\nCar 0 0 0 1 2 3 4 1.5 1.8 4.0 0 1 x 0 0.5\n")
    with pytest.raises(LabelFormatError, match=rf"{path.name}:3: non-numeric"):
        evaluate_directories(gt, pred)
    path.write_text("Car 0 0 0 1 2 3 4 1.5 1.8\n")
    with pytest.raises(LabelFormatError, match=rf"{path.name}:1: expected 15 or 16 columns"):
        evaluate_directories(gt, pred)
    path.write_text("Car 0 0 0 1 2 3 4 1.5 -1.8 4.0 0 1 20 0 0.5\n")
    with pytest.raises(LabelFormatError, match=rf"{path.name}:1: non-positive size"):
        evaluate_directories(gt, pred)


def test_prediction_without_score_names_file_and_line(folders):
    gt, pred = folders
    path = pred / SEQUENCE / "000012.txt"
    path.write_text(car(0, score=0.9).to_line() + "\n" + car(1).to_line() + "\n")
    with pytest.raises(DataError, match=rf"{path.name}:2: prediction without a score"):
        evaluate_directories(gt, pred)


def test_moving_flags_must_match_the_label_lines(folders):
    gt, pred = folders
    (gt / SEQUENCE / "moving.json").write_text(json.dumps({"0000000012": [0], "0000000013": [0]}))
    with pytest.raises(DataError, match="0000000012"):
        evaluate_directories(gt, pred, objects="static")
    (gt / SEQUENCE / "moving.json").unlink()
    with pytest.raises(DataError, match="moving.json"):
        evaluate_directories(gt, pred, objects="moving")
    assert evaluate_directories(gt, pred)["gt"] == 3  # "all" needs no flags


def test_two_files_naming_one_frame_are_an_error(folders):
    gt, pred = folders
    write_kitti_labels(pred / SEQUENCE / "12.txt", [car(0, score=0.5)])
    with pytest.raises(DataError, match="same frame"):
        evaluate_directories(gt, pred)


def test_missing_directory_is_an_error(tmp_path):
    with pytest.raises(DataError, match="not found"):
        evaluate_directories(tmp_path / "nope", tmp_path)

"""bench/detector.py: the labels' own AP (label files without a score column, share of frames
labelled), test sequences rebuilt from their seed (``--test-frames``)."""

import importlib.util
import sys
from pathlib import Path

import numpy as np
import pytest

from vsrd.data.kitti_labels import kitti_object_from_box, read_kitti_labels, write_kitti_labels

BENCH = Path(__file__).resolve().parents[1] / "bench" / "detector.py"


@pytest.fixture(scope="module")
def bench():
    spec = importlib.util.spec_from_file_location("bench_detector", BENCH)
    module = importlib.util.module_from_spec(spec)
    sys.modules["bench_detector"] = module
    spec.loader.exec_module(module)
    return module


def car(x: float, z: float, score: float | None = None):
    # a near, unoccluded, 60-px-tall car: Easy
    return kitti_object_from_box(np.array([x, 1.5, z]), np.array([4.2, 1.5, 1.8]), 0.3,
                                 (300.0 + 20 * x, 120.0, 420.0 + 20 * x, 180.0), score=score)


def test_label_quality_reads_labels_without_a_score_as_confidence_one(bench, tmp_path):
    gt, pseudo = tmp_path / "gt", tmp_path / "pseudo"
    for index in range(21):  # 42 Easy cars: AP40 is capped below 41 counted boxes
        name = f"{index:010d}.txt"
        write_kitti_labels(gt / "seq" / name, [car(-3.0, 10.0 + index), car(3.0, 15.0)])
        # ground truth used as pseudo labels: 15 columns, no score
        write_kitti_labels(pseudo / "seq" / name, [car(-3.0, 10.0 + index), car(3.0, 15.0)])
    assert read_kitti_labels(pseudo / "seq" / "0000000000.txt")[0].score is None
    quality = bench.label_quality(gt, pseudo, ["seq"], tmp_path / "work")
    assert quality["frames"] == 21
    assert quality["ap"]["bev@0.5 easy"] == pytest.approx(100.0)
    # a wrong 15-column label lowers it: the score-1 copy is what is evaluated
    for index in range(10):
        write_kitti_labels(pseudo / "seq" / f"{index:010d}.txt", [car(-3.0, 30.0), car(3.0, 15.0)])
    worse = bench.label_quality(gt, pseudo, ["seq"], tmp_path / "work")
    assert worse["ap"]["bev@0.5 easy"] < 90.0
    # the copies carry the score 1, the originals are untouched
    copied = read_kitti_labels(tmp_path / "work" / "pseudo_scored" / "seq" / "0000000001.txt")
    assert [obj.score for obj in copied] == [1.0, 1.0]
    assert read_kitti_labels(pseudo / "seq" / "0000000001.txt")[0].score is None


def test_label_quality_keeps_existing_scores(bench, tmp_path):
    gt, pseudo = tmp_path / "gt", tmp_path / "pseudo"
    write_kitti_labels(gt / "seq" / "0000000000.txt", [car(-3.0, 10.0)])
    write_kitti_labels(pseudo / "seq" / "0000000000.txt", [car(-3.0, 10.0, score=0.4)])
    bench.label_quality(gt, pseudo, ["seq"], tmp_path / "work")
    copied = read_kitti_labels(tmp_path / "work" / "pseudo_scored" / "seq" / "0000000000.txt")
    assert copied[0].score == pytest.approx(0.4)


def test_label_quality_reports_the_share_of_training_frames_labelled(bench, tmp_path):
    gt, pseudo = tmp_path / "gt", tmp_path / "pseudo"
    for index in range(4):  # 4 training frames, 1 of them without a pseudo-label file
        write_kitti_labels(gt / "seq" / f"{index:010d}.txt", [car(-3.0, 10.0)])
    for index in range(3):
        write_kitti_labels(pseudo / "seq" / f"{index:010d}.txt", [car(-3.0, 10.0, score=0.9)])
    quality = bench.label_quality(gt, pseudo, ["seq"], tmp_path / "work")
    assert (quality["frames"], quality["training_frames"]) == (3, 4)
    assert quality["share_labelled"] == pytest.approx(0.75)


def test_test_frames_default_to_the_training_frames(bench):
    assert bench.frames_per_test_sequence(bench.parse_arguments(["--frames", "100"])) == 100
    args = bench.parse_arguments(["--frames", "100", "--test-frames", "40"])
    assert (args.frames, bench.frames_per_test_sequence(args)) == (100, 40)


def test_sequences_are_rebuilt_identically_from_their_seed(bench, tmp_path):
    # what lets --test-frames reuse an earlier benchmark's test sequences
    first = bench.make_sequences(tmp_path / "a", [10], 2, varied=False)
    second = bench.make_sequences(tmp_path / "b", [10], 2, varied=False)
    assert first == second
    files = sorted(p.relative_to(tmp_path / "a") for p in (tmp_path / "a").rglob("*") if p.is_file())
    assert any(p.suffix == ".png" for p in files)
    for path in files:
        assert (tmp_path / "a" / path).read_bytes() == (tmp_path / "b" / path).read_bytes(), path
    # a different frame count is another sequence (another test set)
    third = bench.make_sequences(tmp_path / "c", [10], 3, varied=False)
    assert len(list((tmp_path / "c").rglob("*.png"))) > len(list((tmp_path / "a").rglob("*.png")))
    assert third == first

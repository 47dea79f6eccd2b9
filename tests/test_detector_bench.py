"""bench/detector.py: the labels' own AP accepts label files without a score column."""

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

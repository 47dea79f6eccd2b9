"""bench/autolabel_robust.py's paired comparison: the noise-seed data sets (same scene, another
noise draw), ``--targets all`` evaluated on every frame, and the gap-to-exact table."""

from __future__ import annotations

import dataclasses
import sys
from pathlib import Path
from types import SimpleNamespace

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "bench"))
import autolabel_robust as bench  # noqa: E402


def test_noise_seed_data_sets_differ_from_their_base_only_in_the_noise_seed() -> None:
    for base in ("pose", "segmenter+pose", "segmenter"):
        assert bench.DATA[base].noise_seed is None
        for seed in bench.NOISE_SEEDS:
            other = bench.DATA[f"{base}@{seed}"]
            assert other.noise_seed == seed
            assert dataclasses.replace(other, noise_seed=None) == bench.DATA[base]


def test_targets_all_is_the_whole_plan() -> None:
    assert bench.target_count("all") is None
    assert bench.target_count("12") == 12
    with pytest.raises(ValueError):
        bench.target_count("most")


def test_a_finished_whole_plan_is_evaluated_on_every_frame(monkeypatch) -> None:
    """Every planned target finished and ``--targets all``: all frames of the sequence (also the
    ones no group covers); else (a part of the plan, or a count) its targets' group frames."""
    sequence = SimpleNamespace(frame_indices=range(10))
    plan = [SimpleNamespace(target_frame=1), SimpleNamespace(target_frame=6)]
    monkeypatch.setattr(bench, "plan_targets", lambda seq, config: (plan, []))
    done = [{"target_frame": 1, "group_frames": [0, 1, 2]}, {"target_frame": 6, "group_frames": [5, 6]}]
    assert bench.evaluation_frames(sequence, None, done, True) == (list(range(10)), "sequence")
    assert bench.evaluation_frames(sequence, None, done, False) == ([0, 1, 2, 5, 6], "own targets")
    assert bench.evaluation_frames(sequence, None, done[:1], True) == ([0, 1, 2], "own targets")


def _row(ap: float, on: str = "sequence", config: str = "c") -> dict:
    return {"static_ap": {"bev": (ap, ap - 1.0)}, "evaluated_on": on, "config": config}


def test_gap_rows_pair_each_data_set_with_exact_and_spread_over_noise_seeds() -> None:
    report = {"data": {
        "exact": {"c": _row(100.0)},
        "pose": {"c": _row(95.0), "old": _row(50.0, on="own targets")},  # an old row: not paired
        "segmenter+pose": {"c": _row(90.0)},
        "segmenter+pose@1": {"c": _row(84.0)},
        "segmenter+pose@2": {"c": _row(93.0)},
    }}
    rows, spreads = bench.gap_rows(report)
    assert ("pose", "c", 95.0, 5.0) in rows and ("segmenter+pose@1", "c", 84.0, 16.0) in rows
    assert all(config == "c" for _, config, _, _ in rows) and len(rows) == 5
    assert len(spreads) == 1
    base, config, seeds, mean, low, high, gap, gap_low, gap_high = spreads[0]
    assert (base, config, seeds) == ("segmenter+pose", "c", 3)
    assert (mean, low, high) == pytest.approx((89.0, 84.0, 93.0))
    assert (gap, gap_low, gap_high) == pytest.approx((11.0, 7.0, 16.0))


def test_the_per_car_cell_counts_hits_and_unpaired_frames() -> None:
    import autolabel_robust_percar as percar

    pairs = [(10, 0.7), (11, 0.4), (12, percar.UNPAIRED), (14, percar.UNPAIRED), (15, 0.5)]
    assert percar.cell(pairs) == "2/5 0.32 u2@12-14"
    assert percar.cell([(3, 0.9)]) == "1/1 0.90 u0"
    assert percar.cell([]) == "-"


def test_added_labels_are_the_new_lines_each_with_its_best_ground_truth_overlap() -> None:
    import autolabel_robust_added as added
    from vsrd.data.kitti_labels import KittiObject

    def car(x: float, z: float) -> KittiObject:
        return KittiObject("Car", 0.0, 0, 0.0, (0, 0, 10, 10), (1.5, 1.8, 4.0), (x, 1.5, z), 0.0, 0.5)

    base, other = [car(0.0, 10.0)], [car(0.0, 10.0), car(5.0, 20.0)]
    assert added.added_lines(base, other) == [other[1]]
    assert added.best_overlap(other[1], [car(5.0, 20.0), car(0.0, 10.0)]) == pytest.approx(1.0)
    assert added.best_overlap(other[1], [car(0.0, 10.0)]) == 0.0
    assert added.best_overlap(other[1], []) == 0.0

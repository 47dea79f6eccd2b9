"""bench/pose_smoothing.py: its drives and its tables (the numbers in bench/autolabel_robust.md)."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "bench"))
import pose_smoothing as bench  # noqa: E402


def test_the_turn_ends_a_quarter_turn_later_and_the_circle_is_on_its_radius() -> None:
    poses, _ = bench.turn(5.0, 10.0, 1.0)
    forward = poses[-1, :3, 2]
    assert np.allclose(forward, [0, 1, 0], atol=0.05)  # heading 90 degrees at the end
    circle, _ = bench.circle()
    assert np.allclose(np.linalg.norm(circle[:, :2, 3] - [0, 60], axis=1), 60)


def test_tables_show_the_jitter_shrinking(monkeypatch, capsys) -> None:
    monkeypatch.setattr(sys, "argv", ["pose_smoothing.py", "--draws", "1"])
    bench.main()
    rows = {line.split("|")[1].strip(): line for line in capsys.readouterr().out.splitlines()
            if line.startswith("| ")}
    none, smoothed = float(rows["none"].split("|")[3]), float(rows["12, 2"].split("|")[3])
    assert smoothed < none / 2.5

"""The demo pipeline end to end on a tiny scene (quick preset: checks the plumbing, not quality)."""

import json

from vsrd.data.synthetic import SynthConfig
from vsrd.demo import run_demo

TINY = SynthConfig(seed=5, frames=10, parked_cars=4, moving_cars=1, half_resolution=True)


def test_demo_runs_synth_autolabel_evaluate_and_report(tmp_path):
    result = run_demo(tmp_path / "demo", preset_name="quick", max_targets=1, synth_config=TINY)
    assert result.targets_labeled == 1
    labels = sorted(result.labels.glob("*.txt"))
    assert labels and result.frames_evaluated == len(labels)
    evaluation = json.loads(result.evaluation.read_text())
    assert set(evaluation) == {"frames", "all", "static", "moving"}
    assert set(evaluation["all"]["Car"]["AP40"]) == {"3d", "bev", "2d"}
    assert evaluation["all"]["predictions"] > 0
    assert "AP40 (%)" in result.table and "Static cars" in result.table
    assert result.report is not None and result.report.is_file()
    # A rerun reuses the scene and the finished target.
    again = run_demo(tmp_path / "demo", preset_name="quick", max_targets=1, synth_config=TINY, report=False)
    assert again.targets_labeled == 1 and again.table == result.table

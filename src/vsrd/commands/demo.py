"""``vsrd demo``: the whole pipeline on the synthetic scene that ships with the package."""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

from vsrd.autolabel.config import fast_preset
from vsrd.commands.autolabel import AutolabelPreset


@dataclass(frozen=True)
class Demo:
    """Generate the built-in synthetic street, auto-label its cars in 3D, evaluate the labels
    against the scene's ground truth and write an HTML report. Minutes on a laptop CPU."""

    out: Path = Path("vsrd-demo")
    """Output folder (scene, labels, ground truth, evaluation.json, report/). Reruns reuse it."""
    max_targets: int | None = 6
    """Label at most this many target frames, spread over the scene (each labels its whole group of
    frames); None = all."""
    device: Literal["cpu", "cuda"] = "cpu"
    """Where to optimise."""
    report: bool = True
    """Write the HTML report."""
    progress: bool = True
    """Show progress bars (--no-progress: none)."""
    config: AutolabelPreset = field(default_factory=fast_preset)  # type: ignore[valid-type]
    """Auto-labeling configuration: a preset subcommand (fast, the default; paper: the released
    code's values, hours on a CPU; quick: a smoke test, not meant for label quality) whose fields
    can all be overridden, e.g. `quick --config.optim.steps 10` (after the options above)."""

    def run(self) -> None:
        from vsrd.demo import run_demo
        from vsrd.threads import LABELING_THREAD_CAP, configure_threads

        configure_threads(None, cap=LABELING_THREAD_CAP)  # OMP_NUM_THREADS, else 1 (vsrd.threads)
        started = time.perf_counter()
        result = run_demo(
            self.out, preset_name=self.config.preset, max_targets=self.max_targets,
            device=self.device, report=self.report, config=self.config, progress=self.progress,
        )
        minutes = (time.perf_counter() - started) / 60
        print(f"\nScene:        {result.data}")
        print(f"Pseudo labels: {result.labels} ({result.targets_labeled} targets, "
              f"{result.frames_evaluated} frames)")
        print(f"Ground truth: {result.ground_truth}")
        print(f"\n{result.table}\n")
        print(f"Evaluation:   {result.evaluation}")
        if result.report is not None:
            print(f"Report:       {result.report}")
        print(f"Done in {minutes:.1f} min.")

"""Seconds of the track fusion, ``"medoid"`` against ``"medoid-masks"``, side by side on finished
runs (each fused in a scratch copy of the run, so the run is untouched; fusion changes no fit).

    python bench/track_fusion_speed.py --data /tmp/robust10/w/data/segmenter+pose \\
        --runs /tmp/robust10/w/segmenter+pose-new-static+...+fuse+minsrc8+masks ... [--repeats 3]

Prints, per run, the median wall seconds of :func:`vsrd.autolabel.run.fuse_labels` with each
mode (``robust`` otherwise), the sequence's frames and the targets fused, with the machine's load
average before and after.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import shutil
import statistics
import tempfile
import time
from pathlib import Path

import torch

from vsrd.autolabel.config import robust_preset
from vsrd.autolabel.run import fuse_labels
from vsrd.autolabel.track_fusion import PER_TARGET_LABELS
from vsrd.data.folder import open_sequence


def fusion_seconds(sequence, run: Path, mode: str, repeats: int) -> float:
    """Median wall seconds of fusing ``run``'s targets with ``robust.track_fusion=mode``."""
    config = robust_preset()
    config = dataclasses.replace(config, robust=dataclasses.replace(config.robust, track_fusion=mode))
    times = []
    for _ in range(repeats):
        with tempfile.TemporaryDirectory() as scratch:
            out = Path(scratch) / "run"
            for folder in ("targets", PER_TARGET_LABELS):
                shutil.copytree(run / folder, out / folder)
            started = time.perf_counter()
            fuse_labels(sequence, out, config)
            times.append(time.perf_counter() - started)
    return statistics.median(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, required=True, help="the runs' KITTI-360-layout root")
    parser.add_argument("--sequence", default="2013_05_28_drive_0000_sync")
    parser.add_argument("--runs", type=Path, nargs="+", required=True, help="finished fused runs")
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    torch.set_num_threads(1)
    print(f"load average before: {os.getloadavg()}")
    sequence = open_sequence(args.data, args.sequence)
    for run in args.runs:
        targets = len(list((run / "targets" / args.sequence).glob("*.json")))
        row = {mode: fusion_seconds(sequence, run, mode, args.repeats) for mode in ("medoid", "medoid-masks")}
        print(f"{run.name}: {len(sequence.frames)} frames, {targets} targets: "
              + ", ".join(f"{mode} {seconds:.1f} s" for mode, seconds in row.items()))
    print(f"load average after: {os.getloadavg()}")


if __name__ == "__main__":
    main()

"""Benchmark: wall time of ``generate_sequence`` for the default 60-frame full-resolution scene.

Run: ``python bench/synth_speed.py [--frames 60] [--half-resolution] [--workers 2] [--repeats 1]
[--preset none|moving] [--mask-noise none|segmenter]``. Prints one
markdown table row per run (results go in bench/synth_speed.md with the machine and date).
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import platform
import tempfile
import time
from pathlib import Path

from vsrd.data.synthetic import SynthConfig, generate_sequence
from vsrd.data.synthetic_config import MASK_NOISE_PRESETS, SCENE_PRESETS, mask_noise_preset, scene_preset


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--frames", type=int, default=60)
    parser.add_argument("--half-resolution", action="store_true")
    parser.add_argument("--repeats", type=int, default=1)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--workers", type=int, default=SynthConfig().workers)
    parser.add_argument("--preset", choices=sorted(SCENE_PRESETS), default="none")
    parser.add_argument("--mask-noise", choices=sorted(MASK_NOISE_PRESETS), default="none")
    arguments = parser.parse_args()
    base = mask_noise_preset(scene_preset(SynthConfig(), arguments.preset), arguments.mask_noise)
    config = dataclasses.replace(
        base, frames=arguments.frames, half_resolution=arguments.half_resolution,
        seed=arguments.seed, workers=arguments.workers, progress=False,
    )
    print(f"# {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs visible, "
          f"load average {os.getloadavg()[0]:.2f}")
    print("| preset | mask noise | frames | resolution | workers | cars (moving) | wall s | s/frame | CPU s |")
    print("|---|---|---|---|---|---|---|---|---|")
    for _ in range(arguments.repeats):
        with tempfile.TemporaryDirectory() as folder:
            cpu_start = time.process_time()
            summary = generate_sequence(Path(folder), config)
            cpu = time.process_time() - cpu_start
        resolution = "704x188" if config.half_resolution else "1408x376"
        print(f"| {arguments.preset} | {arguments.mask_noise} | {summary.frames} | {resolution} | {config.workers} | {summary.cars} ({summary.moving_cars}) | "
              f"{summary.seconds:.1f} | {summary.seconds / summary.frames:.3f} | {cpu:.1f} |")


if __name__ == "__main__":
    main()

"""Seconds per ``paper`` step with the residual field on, exact against the residual soft-min
cutoff (``RenderConfig.residual_softmin_cutoff``), side by side in one process.

Usage::

    python bench/autolabel_paper_steps.py [--cars 8] [--views 17] [--steps 20] [--at 1000 2500] \
        [--cutoffs none 20] [--ray-chunks none 125] [--chunk-threads 1] [--compiled off on] \
        [--threads 1] [--json /tmp/vsrd-paper-steps.json]

The scene is ``bench/autolabel_scaling.py``'s (``--cars`` cuboid cars in two parked rows,
``--views`` cameras, the target in the middle, full resolution, masks = projected hulls). The
boxes start where the warm-up would have brought them (on the cars, shifted 0.2 m sideways and
turned 0.05 rad: a bench stand-in for 1000 box-only steps, no ground truth is used by any
labeling run); then the ``paper`` loop runs ``1 + --steps`` steps with the annealing schedule of
step ``--at`` onwards of its 3000 (std, temperature and cos-anneal of that step; the residual
field and eikonal term on; learning rates at their start values). The first step is discarded
(warm-up of the process); per step it records wall and process CPU seconds
(``time.process_time``) and the losses, so old and new can be compared step by step.
"""

from __future__ import annotations

import argparse
import itertools
import dataclasses
import json
import os
import resource
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))

from autolabel_scaling import CAR_SIZE, car_boxes, scene_views  # noqa: E402

from vsrd.autolabel import components, loop  # noqa: E402
from vsrd.autolabel.components import LoopComponents  # noqa: E402
from vsrd.autolabel.config import paper_preset  # noqa: E402


def run(views, cars: int, at: int, steps: int, cutoff: float | None,
        ray_chunk: int | None = None, chunk_threads: int | None = 1,
        compiled: bool = False) -> dict:
    """``1 + steps`` paper steps from the schedule of step ``at``; per-step seconds and losses."""
    centres, yaws = car_boxes(cars)
    start = (torch.tensor(centres + np.array([0.2, 0.0, 0.0]), dtype=torch.float32),
             torch.tensor(CAR_SIZE, dtype=torch.float32).repeat(cars, 1),
             torch.tensor(yaws + 0.05, dtype=torch.float32))
    base = paper_preset()
    config = dataclasses.replace(
        base, render=dataclasses.replace(base.render, residual_softmin_cutoff=cutoff,
                                         ray_chunk=ray_chunk, chunk_threads=chunk_threads,
                                         compiled_residual=compiled),
        optim=dataclasses.replace(base.optim, log_every=1))
    wall, cpu, faults = [], [], []

    def after(step: int, scene) -> bool:
        wall.append(time.perf_counter())
        cpu.append(time.process_time())
        faults.append(resource.getrusage(resource.RUSAGE_SELF).ru_minflt)
        return step >= steps

    components.INITIALISERS["bench-on-cars"] = lambda views_, config_: start
    components.STOPPING_RULES["bench-after"] = lambda config_: after
    schedule = loop.step_schedule
    loop.step_schedule = lambda step, config_: schedule(step + at, config_)
    try:
        wall.append(time.perf_counter())
        cpu.append(time.process_time())
        faults.append(resource.getrusage(resource.RUSAGE_SELF).ru_minflt)
        boxes = loop.optimise_target(
            views, config, components=LoopComponents("bench-on-cars", "dense", "static",
                                                     "bench-after", rematch_every=1))
    finally:
        loop.step_schedule = schedule
    wall_steps, cpu_steps = np.diff(wall)[1:], np.diff(cpu)[1:]
    return {"at": at, "cutoff": cutoff, "ray_chunk": ray_chunk, "chunk_threads": chunk_threads,
            "compiled_residual": compiled,
            "steps": len(wall_steps),
            "wall_s_per_step": float(wall_steps.mean()), "cpu_s_per_step": float(cpu_steps.mean()),
            "wall_s_of_each_step": [round(float(s), 3) for s in wall_steps],
            "cpu_s_of_each_step": [round(float(s), 3) for s in cpu_steps],
            # minor page faults: fresh memory pages the step touched (large tensors are mapped
            # and returned to the system on every allocation)
            "page_faults_per_step": float(np.diff(faults)[1:].mean()),
            # the process's peak so far: the first row's is its own peak (list the lean one first)
            "max_rss_mb_so_far": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
            "losses": [record["total"] for record in boxes.loss_history],
            "load_average": os.getloadavg()[0]}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cars", type=int, default=8)
    parser.add_argument("--views", type=int, default=17)
    parser.add_argument("--steps", type=int, default=20)
    parser.add_argument("--at", type=int, nargs="+", default=[1000, 2500])
    parser.add_argument("--cutoffs", nargs="+", default=["none", "20"])
    parser.add_argument("--ray-chunks", nargs="+", default=["none"],
                        help="render.ray_chunk values to compare (none = all rays at once)")
    parser.add_argument("--chunk-threads", nargs="+", default=["1"],
                        help="render.chunk_threads values to compare (auto = the --threads)")
    parser.add_argument("--compiled", nargs="+", default=["off"], choices=["off", "on"],
                        help="render.compiled_residual values to compare (paper: on)")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--json", type=Path, default=Path("/tmp/vsrd-paper-steps.json"))
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    views, _ = scene_views(args.cars, args.views, "full")
    rows = []
    for at in args.at:
        for text in args.cutoffs:
            for chunk_text, threads_text, compiled_text in itertools.product(
                    args.ray_chunks, args.chunk_threads, args.compiled):
                cutoff = None if text == "none" else float(text)
                chunk = None if chunk_text == "none" else int(chunk_text)
                chunk_threads = None if threads_text == "auto" else int(threads_text)
                row = run(views, args.cars, at, args.steps, cutoff, chunk, chunk_threads,
                          compiled_text == "on")
                rows.append(row)
                print(f"step {at}+, cutoff {text}, ray chunk {chunk_text}, "
                      f"chunk threads {threads_text}, compiled {compiled_text}: "
                      f"{row['wall_s_per_step']:.2f} s wall, "
                      f"{row['cpu_s_per_step']:.2f} s CPU per step over {row['steps']} steps, "
                      f"{row['page_faults_per_step']:.0f} page faults per step, "
                      f"load {row['load_average']:.1f}", flush=True)
        exact = next((r for r in rows if r["at"] == at and r["cutoff"] is None
                      and r["ray_chunk"] is None), None)
        # without a one-pass row, the first row of this step compares with the others
        exact = exact or next(r for r in rows if r["at"] == at)
        for row in rows:
            if exact is not None and row["at"] == at and row is not exact:
                diff = max(abs(a - b) / abs(b) for a, b in zip(row["losses"], exact["losses"]))
                row["max_relative_loss_difference"] = diff
                print(f"  cutoff {row['cutoff']}, ray chunk {row['ray_chunk']}, chunk threads "
                      f"{row['chunk_threads']}, compiled {row['compiled_residual']}: losses of all steps within {diff:.1e} "
                      f"(relative) of the first row's")
    report = {"date": time.strftime("%a %b %d %H:%M:%S UTC %Y", time.gmtime()),
              "cars": args.cars, "views": args.views, "threads": args.threads,
              "max_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
              "rows": rows}
    args.json.write_text(json.dumps(report, indent=1))
    print(json.dumps({k: v for k, v in report.items() if k != "rows"}))


if __name__ == "__main__":
    main()

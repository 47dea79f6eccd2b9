"""Candidate cheaper ``fast`` settings against today's ``fast``, side by side in one run.

Usage (resumable: finished (variant, target) pairs are skipped on rerun)::

    python bench/autolabel_speed_variants.py --work /tmp/vsrd-variants [--data noisy] \
        [--targets 46] [--variants base rays256 samples8 rays256-samples8] [--threads 1]

Every target is labeled by every variant before the next target starts (variants interleaved,
so a change of the machine's load hits all of them alike). Per (variant, target) it records
the wall seconds and the process CPU seconds (``time.process_time``, one thread) of the whole
target (loading, optimisation, scoring, writing) and the steps; then prints, per variant, the
median and mean seconds per target and AP40 at IoU 0.5 (Easy / Hard; BEV and 3D; static and all
cars) on the group frames of the targets every variant finished (ground truth read only to
evaluate, as in ``bench/autolabel_speed.py``, whose data sets and evaluation it reuses).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))

from autolabel_speed import DATA, evaluate  # noqa: E402

from vsrd.autolabel.config import AutolabelConfig, fast_preset  # noqa: E402
from vsrd.autolabel.outputs import target_record_path, write_target  # noqa: E402
from vsrd.autolabel.run import optimise_and_score, plan_targets  # noqa: E402
from vsrd.autolabel.targets import spread_evenly  # noqa: E402
from vsrd.data.export_gt import read_true_poses  # noqa: E402
from vsrd.data.kitti360 import read_kitti360, read_kitti360_ground_truth  # noqa: E402
from vsrd.data.synthetic import generate_unless_present  # noqa: E402


def _replace(config: AutolabelConfig, **sections) -> AutolabelConfig:
    """``config`` with fields of its sections replaced: ``section={"field": value}``."""
    return dataclasses.replace(config, **{
        name: dataclasses.replace(getattr(config, name), **values)
        for name, values in sections.items()
    })


def variants() -> dict[str, AutolabelConfig]:
    """The candidate settings, by name; ``fast`` is the imported code's preset, ``base`` is
    ``fast`` before issue 13 (512 rays of 16 + 16 samples; ``rays256-samples8`` is the ``fast``
    preset since)."""
    base = _replace(fast_preset(), rays={"rays_per_step": 512},
                    render={"coarse_samples": 16, "fine_samples": 16})
    fast = base.fast
    return {
        "fast": fast_preset(),
        "base": base,
        "rays256": _replace(base, rays={"rays_per_step": 256}),
        "samples8": _replace(base, render={"coarse_samples": 8, "fine_samples": 8}),
        "rays256-samples8": _replace(base, rays={"rays_per_step": 256},
                                     render={"coarse_samples": 8, "fine_samples": 8}),
        "stop-loose": dataclasses.replace(base, fast=dataclasses.replace(
            fast, stop_translation=0.04, stop_rotation=0.02)),
        "rays256-stop-loose": dataclasses.replace(
            _replace(base, rays={"rays_per_step": 256}),
            fast=dataclasses.replace(fast, stop_translation=0.04, stop_rotation=0.02)),
    }


DEFAULT_VARIANTS = ("base", "rays256", "samples8", "rays256-samples8")
"""The variants run by default (the stop-loose ones only on request)."""


def label(sequence, target, out: Path, config: AutolabelConfig) -> dict:
    """Label one target; the record gains ``wall`` and ``cpu`` (process CPU s) of the whole."""
    wall, cpu = time.perf_counter(), time.process_time()
    result = optimise_and_score(sequence, target, config)
    result.record["wall"] = time.perf_counter() - wall
    result.record["cpu"] = time.process_time() - cpu
    write_target(out, target, result.boxes, result.labels, result.record)
    return result.record


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--work", type=Path, default=Path("/tmp/vsrd-variants"))
    parser.add_argument("--data", default="noisy", choices=list(DATA))
    parser.add_argument("--targets", type=int, default=None, help="default: all")
    parser.add_argument("--variants", nargs="+", default=list(DEFAULT_VARIANTS),
                        choices=list(variants()))
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--report-only", action="store_true",
                        help="evaluate what is there, label nothing")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    configs = {name: variants()[name] for name in args.variants}
    synth = DATA[args.data]
    root = args.work / args.data
    generate_unless_present(root, synth)
    sequence = read_kitti360(root, synth.sequence_name)
    targets, _ = plan_targets(sequence, fast_preset())
    chosen = [targets[i] for i in spread_evenly(list(range(len(targets))),
                                                 min(args.targets or len(targets), len(targets)))]
    outs = {name: args.work / f"{args.data}-{name}" for name in configs}
    loads = [os.getloadavg()[0]]
    for target in [] if args.report_only else chosen:
        for name, config in configs.items():
            if target_record_path(outs[name], sequence.name, target.target_frame).is_file():
                continue
            record = label(sequence, target, outs[name], config)
            print(f"{name}: target {target.target_frame} ({len(target.instance_ids)} cars) "
                  f"{record['wall']:.1f} s wall, {record['cpu']:.1f} s CPU, {record['steps']} "
                  f"steps, load {os.getloadavg()[0]:.1f}", flush=True)
        loads.append(os.getloadavg()[0])
    ground_truth = read_kitti360_ground_truth(root, synth.sequence_name)  # evaluation only
    true_poses = read_true_poses(root, synth.sequence_name)  # evaluation only
    done = [t for t in chosen if all(
        target_record_path(outs[name], sequence.name, t.target_frame).is_file() for name in configs)]
    frames = sorted(f for t in done for f in t.group_frames)
    report = {"date": time.strftime("%a %b %d %H:%M:%S UTC %Y", time.gmtime()),
              "threads": args.threads, "data": args.data, "targets": [t.target_frame for t in done],
              "load_min_max": [min(loads), max(loads)], "variants": {}}
    for name in configs:
        records = [json.loads(target_record_path(outs[name], sequence.name, t.target_frame)
                              .read_text()) for t in done]
        report["variants"][name] = {
            "steps": float(np.mean([r["steps"] for r in records])),
            "wall_median": float(np.median([r["wall"] for r in records])),
            "wall_mean": float(np.mean([r["wall"] for r in records])),
            "cpu_median": float(np.median([r.get("cpu", np.nan) for r in records])),
            "cpu_mean": float(np.mean([r.get("cpu", np.nan) for r in records])),
            "ap": evaluate(sequence, ground_truth, true_poses, outs[name], frames),
        }
    (args.work / f"report-{args.data}.json").write_text(json.dumps(report, indent=1))
    cell = lambda pair: "/".join(f"{v:.1f}" for v in pair)  # noqa: E731
    print(f"\n{args.data}, {len(done)} targets, {args.threads} thread(s), {report['date']}, "
          f"load {min(loads):.1f} to {max(loads):.1f}\n")
    print("| variant | steps/target | s/target wall median (mean) | CPU s/target median (mean) "
          "| static BEV@0.5 E/H | static 3D@0.5 E/H | all BEV@0.5 E/H | all 3D@0.5 E/H |")
    print("|---|---|---|---|---|---|---|---|")
    for name, r in report["variants"].items():
        ap = r["ap"]
        print(f"| {name} | {r['steps']:.0f} | {r['wall_median']:.1f} ({r['wall_mean']:.1f}) | "
              f"{r['cpu_median']:.1f} ({r['cpu_mean']:.1f}) | {cell(ap['static']['bev'])} | "
              f"{cell(ap['static']['3d'])} | {cell(ap['all']['bev'])} | {cell(ap['all']['3d'])} |")


if __name__ == "__main__":
    main()

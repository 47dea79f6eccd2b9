"""Speed and quality of the ``fast`` auto-labeling preset against ``paper``, in one run.

Usage (resumable: finished targets are skipped on rerun)::

    python bench/autolabel_speed.py --work /tmp/vsrd-speed [--data exact noisy] \
        [--fast-targets 26] [--paper-targets 1] [--paper-steps 30] [--threads 1]

1. Generates the default ``vsrd synth`` sequence (``exact``) and the same scene with pose noise
   (5 cm, 0.2 degrees per frame) and mask noise (``noisy``: +-2 px morphology, 1 px blur), unless
   they exist.
2. ``fast``: labels ``--fast-targets`` targets (spread evenly; default all) with the fast preset.
   ``paper``: labels ``--paper-targets`` of them with the paper preset, its step count cut to
   ``--paper-steps`` (the warm-up keeps its share, so seconds per step average the same mix of
   RDF-off and RDF-on steps as the full 3000); its seconds per target at 3000 steps are
   extrapolated from that. ``paper`` is never tuned.
   ``paper-projection`` (unless ``--no-reference``): the paper preset with the projection loss
   only, all 3000 steps, on the fast targets: the cheap part of ``paper`` at its full schedule,
   a quality reference (the full ``paper`` costs hours per target on a CPU).
3. Prints seconds per step and per target (wall time of load + optimisation + scoring + writing)
   of both, their ratio, and AP (R40, static and all cars, Easy / Hard) of each preset's labels
   on the group frames of its targets (ground truth by ``frame_ground_truth`` with the true
   poses, read only to evaluate).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from pathlib import Path

import numpy as np
import torch

from vsrd.autolabel.config import AutolabelConfig, fast_preset, paper_preset
from vsrd.autolabel.outputs import label_path, target_record_path, write_target
from vsrd.autolabel.run import optimise_and_score, plan_targets
from vsrd.autolabel.targets import Target, spread_evenly
from vsrd.data.export_gt import frame_ground_truth, ground_truth_masks, read_true_poses
from vsrd.data.kitti360 import read_kitti360, read_kitti360_ground_truth
from vsrd.data.kitti_labels import read_kitti_labels
from vsrd.data.synthetic import SynthConfig, generate_unless_present
from vsrd.evaluation import evaluate_frames

DATA = {
    "exact": SynthConfig(progress=False),
    "noisy": SynthConfig(progress=False, pose_noise_translation=0.05, pose_noise_rotation=0.2,
                         mask_morphology_px=2, mask_blur_px=1.0),
}
"""The bench sequences: the default synthetic scene, exact and with pose + mask noise."""


OLD_SOURCE_RULE = {"source_min_mask_area": 128, "source_min_box_side": 16.0}
"""The source-view rule before the released code's: every view filtered with the target limits."""


def label_one(sequence, target: Target, out: Path, config: AutolabelConfig) -> dict:
    """Label one target as ``run.label_target`` does; the record's ``wall`` is the whole time:
    loading, optimisation, scoring and writing."""
    started = time.perf_counter()
    result = optimise_and_score(sequence, target, config)
    result.record["wall"] = time.perf_counter() - started
    write_target(out, target, result.boxes, result.labels, result.record)
    return result.record


def evaluate(sequence, ground_truth, true_poses, out: Path, frames: list[int]) -> dict:
    """AP40 (Easy, Hard) at 0.5 for BEV and 3D, static and all cars."""
    gt, moving, pred = [], [], []
    for frame in frames:
        labels, flags, _ = frame_ground_truth(sequence, ground_truth, frame,
                                              true_poses.get(frame))
        gt.append(labels)
        moving.append(flags)
        path = label_path(out, sequence.name, frame)
        pred.append(read_kitti_labels(path) if path.is_file() else [])
    table = {}
    for objects in ("static", "all"):
        ap = evaluate_frames(gt, pred, gt_moving=moving, objects=objects).ap["AP40"]
        table[objects] = {metric: (ap[metric]["0.5"]["easy"], ap[metric]["0.5"]["hard"])
                          for metric in ("bev", "3d")}
    return table


def run_preset(name, sequence, targets, out, config) -> dict:
    records = []
    for target in targets:
        path = target_record_path(out, sequence.name, target.target_frame)
        if path.is_file():
            records.append(json.loads(path.read_text()))
            continue
        record = label_one(sequence, target, out, config)
        print(f"  {name}: target {target.target_frame} ({len(target.instance_ids)} cars) "
              f"{record['wall']:.1f} s, {record['steps']} steps", flush=True)
        records.append(record)
    steps = sum(r["steps"] for r in records)
    return {
        "targets": [t.target_frame for t in targets],
        "steps_per_target": steps / len(records),
        "seconds_per_step": sum(r["seconds"] for r in records) / steps,
        "seconds_per_target": float(np.mean([r["wall"] for r in records])),
        "loading_per_target": float(np.mean([r["wall"] - r["seconds"] for r in records])),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--work", type=Path, default=Path("/tmp/vsrd-speed"))
    parser.add_argument("--data", nargs="+", default=list(DATA), choices=list(DATA))
    parser.add_argument("--fast-targets", type=int, default=None, help="default: all")
    parser.add_argument("--paper-targets", type=int, default=1, help="0: no paper row")
    parser.add_argument("--source-rules", nargs="+", default=["new"], choices=["new", "old"],
                        help="fast rows with the released source-view rule (new: 1 px) and/or "
                             "the old one (every view filtered with the 128 px / 16 px limits)")
    parser.add_argument("--paper-steps", type=int, default=30)
    parser.add_argument("--threads", type=int, default=1, help="torch intra-op threads")
    parser.add_argument("--no-reference", action="store_true",
                        help="skip the paper-projection row (paper preset, projection loss only, "
                             "all 3000 steps, on the fast targets)")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    fast_config = fast_preset()
    paper_config = paper_preset().with_steps(args.paper_steps)
    reference_config = dataclasses.replace(
        paper_preset(), losses=dataclasses.replace(paper_preset().losses, use_silhouette=False))
    report = {"date": time.strftime("%a %b %d %H:%M:%S UTC %Y", time.gmtime()),
              "machine": "2-core CPU sandbox, no GPU", "threads": args.threads, "data": {}}
    for data in args.data:
        synth = DATA[data]
        root = args.work / data
        generate_unless_present(root, synth)
        sequence = read_kitti360(root, synth.sequence_name)
        ground_truth = read_kitti360_ground_truth(root, synth.sequence_name)  # evaluation only
        true_poses = read_true_poses(root, synth.sequence_name)  # evaluation only
        targets, _ = plan_targets(sequence, fast_config)
        pick = lambda count: [targets[i] for i in spread_evenly(  # noqa: E731
            list(range(len(targets))), min(count, len(targets)))]
        fast_targets = pick(args.fast_targets or len(targets))
        paper_targets = pick(args.paper_targets) if args.paper_targets else []
        print(f"{data}: {len(targets)} targets; fast on {len(fast_targets)}, paper "
              f"({args.paper_steps} steps) on {[t.target_frame for t in paper_targets]}")
        entry = {}
        runs = [("paper", paper_config, paper_targets)] if paper_targets else []
        for rule in args.source_rules:
            config = fast_config if rule == "new" else dataclasses.replace(
                fast_config, targets=dataclasses.replace(fast_config.targets, **OLD_SOURCE_RULE))
            runs.append(("fast" if rule == "new" else "fast-old-source-rule", config, fast_targets))
        if not args.no_reference:
            runs.append(("paper-projection", reference_config, fast_targets))
        for name, config, chosen in runs:
            out = args.work / f"{data}-{name}-{config.optim.steps}"
            result = run_preset(name, sequence, chosen, out, config)
            frames = sorted(f for t in chosen for f in t.group_frames)
            result["ap"] = evaluate(ground_truth_masks(sequence, root), ground_truth, true_poses, out, frames)
            if name != "paper" and paper_targets and len(chosen) > len(paper_targets):
                paper_frames = sorted(f for t in paper_targets for f in t.group_frames)
                result["ap_on_paper_frames"] = evaluate(ground_truth_masks(sequence, root), ground_truth, true_poses, out,
                                                        paper_frames)
            entry[name] = result
        if "paper" in entry and "fast" in entry:
            paper = entry["paper"]
            paper["seconds_per_target_at_3000"] = (
                paper["loading_per_target"] + paper["seconds_per_step"] * 3000)
            entry["ratio_per_target"] = (paper["seconds_per_target_at_3000"]
                                         / entry["fast"]["seconds_per_target"])
            entry["ratio_per_step"] = paper["seconds_per_step"] / entry["fast"]["seconds_per_step"]
        report["data"][data] = entry
    (args.work / "report.json").write_text(json.dumps(report, indent=1))
    print_report(report, args.paper_steps)


def print_report(report: dict, paper_steps: int) -> None:
    cell = lambda pair: "/".join("-" if v is None else f"{v:.1f}" for v in pair)  # noqa: E731
    print(f"\n{report['machine']}, {report['threads']} torch thread(s), {report['date']}\n")
    print("| data | preset | targets | steps/target | s/step | s/target | "
          "static BEV@0.5 E/H | static 3D@0.5 E/H | all BEV@0.5 E/H | all 3D@0.5 E/H |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for data, entry in report["data"].items():
        for name in ("paper", "fast", "fast-old-source-rule", "paper-projection"):
            if name not in entry:
                continue
            r = entry[name]
            seconds = f"{r['seconds_per_target']:.1f}"
            if name == "paper":
                seconds += f" ({paper_steps} steps); {r['seconds_per_target_at_3000']:.0f} at 3000"
            tables = [("ap", "")] + ([("ap_on_paper_frames", " (paper's frames)")]
                                     if "ap_on_paper_frames" in r else [])
            for key, label in tables:
                ap = r[key]
                print(f"| {data} | {name}{label} | {len(r['targets'])} | "
                      f"{r['steps_per_target']:.0f} | {r['seconds_per_step']:.3f} | {seconds} | "
                      f"{cell(ap['static']['bev'])} | {cell(ap['static']['3d'])} | "
                      f"{cell(ap['all']['bev'])} | {cell(ap['all']['3d'])} |")
        if "ratio_per_step" in entry:
            print(f"| {data} | paper / fast | | | {entry['ratio_per_step']:.1f}x | "
                  f"{entry['ratio_per_target']:.0f}x | | | | |")


if __name__ == "__main__":
    main()

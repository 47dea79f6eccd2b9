"""Benchmark of the ``paper`` auto-labeling preset on a synthetic sequence, with its ablations.

Usage (resumable: finished targets are skipped on rerun)::

    python bench/autolabel_paper.py --work /tmp/vsrd-bench [--targets 4] [--steps 3000] \
        [--variants projection silhouette paper]

1. Generates the default ``vsrd synth`` sequence (static and moving cars, exact masks and poses)
   under ``WORK/synth`` unless it is there already.
2. Finds the targets with the ``paper`` preset and keeps ``--targets`` of them spread evenly over
   the sequence (the preset is slow on CPU; the subset is stated in the results).
3. Labels those targets with each variant (configuration changes only):
   ``projection`` (projection loss only), ``silhouette`` (+ silhouette loss, no RDF),
   ``paper`` (+ RDF and eikonal after the warm-up: the full preset).
4. Evaluates each variant's labels of the targets' group frames against the ground truth with
   ``vsrd.evaluation`` (AP R40, Easy / Hard; all / static / moving cars; frame mean confidence
   >= 0 and >= 0.8) and prints a markdown table plus timing (seconds per step and per target).
   Ground truth is read here only to evaluate.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import platform
import time
from pathlib import Path

import numpy as np
import torch

from vsrd.autolabel.config import AutolabelConfig, paper_preset
from vsrd.autolabel.run import label_path, label_target, plan_targets, target_record_path
from vsrd.autolabel.targets import spread_evenly
from vsrd.data.export_gt import frame_ground_truth, ground_truth_masks
from vsrd.data.kitti360 import read_kitti360, read_kitti360_ground_truth
from vsrd.data.kitti_labels import read_kitti_labels
from vsrd.data.synthetic import SynthConfig, generate_unless_present
from vsrd.evaluation import evaluate_frames

VARIANTS = {
    "projection": dict(use_silhouette=False, use_residual=False),
    "silhouette": dict(use_silhouette=True, use_residual=False),
    "paper": dict(use_silhouette=True, use_residual=True),
}
"""Ablation rows: the loss switches of each variant (everything else is the paper preset)."""


def variant_config(name: str, steps: int | None) -> AutolabelConfig:
    config = paper_preset()
    config = dataclasses.replace(config, losses=dataclasses.replace(config.losses, **VARIANTS[name]))
    return config.with_steps(steps) if steps is not None else config


def evaluate_variant(sequence, ground_truth, out: Path, frames: list[int]) -> dict[str, dict]:
    """AP tables of one variant's labels on ``frames``: keyed by subset name."""
    gt, moving, pred = [], [], []
    for frame in frames:
        labels, flags, _ = frame_ground_truth(sequence, ground_truth, frame)
        gt.append(labels)
        moving.append(flags)
        path = label_path(out, sequence.name, frame)
        pred.append(read_kitti_labels(path) if path.is_file() else [])
    results = {}
    for objects in ("all", "static", "moving"):
        for threshold in (None, 0.8):
            result = evaluate_frames(gt, pred, gt_moving=moving, objects=objects,
                                     min_frame_confidence=threshold)
            results[f"{objects}@conf>={threshold or 0.0}"] = {
                "ap": result.ap["AP40"], "frames": result.frames, "gt": result.gt,
                "predictions": result.predictions,
            }
    return results


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--work", type=Path, default=Path("/tmp/vsrd-bench-autolabel"))
    parser.add_argument("--targets", type=int, default=4, help="targets labeled (spread evenly)")
    parser.add_argument("--target-frames", type=int, nargs="+", default=None,
                        help="label these target frames instead of --targets spread evenly")
    parser.add_argument("--steps", type=int, default=None, help="override the preset's 3000 steps")
    parser.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=list(VARIANTS))
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--threads", type=int, default=None, help="torch intra-op threads")
    args = parser.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    root = args.work / "synth"
    synth = SynthConfig(progress=False)
    generate_unless_present(root, synth)
    sequence = read_kitti360(root, synth.sequence_name)
    ground_truth = read_kitti360_ground_truth(root, synth.sequence_name)  # evaluation only
    all_targets, skipped = plan_targets(sequence, paper_preset())
    if args.target_frames:
        chosen = [t for t in all_targets if t.target_frame in set(args.target_frames)]
    else:
        chosen = [all_targets[i] for i in spread_evenly(list(range(len(all_targets))),
                                                        min(args.targets, len(all_targets)))]
    print(f"{len(all_targets)} targets ({len(skipped)} groups skipped); labeling frames "
          f"{[t.target_frame for t in chosen]} with {[len(t.instance_ids) for t in chosen]} cars")
    frames = sorted(f for t in chosen for f in t.group_frames)
    report = {"machine": platform.processor() or platform.machine(), "date": time.ctime(),
              "targets": [t.target_frame for t in chosen], "frames": frames, "variants": {}}
    for name in args.variants:
        config = variant_config(name, args.steps)
        out = args.work / f"{name}-{config.optim.steps}"
        for target in chosen:
            if target_record_path(out, sequence.name, target.target_frame).is_file():
                continue
            started = time.perf_counter()
            record = label_target(sequence, target, out, config, args.device)
            print(f"{name}: target {target.target_frame} ({len(target.instance_ids)} cars) "
                  f"{time.perf_counter() - started:.0f} s, final loss "
                  f"{record['loss_history'][-1]['total']:.4f}", flush=True)
        records = [json.loads(target_record_path(out, sequence.name, t.target_frame).read_text())
                   for t in chosen]
        seconds = [r["seconds"] for r in records]
        report["variants"][f"{name}-{config.optim.steps}"] = {
            "steps": config.optim.steps,
            "seconds_per_target": float(np.mean(seconds)),
            "seconds_per_step": float(np.sum(seconds) / sum(r["steps"] for r in records)),
            "mean_confidence": float(np.mean([b["confidence"] for r in records for b in r["boxes"]])),
            "evaluation": evaluate_variant(ground_truth_masks(sequence, root), ground_truth, out, frames),
        }
    steps = args.steps or paper_preset().optim.steps
    subset = "-".join(str(t.target_frame) for t in chosen) if args.target_frames else len(chosen)
    (args.work / f"report-{'-'.join(args.variants)}-{steps}-{subset}.json").write_text(
        json.dumps(report, indent=1))
    print_table(report)


def print_table(report: dict) -> None:
    print("\n| variant | subset | frames | GT | BEV@0.5 E/H | 3D@0.5 E/H | BEV@0.3 E/H | 3D@0.3 E/H |")
    print("|---|---|---|---|---|---|---|---|")
    cell = lambda v: "-" if v is None else f"{v:.1f}"  # noqa: E731
    for name, variant in report["variants"].items():
        for subset, result in variant["evaluation"].items():
            ap = result["ap"]
            values = [
                f"{cell(ap[m][o]['easy'])}/{cell(ap[m][o]['hard'])}"
                for o in ("0.5", "0.3") for m in ("bev", "3d")
            ]
            values = [values[0], values[1], values[2], values[3]]
            print(f"| {name} | {subset} | {result['frames']} | {result['gt']} | " + " | ".join(values) + " |")
    print("\n| variant | steps | s/step | s/target | mean confidence |")
    print("|---|---|---|---|---|")
    for name, variant in report["variants"].items():
        print(f"| {name} | {variant['steps']} | {variant['seconds_per_step']:.3f} | "
              f"{variant['seconds_per_target']:.0f} | {variant['mean_confidence']:.3f} |")


if __name__ == "__main__":
    main()

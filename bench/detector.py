"""Detector benchmark: one detector and budget trained on (a) pseudo labels with confidence
weighting, (b) pseudo labels without it, (c) ground truth; AP on held-out synthetic sequences.

    python bench/detector.py --work /tmp/vsrd_bench_detector            # everything, CPU sized
    python bench/detector.py --pseudo-labels DIR                        # pseudo labels given
    python bench/detector.py --autolabel-preset quick --autolabel-steps 200

Steps (each skipped when its output already exists in --work, so a rerun resumes):
1. synthetic KITTI-360-like sequences (``vsrd.data.synthetic``), half resolution, several seeds;
   ``--train-seeds`` for training, ``--test-seeds`` held out;
2. ground truth of every sequence exported as KITTI labels (``vsrd.data.export_gt``);
3. pseudo labels of the training sequences: ``--pseudo-labels DIR`` (laid out
   ``DIR/<sequence>/<frame>.txt``, e.g. ``vsrd autolabel``'s ``OUT/labels``); or
   ``--simulate-pseudo-labels``: ground truth corrupted with a known per-object error level and
   confidence = 1 - that level (moving cars corrupted most), a controlled stand-in that tests the
   confidence weighting, NOT auto-labels; else produced here with ``vsrd.autolabel``
   (``--autolabel-preset``; never reads 3D ground truth; hours per sequence on CPU);
4. three trainings with the same network, steps and seed; detection on the test sequences;
5. ``vsrd.evaluation`` AP40 (BEV and 3D, IoU 0.3 and 0.5, Easy and Hard) -> results.json and a
   markdown table on stdout.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import os
import platform
import shutil
import subprocess
import time
from pathlib import Path

import numpy as np
import torch

from vsrd.data.export_gt import MOVING_FILE, export_ground_truth
from vsrd.data.kitti360 import read_kitti360, sequence_name
from vsrd.data.kitti_labels import kitti_object_from_box, read_kitti_labels, write_kitti_labels
from vsrd.data.synthetic import SynthConfig, generate_sequence
from vsrd.detector.checkpoint import load_detector
from vsrd.detector.config import DetectorConfig, InputConfig, ModelConfig, TrainConfig
from vsrd.detector.infer import detect_sequence, write_detections
from vsrd.detector.train import train_detector
from vsrd.evaluation import evaluate_directories

log = logging.getLogger("bench.detector")

RUNS: dict[str, tuple[str, bool]] = {
    "pseudo_weighted": ("pseudo", True),
    "pseudo_unweighted": ("pseudo", False),
    "ground_truth": ("gt", False),
}
"""Run name -> (label source, confidence weighting)."""


def parse_arguments() -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--work", type=Path, default=Path("/tmp/vsrd_bench_detector"))
    parser.add_argument("--train-seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--test-seeds", type=int, nargs="+", default=[10])
    parser.add_argument("--frames", type=int, default=40, help="frames per synthetic sequence")
    parser.add_argument("--pseudo-labels", type=Path, default=None)
    parser.add_argument("--simulate-pseudo-labels", action="store_true")
    parser.add_argument("--autolabel-preset", default="quick")
    parser.add_argument("--autolabel-steps", type=int, default=None)
    parser.add_argument("--autolabel-device", default="cpu")
    parser.add_argument("--steps", type=int, default=1500)
    parser.add_argument("--batch-size", type=int, default=8)
    parser.add_argument("--learning-rate", type=float, default=2e-3)
    parser.add_argument("--image-scale", type=float, default=1.0,
                        help="resize of the (already half-resolution) synthetic images")
    parser.add_argument("--backbone", choices=["tiny", "small", "base"], default="small")
    parser.add_argument("--workers", type=int, default=1)
    parser.add_argument("--threads", type=int, default=1,
                        help="torch intra-op threads (more than 1 is much slower on a loaded machine)")
    parser.add_argument("--runs", nargs="+", default=list(RUNS), choices=list(RUNS))
    parser.add_argument("--seed", type=int, default=0)
    return parser.parse_args()


def make_sequences(root: Path, seeds: list[int], frames: int) -> list[str]:
    names = []
    for seed in seeds:
        name = sequence_name(seed)
        if not (root / "data_3d_bboxes" / "train" / f"{name}.xml").is_file():
            started = time.perf_counter()
            generate_sequence(root, SynthConfig(seed=seed, sequence_number=seed, frames=frames,
                                                half_resolution=True, progress=False))
            log.info("synthesised %s in %.0f s", name, time.perf_counter() - started)
        names.append(name)
    return names


def export_labels(root: Path, names: list[str], out: Path) -> None:
    for name in names:
        if not (out / name).is_dir():
            export_ground_truth(root, name, out)


def autolabel(root: Path, names: list[str], out: Path, args: argparse.Namespace) -> Path:
    from vsrd.autolabel.config import preset
    from vsrd.autolabel.run import label_sequence

    config = preset(args.autolabel_preset)
    if args.autolabel_steps is not None:
        config = config.with_steps(args.autolabel_steps)
    for name in names:
        started = time.perf_counter()
        summary = label_sequence(read_kitti360(root, name), out, config, device=args.autolabel_device,
                                 progress=True)
        log.info("autolabel %s: %d targets in %.0f s", name, summary.labeled, time.perf_counter() - started)
    return out / "labels"


def simulate_pseudo_labels(gt: Path, names: list[str], out: Path, seed: int) -> Path:
    """Corrupted ground truth with confidences that say how corrupted each box is.

    Per object an error level ``e ~ U(0, 1)`` (``e ~ U(0.7, 1)`` for moving cars, whose
    auto-labels are the unreliable ones in the paper): centre noise ``N(0, (2 e)^2)`` m per axis
    in x-z (depth error doubled), yaw noise ``N(0, (e pi / 2)^2)``, size scaled by
    ``1 + N(0, (0.15 e)^2)``; confidence ``1 - e``. 2D boxes are kept (masks are exact).
    """
    rng = np.random.default_rng(seed)
    for name in names:
        moving_flags = json.loads((gt / name / MOVING_FILE).read_text())
        for path in sorted((gt / name).glob("*.txt")):
            flags = moving_flags.get(path.stem, [])
            objects = []
            for index, obj in enumerate(read_kitti_labels(path)):
                moving = bool(flags[index]) if index < len(flags) else False
                error = rng.uniform(0.7, 1.0) if moving else rng.uniform(0.0, 1.0)
                centre = np.array(obj.centre) + rng.normal(0, 2 * error, 3) * np.array([1.0, 0.0, 2.0])
                size = np.array(obj.size_lhw) * (1 + rng.normal(0, 0.15 * error, 3))
                yaw = obj.rotation_y + rng.normal(0, error * np.pi / 2)
                if centre[2] < 1.0:
                    continue
                objects.append(kitti_object_from_box(centre, size, yaw, obj.box2d, score=1 - error))
            write_kitti_labels(out / name / path.name, objects)
    return out


def evaluate(gt: Path, predictions: Path) -> dict[str, float]:
    """AP40 of BEV and 3D at IoU 0.5 and 0.3, Easy and Hard, percent."""
    result = evaluate_directories(gt, predictions)["Car"]["AP40"]
    return {
        f"{metric}@{overlap} {difficulty}": result[metric][overlap][difficulty]
        for metric in ("bev", "3d") for overlap in ("0.3", "0.5") for difficulty in ("easy", "hard")
    }


def main() -> None:
    args = parse_arguments()
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    torch.set_num_threads(args.threads)
    work = args.work
    data = work / "data"
    train_names = make_sequences(data, args.train_seeds, args.frames)
    test_names = make_sequences(data, args.test_seeds, args.frames)
    gt = work / "gt"
    export_labels(data, train_names + test_names, gt)
    test_gt = work / "gt_test"
    for name in test_names:
        if not (test_gt / name).is_dir():
            shutil.copytree(gt / name, test_gt / name)

    pseudo = args.pseudo_labels
    if pseudo is None and args.simulate_pseudo_labels:
        pseudo = simulate_pseudo_labels(gt, train_names, work / "simulated_pseudo", args.seed)
    elif pseudo is None and any(RUNS[run][0] == "pseudo" for run in args.runs):
        pseudo = autolabel(data, train_names, work / "autolabel", args)

    backbone = {"tiny": ModelConfig.tiny(), "small": ModelConfig.small(), "base": ModelConfig()}
    config = DetectorConfig(model=backbone[args.backbone], input=InputConfig(image_scale=args.image_scale))
    train = TrainConfig(steps=args.steps, batch_size=args.batch_size, learning_rate=args.learning_rate,
                        warmup_steps=min(200, args.steps // 10), workers=args.workers, seed=args.seed,
                        log_every=50, checkpoint_every=500)
    train_sequences = [read_kitti360(data, name) for name in train_names]
    test_sequences = [read_kitti360(data, name) for name in test_names]

    results: dict[str, dict] = {}
    for run in args.runs:
        source, weighting = RUNS[run]
        labels = pseudo if source == "pseudo" else gt
        out = work / "runs" / run
        started = time.perf_counter()
        checkpoint = train_detector(train_sequences, labels, out, config,
                                    dataclasses.replace(train, confidence_weighting=weighting))
        train_seconds = time.perf_counter() - started
        model, loaded = load_detector(checkpoint)
        predictions = out / "predictions"
        for sequence in test_sequences:
            write_detections(predictions, sequence.name, detect_sequence(model, loaded, sequence, batch_size=8))
        results[run] = {"labels": str(labels), "confidence_weighting": weighting,
                        "train_seconds": round(train_seconds), "ap": evaluate(test_gt, predictions)}
        log.info("%s: %s", run, results[run])

    summary = {
        "date": subprocess.run(["date", "-u"], capture_output=True, text=True).stdout.strip(),
        "machine": f"{platform.node()} {os.cpu_count()} CPUs, GPU: {torch.cuda.is_available()}",
        "load_average": os.getloadavg(),
        "arguments": {k: str(v) for k, v in vars(args).items()},
        "results": results,
    }
    (work / "results.json").write_text(json.dumps(summary, indent=2))
    columns = list(next(iter(results.values()))["ap"]) if results else []
    print("| run | " + " | ".join(columns) + " | train s |")
    print("|---" * (len(columns) + 2) + "|")
    for run, result in results.items():
        values = " | ".join("-" if v is None else f"{v:.1f}" for v in result["ap"].values())
        print(f"| {run} | {values} | {result['train_seconds']} |")


if __name__ == "__main__":
    main()

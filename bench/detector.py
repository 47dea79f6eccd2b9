"""Detector benchmark: does a detector trained on vsrd's pseudo labels approach one trained on
ground truth?

    python bench/detector.py                     # the issue's protocol (hours on a 2-core CPU)
    python bench/detector.py --work W --frames 40 --seeds 0 --autolabel-max-targets 6   # reduced
    python bench/detector.py --work W --frames 100 --test-frames 40   # section 6 of bench/detector.md

Defaults are the protocol of issue 14: 6 training sequences of ``vsrd synth`` (seeds 0-5, 100
frames each = 600 frames, half resolution, 10-20 parked and 1-3 moving cars), 2 held-out test
sequences (seeds 10, 11), three training seeds per row, the CPU recipe (``vsrd train --recipe
cpu``; ``--image-scale 0.5`` because the synthetic images are already half resolution, giving
the recipe's 352x96 input). Rows:

- ``pseudo_weighted`` (a): ``vsrd autolabel`` labels (``--autolabel-preset``, default ``fast``),
  each instance's regression loss x its confidence;
- ``pseudo_unweighted`` (b): the same labels, ``--no-confidence-weighting``;
- ``ground_truth`` (c): ``vsrd export-gt`` labels of every training frame;
- ``semi_supervised`` (d): (a)'s checkpoint of the same seed fine-tuned on 10 % of the
  ground-truth frames (``--finetune-steps``).

Every row uses the same label filter (``vsrd.detector.label_filter``; ``--unfiltered`` for the
old rule). Reported: AP40 BEV and 3D at IoU 0.3 and 0.5, Easy and Hard, on the test sequences
(mean and spread over seeds), the pseudo labels' own AP on the training frames they label and
the share of training frames that have labels (``label_quality.json``). Sequences are rebuilt
byte for byte from their seed and frame count, so ``--test-frames 40`` gives the test set of
section 5 beside 100-frame training sequences.

Each step is skipped when its output exists in ``--work`` (a rerun resumes; a row's result is
``runs/<row>/seed<k>/result.json``), so rows can run in separate processes (``--runs``) and
``--table`` collects whatever results exist into ``results.json`` and a markdown table.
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

from vsrd.data.kitti360_layout import boxes_xml_path
from vsrd.data.export_gt import export_ground_truth
from vsrd.data.kitti360 import read_kitti360, sequence_name
from vsrd.data.kitti_labels import read_kitti_labels, write_kitti_labels
from vsrd.data.synthetic import SynthConfig, generate_sequence
from vsrd.detector.checkpoint import load_detector
from vsrd.detector.config import DetectorConfig, InputConfig, ModelConfig, TargetConfig
from vsrd.detector.infer import detect_sequence, write_detections
from vsrd.detector.recipes import recipe
from vsrd.detector.train import train_detector
from vsrd.evaluation import evaluate_directories

log = logging.getLogger("bench.detector")

ROWS: dict[str, str] = {
    "pseudo_weighted": "(a) pseudo labels, confidence-weighted",
    "pseudo_unweighted": "(b) pseudo labels, unweighted",
    "ground_truth": "(c) ground truth",
    "semi_supervised": "(d) (a) fine-tuned on 10 % ground truth",
}
METRICS: tuple[str, ...] = tuple(
    f"{metric}@{overlap} {difficulty}"
    for metric in ("bev", "3d") for overlap in ("0.3", "0.5") for difficulty in ("easy", "hard")
)
PARKED = (16, 12, 20, 14, 18, 10)
MOVING = (2, 3, 1, 2, 3, 2)
"""Parked and moving cars of training sequence i (cycled): varied scenes."""


def parse_arguments(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--work", type=Path, default=Path("/tmp/vsrd_bench_detector"))
    parser.add_argument("--train-seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4, 5])
    parser.add_argument("--test-seeds", type=int, nargs="+", default=[10, 11])
    parser.add_argument("--frames", type=int, default=100, help="frames per synthetic training sequence")
    parser.add_argument("--test-frames", type=int, default=None,
                        help="frames per test sequence (default: --frames); sequences are generated from their "
                             "seed deterministically, so --test-frames 40 rebuilds the 40-frame test set of section 5")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2], help="training seeds per row")
    parser.add_argument("--runs", nargs="+", default=list(ROWS), choices=list(ROWS))
    parser.add_argument("--pseudo-labels", type=Path, default=None,
                        help="use these labels (DIR/<sequence>/<frame>.txt) instead of running autolabel")
    parser.add_argument("--autolabel-preset", default="fast")
    parser.add_argument("--autolabel-max-targets", type=int, default=None,
                        help="label at most this many targets per sequence, spread over it")
    parser.add_argument("--recipe", default="cpu", choices=["cpu", "gpu"])
    parser.add_argument("--steps", type=int, default=None, help="default: the recipe's")
    parser.add_argument("--finetune-steps", type=int, default=None, help="row (d); default: steps / 4")
    parser.add_argument("--batch-size", type=int, default=None)
    parser.add_argument("--learning-rate", type=float, default=None)
    parser.add_argument("--warmup-steps", type=int, default=None)
    parser.add_argument("--batch-norm", choices=["frozen", "trained"], default=None,
                        help="BatchNorm of the pretrained backbone (default: the recipe's)")
    parser.add_argument("--image-scale", type=float, default=0.5,
                        help="resize of the half-resolution synthetic images (0.5: the CPU recipe's 352x96)")
    parser.add_argument("--backbone", choices=["efficientnet_lite0", "resnet_small"], default="efficientnet_lite0")
    parser.add_argument("--no-pretrained", action="store_true", help="EfficientNet from scratch")
    parser.add_argument("--unfiltered", action="store_true", help="train on every labelled car (the old rule)")
    parser.add_argument("--centre-in-image", action="store_true",
                        help="cars whose 3D centre projects outside the image are not targets (default: they are, clamped)")
    parser.add_argument("--ignore-unlabelled-masks", action="store_true",
                        help="instance masks no label matches are ignore regions (TargetConfig.ignore_unlabelled_masks)")
    parser.add_argument("--weight-normalisation", choices=["positives", "weights"], default=None,
                        help="divisor of the confidence-weighted regression loss (default: the paper's M)")
    parser.add_argument("--tag", default="", help="suffix of the run folders (variants of a row)")
    parser.add_argument("--threads", type=int, default=1, help="torch intra-op threads")
    parser.add_argument("--table", action="store_true", help="only collect existing results")
    return parser.parse_args(argv)


def frames_per_test_sequence(args: argparse.Namespace) -> int:
    """Frames per test sequence: ``--test-frames``, else ``--frames``."""
    return args.test_frames if args.test_frames is not None else args.frames


def make_sequences(root: Path, seeds: list[int], frames: int, varied: bool) -> list[str]:
    """Synthetic sequences (half resolution), numbered by their seed; skipped when present."""
    names = []
    for index, seed in enumerate(seeds):
        name = sequence_name(seed)
        if not boxes_xml_path(root, name).is_file():
            cars = {"parked_cars": PARKED[index % 6], "moving_cars": MOVING[index % 6]} if varied else {}
            generate_sequence(root, SynthConfig(seed=seed, sequence_number=seed, frames=frames,
                                                half_resolution=True, progress=False, **cars))
        names.append(name)
    return names


def export_labels(root: Path, names: list[str], out: Path) -> None:
    for name in names:
        if not (out / name).is_dir():
            export_ground_truth(root, name, out)


def autolabel(root: Path, names: list[str], out: Path, args: argparse.Namespace) -> Path:
    """``vsrd autolabel`` of each training sequence (finished targets are skipped on rerun)."""
    from vsrd.autolabel.config import preset
    from vsrd.autolabel.run import label_sequence

    config = preset(args.autolabel_preset)
    for name in names:
        started = time.perf_counter()
        summary = label_sequence(read_kitti360(root, name), out, config, max_targets=args.autolabel_max_targets,
                                 spread=args.autolabel_max_targets is not None, progress=False)
        log.info("autolabel %s: %d targets in %.0f s", name, summary.labeled, time.perf_counter() - started)
    return out / "labels"


def evaluate(gt: Path, predictions: Path) -> dict[str, float]:
    """AP40 (percent) of :data:`METRICS`."""
    result = evaluate_directories(gt, predictions)["Car"]["AP40"]
    return {key: result[key.split("@")[0]][key.split("@")[1].split()[0]][key.split()[1]] for key in METRICS}


def scored_copy(labels: Path, out: Path) -> None:
    """Copy a label file, giving a label without a score column (15 columns, e.g. ground truth
    used as pseudo labels) the score 1: the confidence the detector trains it with
    (``vsrd.detector.dataset.read_frame_labels``); the evaluator needs a score per prediction."""
    objects = [obj if obj.score is not None else dataclasses.replace(obj, score=1.0)
               for obj in read_kitti_labels(labels)]
    write_kitti_labels(out, objects)


def label_quality(gt: Path, pseudo: Path, names: list[str], work: Path) -> dict[str, object]:
    """AP of the pseudo labels against ground truth on the frames they label, and the share of
    the training frames (ground-truth label files of ``names``) that have a pseudo-label file."""
    subset = work / "gt_labelled"
    scored = work / "pseudo_scored"
    shutil.rmtree(scored, ignore_errors=True)
    frames = 0
    for name in names:
        for path in sorted((pseudo / name).glob("*.txt")) if (pseudo / name).is_dir() else []:
            target = subset / name / path.name
            if not target.is_file():
                target.parent.mkdir(parents=True, exist_ok=True)
                shutil.copy(gt / name / path.name, target)
            scored_copy(path, scored / name / path.name)
            frames += 1
    training = sum(len(list((gt / name).glob("*.txt"))) for name in names)
    return {"frames": frames, "training_frames": training,
            "share_labelled": frames / training if training else 0.0,
            "ap": evaluate(subset, scored) if frames else {}}


def detector_setup(args: argparse.Namespace) -> tuple[DetectorConfig, object]:
    chosen = recipe(args.recipe)
    model = dataclasses.replace(chosen.detector.model, pretrained=not args.no_pretrained)
    if args.batch_norm is not None:
        model = dataclasses.replace(model, batch_norm=args.batch_norm)
    if args.backbone == "resnet_small":
        model = ModelConfig.small()
    targets = TargetConfig.unfiltered() if args.unfiltered else TargetConfig()
    if args.centre_in_image:
        targets = dataclasses.replace(targets, centre_in_image=True)
    if args.ignore_unlabelled_masks:
        targets = dataclasses.replace(targets, ignore_unlabelled_masks=True)
    loss = chosen.detector.loss
    if args.weight_normalisation is not None:
        loss = dataclasses.replace(loss, weight_normalisation=args.weight_normalisation)
    config = dataclasses.replace(chosen.detector, model=model, targets=targets, loss=loss,
                                 input=InputConfig(image_scale=args.image_scale))
    changes = {k: v for k, v in {"steps": args.steps, "batch_size": args.batch_size,
                                 "learning_rate": args.learning_rate,
                                 "warmup_steps": args.warmup_steps}.items() if v is not None}
    train = dataclasses.replace(chosen.train, progress=False, **changes)
    return config, train


def run_row(row: str, seed: int, labels: dict[str, Path], train_sequences, test_sequences,
            test_gt: Path, args: argparse.Namespace) -> dict:
    config, train = detector_setup(args)
    out = args.work / "runs" / f"{row}{args.tag}" / f"seed{seed}"
    result_path = out / "result.json"
    if result_path.is_file():
        return json.loads(result_path.read_text())
    init = None
    train = dataclasses.replace(train, seed=seed)
    if row == "pseudo_unweighted":
        train = dataclasses.replace(train, confidence_weighting=False)
    if row == "semi_supervised":
        init = args.work / "runs" / f"pseudo_weighted{args.tag}" / f"seed{seed}" / "last.pt"
        if not init.is_file():
            raise SystemExit(f"row semi_supervised needs {init}: run pseudo_weighted first")
        steps = args.finetune_steps or max(train.steps // 4, 1)
        train = dataclasses.replace(train, fraction=0.1, fraction_seed=seed, steps=steps,
                                    warmup_steps=min(train.warmup_steps, steps // 10))
    source = labels["gt"] if row in ("ground_truth", "semi_supervised") else labels["pseudo"]
    started = time.perf_counter()
    checkpoint = train_detector(train_sequences, source, out, config, train, init=init)
    seconds = time.perf_counter() - started
    model, loaded = load_detector(checkpoint)
    predictions = out / "predictions"
    for sequence in test_sequences:
        write_detections(predictions, sequence.name, detect_sequence(model, loaded, sequence, batch_size=8))
    with (out / "log.csv").open() as stream:
        rows = stream.read().splitlines()
    header, last = rows[0].split(","), rows[-1].split(",")
    final = dict(zip(header, last))
    result = {
        "row": row, "seed": seed, "labels": str(source), "train_seconds": round(seconds),
        "steps": train.steps, "images_per_second": float(final["images_per_second"]),
        "final_loss": {k: float(final[k]) for k in ("loss", "heatmap", "location", "depth")},
        "load_average": os.getloadavg(), "ap": evaluate(test_gt, predictions),
    }
    result_path.write_text(json.dumps(result, indent=2))
    return result


def summarise(values: list[float]) -> str:
    if not values:
        return "-"
    if len(values) == 1:
        return f"{values[0]:.1f}"
    return f"{np.mean(values):.1f} ± {np.std(values):.1f}"


def table(work: Path, tag: str) -> str:
    lines = ["| row | seeds | " + " | ".join(METRICS) + " | train s | img/s |",
             "|---" * (len(METRICS) + 4) + "|"]
    collected = {}
    for row, title in ROWS.items():
        results = [json.loads(p.read_text()) for p in sorted((work / "runs" / f"{row}{tag}").glob("seed*/result.json"))]
        if not results:
            continue
        collected[row] = results
        cells = [summarise([r["ap"][m] for r in results if r["ap"][m] is not None]) for m in METRICS]
        lines.append(f"| {title} | {len(results)} | " + " | ".join(cells)
                     + f" | {summarise([r['train_seconds'] for r in results])}"
                     + f" | {summarise([r['images_per_second'] for r in results])} |")
    summary = {
        "date": subprocess.run(["date", "-u"], capture_output=True, text=True).stdout.strip(),
        "machine": f"{platform.node()} {os.cpu_count()} CPUs, GPU: {torch.cuda.is_available()}",
        "load_average": os.getloadavg(), "results": collected,
    }
    quality = work / "label_quality.json"
    if quality.is_file():
        summary["label_quality"] = json.loads(quality.read_text())
    (work / f"results{tag}.json").write_text(json.dumps(summary, indent=2))
    return "\n".join(lines)


def main() -> None:
    args = parse_arguments()
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    torch.set_num_threads(args.threads)
    work = args.work
    if args.table:
        print(table(work, args.tag))
        return
    data = work / "data"
    train_names = make_sequences(data, args.train_seeds, args.frames, varied=True)
    test_names = make_sequences(data, args.test_seeds, frames_per_test_sequence(args), varied=False)
    gt = work / "gt"
    export_labels(data, train_names + test_names, gt)
    test_gt = work / "gt_test"
    for name in test_names:
        if not (test_gt / name).is_dir():
            shutil.copytree(gt / name, test_gt / name)
    labels = {"gt": gt, "pseudo": args.pseudo_labels}
    if any(row.startswith("pseudo") or row == "semi_supervised" for row in args.runs):
        if labels["pseudo"] is None:
            labels["pseudo"] = autolabel(data, train_names, work / "autolabel", args)
        quality = label_quality(gt, labels["pseudo"], train_names, work)
        (work / "label_quality.json").write_text(json.dumps(quality, indent=2))
        log.info("pseudo labels on %d training frames: %s", quality["frames"], quality["ap"])
    train_sequences = [read_kitti360(data, name) for name in train_names]
    test_sequences = [read_kitti360(data, name) for name in test_names]
    for seed in args.seeds:
        for row in args.runs:
            result = run_row(row, seed, labels, train_sequences, test_sequences, test_gt, args)
            log.info("%s seed %d: %s", row, seed, result["ap"])
    print(table(work, args.tag))


if __name__ == "__main__":
    main()

"""Moving cars: the motion model against the static-world model, on synthetic streets with
moving cars, in one run.

Usage (resumable: finished targets are skipped on rerun)::

    python bench/autolabel_moving.py --work /tmp/vsrd-moving [--data exact noisy] \
        [--targets 8] [--rows static motion ...] [--threads 1]

1. Generates the bench sequence unless it exists: ``vsrd synth --preset moving --seed 1``
   (:data:`MOVING_PRESET`: 7 moving cars of varied behaviour, 14 parked), exact and
   with pose noise (5 cm, 0.2 degrees per frame) + mask noise (+-2 px morphology, 1 px blur).
2. Labels ``--targets`` targets spread evenly over the sequence with each row's configuration
   (the ``fast`` preset with or without the motion model and its design choices).
3. Per row: per-box BEV IoU of every ground-truth car in every labeled frame (the best BEV IoU
   of any label in that frame; ground truth at that frame's time, by the true poses), median
   for moving and static cars; AP40 BEV and 3D at 0.5, Easy, counting only moving / only static
   ground truth (``vsrd evaluate --objects moving|static``); the static/moving decision against
   the ground truth's flags at the target frames; seconds per target (whole wall time).

Ground truth is read only to evaluate.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from pathlib import Path

import numpy as np
import torch

from vsrd.autolabel.config import AutolabelConfig, fast_preset
from vsrd.autolabel.run import label_path, label_target, plan_targets, target_record_path
from vsrd.autolabel.targets import spread_evenly
from vsrd.data.export_gt import frame_ground_truth, ground_truth_masks, read_true_poses
from vsrd.data.kitti360 import read_kitti360, read_kitti360_ground_truth
from vsrd.data.kitti_labels import KittiObject, read_kitti_labels
from vsrd.data.synthetic import SynthConfig, generate_unless_present
from vsrd.data.synthetic_config import MOVING_PRESET as SYNTH_MOVING_PRESET
from vsrd.evaluation import EvaluationConfig, evaluate_frames
from vsrd.iou import bev_iou

MOVING_PRESET = {"seed": 1, **SYNTH_MOVING_PRESET}
"""Generator options of the bench scene: ``vsrd synth --preset moving --seed 1`` (7 moving cars
of varied behaviour, 14 parked)."""

DATA = {
    "exact": SynthConfig(progress=False, **MOVING_PRESET),
    "noisy": SynthConfig(progress=False, pose_noise_translation=0.05, pose_noise_rotation=0.2,
                         mask_morphology_px=2, mask_blur_px=1.0, **MOVING_PRESET),
}


def _with_motion(**changes) -> AutolabelConfig:
    """``fast`` with its motion settings changed (before round 5: ``MotionConfig(**changes)``,
    the same but for ``moving_ground_clearance``, which ``fast`` sets since then)."""
    base = fast_preset()
    return dataclasses.replace(base, motion=dataclasses.replace(base.motion, **changes))


def _round5(**changes) -> AutolabelConfig:
    """``fast`` as before round 6 (the decision against the better static fit, every moving
    box turning) with its motion settings changed: the base of round 6's rows."""
    return _with_motion(**{"decision_static": "best", "grounded_decision_float": 0.0,
                           "turn_min_gain": 0.0, **changes})


def _wheel_contact(config: AutolabelConfig) -> AutolabelConfig:
    """The masks' bottoms are wheel contacts: 0.25 m ground clearance + under-body fill
    (``RobustConfig``, as the robust preset has them), for every box."""
    return dataclasses.replace(config, robust=dataclasses.replace(
        config.robust, ground_clearance=0.25, fill_under_body=True))


ROWS = {
    "static": lambda: dataclasses.replace(fast_preset(), motion=None),
    # `fast` of issue 11's filing day (2026-12-15): the static world with 512 rays of 16 + 16
    # samples (the speed round halved both since), for the "1.5x today's seconds"
    "static-issue-day-rays": lambda: dataclasses.replace(
        fast_preset(), motion=None,
        rays=dataclasses.replace(fast_preset().rays, rays_per_step=512),
        render=dataclasses.replace(fast_preset().render, coarse_samples=16, fine_samples=16)),
    "motion": lambda: _with_motion(),
    "motion-ground-contact-confidence": lambda: _with_motion(confidence="ground-contact"),
    "motion-free-static-paper-confidence": lambda: _with_motion(
        grounded_static=False, min_loss_gain=1.0, confidence="paper"),
    "static-wheel-contact": lambda: _wheel_contact(dataclasses.replace(fast_preset(), motion=None)),
    "motion-wheel-contact": lambda: _wheel_contact(_with_motion()),
    "motion-no-yaw-rate": lambda: _with_motion(use_yaw_rate=False),
    "motion-1-yaw": lambda: _with_motion(yaw_hypotheses=1),
    "motion-ratio-0.8": lambda: _with_motion(loss_ratio=0.8, min_loss_gain=0.0),
    "motion-yaw-rate-1.2": lambda: _with_motion(max_yaw_rate=1.2),
    "motion-grounded-start": lambda: _with_motion(grounded_static_start=1.1),
    "motion-wheel-contact-grounded-start": lambda: _wheel_contact(
        _with_motion(grounded_static_start=1.1)),
    "motion-wheel-contact-grounded-start-float-0.1": lambda: _wheel_contact(
        _with_motion(grounded_static_start=1.1, grounded_static_start_float=0.1)),
    "motion-static-when-cut": lambda: _with_motion(static_when_cut=True),
    "motion-saturated-yaw-rate-0.8": lambda: _with_motion(saturated_yaw_rate=0.8),
    "motion-no-saturated-yaw-rate": lambda: _with_motion(saturated_yaw_rate=0.0),
    "motion-ratio-0.7-gain-3": lambda: _with_motion(loss_ratio=0.7, min_loss_gain=3.0),
    "motion-wheel-contact-grounded-start-float-0.1-saturated-yaw-rate-0.8": lambda: _wheel_contact(
        _with_motion(grounded_static_start=1.1, grounded_static_start_float=0.1,
                     saturated_yaw_rate=0.8)),
    "motion-moving-wheel-contact-0.25": lambda: _with_motion(moving_ground_clearance=0.25),
    "motion-no-moving-wheel-contact": lambda: _with_motion(moving_ground_clearance=0.0),
    "motion-moving-wheel-contact-grounded-start-float-0.1": lambda: _with_motion(
        grounded_static_start=1.1, grounded_static_start_float=0.1),
    "motion-curvature-0.2": lambda: _round5(max_curvature=0.2),
    "motion-curvature-0.2-no-saturation": lambda: _round5(max_curvature=0.2,
                                                          saturated_yaw_rate=0.0),
    "motion-grounded-decision": lambda: _round5(decision_static="grounded"),
    "motion-grounded-decision-curvature-0.2": lambda: _round5(decision_static="grounded",
                                                              max_curvature=0.2),
    "motion-grounded-decision-no-yaw-rate": lambda: _round5(decision_static="grounded",
                                                            use_yaw_rate=False),
    "motion-grounded-decision-turn-gain-1": lambda: _round5(decision_static="grounded",
                                                            turn_min_gain=1.0),
    "motion-grounded-decision-float-0.25-turn-gain-1": lambda: _round5(
        decision_static="grounded", grounded_decision_float=0.25, turn_min_gain=1.0),
    "motion-round-5": lambda: _round5(),
}
"""The rows: ``static`` = the static-world model (``fast`` without motion); ``motion`` = the
default motion model (``MotionConfig()``, as ``fast`` runs it; since 2026-12-18 with
``saturated_yaw_rate=0.8``, so ``motion`` and ``motion-saturated-yaw-rate-0.8`` are the same and
``motion-no-saturated-yaw-rate`` is ``fast`` before); since round 5 (2026-12-18) ``fast`` also has
``moving_ground_clearance=0.25``, so ``motion`` and ``motion-moving-wheel-contact-0.25`` are the
same and ``motion-no-moving-wheel-contact`` is ``fast`` before round 5; since round 6
(2026-12-18) ``fast`` also has ``decision_static="grounded"``, ``grounded_decision_float=0.25``
and ``turn_min_gain=1.0``, so ``motion`` and ``motion-grounded-decision-float-0.25-turn-gain-1``
are the same and ``motion-round-5`` is ``fast`` before round 6 (round 6's ``motion-grounded-*``
and ``motion-curvature-*`` rows change the named settings of ``fast`` before round 6); the others change one design choice of it (rows of earlier
rounds ran without the moving clearance)."""


def box7(obj: KittiObject) -> np.ndarray:
    """(x, y, z, l, h, w, yaw) of a label, camera frame, y = box centre."""
    return np.array([*obj.centre, *obj.size_lhw, obj.rotation_y], dtype=np.float64)


def run_row(name, sequence, targets, out: Path, config: AutolabelConfig) -> list[dict]:
    records = []
    for target in targets:
        path = target_record_path(out, sequence.name, target.target_frame)
        if not path.is_file():
            started = time.perf_counter()
            record = label_target(sequence, target, out, config)
            record["wall"] = time.perf_counter() - started
            path.write_text(json.dumps(record, indent=1))
            print(f"  {name}: target {target.target_frame} ({len(target.instance_ids)} cars) "
                  f"{record['wall']:.1f} s, {record['steps']} steps", flush=True)
        records.append(json.loads(path.read_text()))
    return records


def evaluate_row(sequence, ground_truth, true_poses, out: Path, targets, records) -> dict:
    frames = sorted(f for t in targets for f in t.group_frames)
    gt, flags, pred = [], [], []
    ious = {True: [], False: []}
    for frame in frames:
        labels, moving, _ = frame_ground_truth(sequence, ground_truth, frame, true_poses.get(frame))
        path = label_path(out, sequence.name, frame)
        predicted = read_kitti_labels(path) if path.is_file() else []
        gt.append(labels)
        flags.append(moving)
        pred.append(predicted)
        boxes = np.array([box7(p) for p in predicted]).reshape(-1, 7)
        for obj, is_moving in zip(labels, moving):
            best = float(bev_iou(boxes, box7(obj)[None]).max()) if len(boxes) else 0.0
            ious[bool(is_moving)].append(best)
    table, devkit = {}, {}
    for objects in ("moving", "static"):
        for walk, into in (("uncapped", table), ("devkit", devkit)):
            ap = evaluate_frames(gt, pred, gt_moving=flags, objects=objects,
                                 config=EvaluationConfig(recall_thresholds=walk)).ap["AP40"]
            into[objects] = {metric: ap[metric]["0.5"]["easy"] for metric in ("bev", "3d")}
    decisions = {"moving_as_moving": 0, "moving": 0, "static_as_moving": 0, "static": 0}
    for target, record in zip(targets, records):
        truth = {box.instance_id: box.moving for box in ground_truth.in_camera(
            target.target_frame, true_poses.get(target.target_frame,
                                                sequence.frame(target.target_frame).cam_to_world))}
        for box in record["boxes"]:
            if box["instance_id"] not in truth:
                continue
            kind = "moving" if truth[box["instance_id"]] else "static"
            decisions[kind] += 1
            decisions[f"{kind}_as_moving"] += int(bool(box.get("moving", False)))
    return {
        "frames": len(frames),
        "moving_boxes": len(ious[True]), "static_boxes": len(ious[False]),
        "moving_median_bev_iou": float(np.median(ious[True])) if ious[True] else None,
        "static_median_bev_iou": float(np.median(ious[False])) if ious[False] else None,
        "moving_iou_above_0.5": float(np.mean(np.array(ious[True]) > 0.5)) if ious[True] else None,
        "ap_easy": table,
        "ap_easy_devkit": devkit,
        "decisions": decisions,
        "seconds_per_target": float(np.mean([r["wall"] for r in records])),
        "steps_per_target": float(np.mean([r["steps"] for r in records])),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--work", type=Path, default=Path("/tmp/vsrd-moving"))
    parser.add_argument("--data", nargs="+", default=list(DATA), choices=list(DATA))
    parser.add_argument("--rows", nargs="+", default=list(ROWS), choices=list(ROWS))
    parser.add_argument("--targets", type=int, default=8, help="targets spread evenly")
    parser.add_argument("--threads", type=int, default=1, help="torch intra-op threads")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    report = {"date": time.strftime("%a %b %d %H:%M:%S UTC %Y", time.gmtime()),
              "machine": "2-core CPU sandbox, no GPU", "threads": args.threads, "data": {}}
    for data in args.data:
        synth = DATA[data]
        root = args.work / data
        generate_unless_present(root, synth)
        sequence = read_kitti360(root, synth.sequence_name)
        ground_truth = read_kitti360_ground_truth(root, synth.sequence_name)  # evaluation only
        true_poses = read_true_poses(root, synth.sequence_name)  # evaluation only
        all_targets, _ = plan_targets(sequence, fast_preset())
        picked = spread_evenly(list(range(len(all_targets))), min(args.targets, len(all_targets)))
        targets = [all_targets[i] for i in picked]
        print(f"{data}: {len(all_targets)} targets; labeling {[t.target_frame for t in targets]}")
        entry = {}
        for name in args.rows:
            out = args.work / f"{data}-{name}"
            records = run_row(name, sequence, targets, out, ROWS[name]())
            entry[name] = evaluate_row(ground_truth_masks(sequence, root), ground_truth, true_poses, out, targets, records)
            print(f"  {name}: {json.dumps(entry[name])}", flush=True)
        report["data"][data] = entry
    (args.work / "report.json").write_text(json.dumps(report, indent=1))
    print_report(report)


def print_report(report: dict) -> None:
    fmt = lambda v: "-" if v is None else f"{v:.2f}"  # noqa: E731
    ap = lambda v: "n/a" if v is None else f"{v:.1f}"  # noqa: E731
    print(f"\n{report['machine']}, {report['threads']} torch thread(s), {report['date']}\n")
    print("| data | row | moving median BEV IoU (>0.5) | static median BEV IoU | "
          "moving AP BEV/3D@0.5 E | static AP BEV/3D@0.5 E | moving called moving | "
          "static called moving | s/target | steps |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for data, entry in report["data"].items():
        for name, r in entry.items():
            d = r["decisions"]
            print(f"| {data} | {name} | {fmt(r['moving_median_bev_iou'])} "
                  f"({fmt(r['moving_iou_above_0.5'])}, n={r['moving_boxes']}) | "
                  f"{fmt(r['static_median_bev_iou'])} (n={r['static_boxes']}) | "
                  f"{ap(r['ap_easy']['moving']['bev'])}/{ap(r['ap_easy']['moving']['3d'])} | "
                  f"{ap(r['ap_easy']['static']['bev'])}/{ap(r['ap_easy']['static']['3d'])} | "
                  f"{d['moving_as_moving']}/{d['moving']} | {d['static_as_moving']}/{d['static']} | "
                  f"{r['seconds_per_target']:.1f} | {r['steps_per_target']:.0f} |")


if __name__ == "__main__":
    main()

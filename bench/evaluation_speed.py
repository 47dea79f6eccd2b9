"""How long the KITTI evaluator takes on 1,000 frames with ~5 GT boxes and ~5 predictions each.

Runs the full protocol (3D, BEV, 2D x overlaps 0.7 / 0.5 / 0.3 x Easy / Moderate / Hard, AP40
and AP11) through :func:`vsrd.evaluation.evaluate_frames`, and once through the files
(:func:`vsrd.evaluation.evaluate_directories`, including reading the labels).

    python bench/evaluation_speed.py [--frames 1000] [--repeats 3]

Target (issue 3): under 10 s on the 2-core CPU sandbox (the common numba port needs ~70 s).
"""

from __future__ import annotations

import argparse
import datetime
import math
import os
import tempfile
import time
from pathlib import Path

import numpy as np

from vsrd.data.kitti_labels import KittiObject, kitti_object_from_box, write_kitti_labels
from vsrd.evaluation import evaluate_directories, evaluate_frames, format_table


def synthetic_frames(
    frames: int, seed: int = 0
) -> tuple[list[list[KittiObject]], list[list[KittiObject]]]:
    """Per frame 3-7 cars in front of the camera and noisy predictions of most of them plus a
    false positive now and then (about 5 GT and 5 predictions per frame)."""
    rng = np.random.default_rng(seed)
    focal, cx, cy = 552.0, 682.0, 238.0
    gt_frames, pred_frames = [], []
    for _ in range(frames):
        gt, pred = [], []
        for _ in range(rng.integers(3, 8)):
            centre = np.array([rng.uniform(-10, 10), 1.0, rng.uniform(6, 50)])
            size = np.array([rng.uniform(3.5, 4.8), rng.uniform(1.4, 1.7), rng.uniform(1.6, 1.9)])
            yaw = rng.uniform(-math.pi, math.pi)
            gt.append(_label(centre, size, yaw, None, focal, cx, cy))
            if rng.random() < 0.85:
                noisy_centre = centre + rng.normal(0, [0.3, 0.05, 0.8])
                noisy_size = size * rng.normal(1, 0.05, 3)
                noisy_yaw = yaw + rng.normal(0, 0.1)
                pred.append(_label(noisy_centre, noisy_size, noisy_yaw, rng.random(), focal, cx, cy))
        if rng.random() < 0.8:
            centre = np.array([rng.uniform(-10, 10), 1.0, rng.uniform(6, 50)])
            pred.append(_label(centre, np.array([4.0, 1.5, 1.8]), 0.0, rng.random() * 0.6, focal, cx, cy))
        gt_frames.append(gt)
        pred_frames.append(pred)
    return gt_frames, pred_frames


def _label(centre, size, yaw, score, focal, cx, cy) -> KittiObject:
    """A label whose 2D box is the projection of the box's bounding sphere (good enough here)."""
    radius = float(np.linalg.norm(size)) / 2
    u, v = focal * centre[0] / centre[2] + cx, focal * centre[1] / centre[2] + cy
    half = focal * radius / centre[2]
    box2d = (u - half, v - half * 0.6, u + half, v + half * 0.6)
    return kitti_object_from_box(centre, size, yaw, box2d, score=score)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=1000)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    now = datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    load = ", ".join(f"{value:.1f}" for value in os.getloadavg())
    print(f"{now}, {os.cpu_count()} CPUs, load average {load}")
    gt, pred = synthetic_frames(args.frames)
    print(f"{args.frames} frames, {sum(map(len, gt))} GT boxes, {sum(map(len, pred))} predictions")

    timings = []
    for _ in range(args.repeats):
        start = time.perf_counter()
        result = evaluate_frames(gt, pred)
        timings.append(time.perf_counter() - start)
    print(f"evaluate_frames: best {min(timings):.2f} s, all {', '.join(f'{t:.2f}' for t in timings)} s")

    with tempfile.TemporaryDirectory() as root:
        for index, (labels, detections) in enumerate(zip(gt, pred)):
            write_kitti_labels(Path(root, "gt", f"{index:010d}.txt"), labels)
            write_kitti_labels(Path(root, "pred", f"{index:06d}.txt"), detections)
        start = time.perf_counter()
        evaluate_directories(Path(root, "gt"), Path(root, "pred"))
        print(f"evaluate_directories (reading {2 * args.frames} files too): "
              f"{time.perf_counter() - start:.2f} s")
    print()
    print(format_table(result))


if __name__ == "__main__":
    main()

"""The labels one bench/autolabel_robust.py run adds over another, each against the ground truth.

For two run folders ``WORK/<data>-<base>`` and ``WORK/<data>-<config>`` labeled from the same
per-target fits (e.g. ``new`` and ``new+merged5``: a fusion option changes only the labels
written), every label line of ``config`` that ``base`` does not have (by location, to 1 mm),
with its confidence, depth, 2D height and its best bird's-eye-view IoU with a ground-truth car
of the frame (the cars with an *exact* mask there, by the true poses: evaluation only). Says
whether an added label is a car the base run missed or a false one::

    python bench/autolabel_robust_added.py --work /tmp/vsrd-robust --data segmenter+pose@4 \\
        new new+merged5
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from autolabel_robust import DATA, frame_truth
from vsrd.autolabel.outputs import label_path
from vsrd.calibration import box_row
from vsrd.data.export_gt import read_true_poses
from vsrd.data.kitti360 import read_kitti360, read_kitti360_ground_truth
from vsrd.data.kitti_labels import KittiObject, read_kitti_labels
from vsrd.iou import bev_iou


def added_lines(base: list[KittiObject], other: list[KittiObject]) -> list[KittiObject]:
    """The lines of ``other`` whose location (to 1 mm) no line of ``base`` has."""
    known = {tuple(np.round(line.location, 3)) for line in base}
    return [line for line in other if tuple(np.round(line.location, 3)) not in known]


def best_overlap(label: KittiObject, truth: list[KittiObject]) -> float:
    """The largest BEV IoU of ``label`` with any of ``truth`` (0 without any)."""
    if not truth:
        return 0.0
    return float(np.max(bev_iou(np.array([box_row(label)]), np.array([box_row(t) for t in truth]))))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--work", type=Path, required=True)
    parser.add_argument("--data", required=True)
    parser.add_argument("base")
    parser.add_argument("config")
    args = parser.parse_args()
    name = DATA["exact"].sequence_name
    exact = read_kitti360(args.work / "data" / "exact", name)
    root = args.work / "data" / args.data
    ground_truth = read_kitti360_ground_truth(root, name)
    true_poses = read_true_poses(root, name)
    read = lambda config, frame: (read_kitti_labels(path) if (  # noqa: E731
        path := label_path(args.work / f"{args.data}-{config}", name, frame)).is_file() else [])
    print("| frame | confidence | depth m | 2D height px | best BEV IoU with a GT car |")
    print("|---|---|---|---|---|")
    good = total = 0
    for frame in exact.frame_indices:
        added = added_lines(read(args.base, frame), read(args.config, frame))
        if not added:
            continue
        truth = frame_truth(exact, ground_truth, true_poses, [frame])[0][0]
        for label in added:
            overlap = best_overlap(label, truth)
            good += overlap >= 0.5
            total += 1
            print(f"| {frame} | {label.score:.2f} | {label.location[2]:.1f} | "
                  f"{label.box2d[3] - label.box2d[1]:.0f} | {overlap:.2f} |")
    print(f"\n{total} labels added, {good} of them at BEV IoU >= 0.5 with a ground-truth car")


if __name__ == "__main__":
    main()

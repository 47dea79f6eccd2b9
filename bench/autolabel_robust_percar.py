"""Where the static Easy hits of bench/autolabel_robust.py runs go, car by car.

Per static Easy ground-truth car (2D box of its exact mask over 40 px high, parked), for each
run folder ``WORK/<data>-<config>`` given: its hits (paired, BEV IoU >= 0.5) out of its Easy
frames, its mean BEV IoU over them (0 where unpaired) and the frames where no label was paired
with it (``u<count>@<first>-<last>``). Pairs as the bench makes them (Hungarian on BEV IoU per
frame, :func:`vsrd.calibration.match_labels`); ground truth by the exact masks and the true
poses (evaluation only). Shows which borderline car a change flips::

    python bench/autolabel_robust_percar.py --work /tmp/vsrd-robust --data segmenter+pose@3 \\
        new new+pieces0.02
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from autolabel_robust import DATA, EASY_MIN_HEIGHT, frame_truth
from vsrd.autolabel.outputs import label_path
from vsrd.calibration import match_labels
from vsrd.data.export_gt import read_true_poses
from vsrd.data.kitti360 import read_kitti360, read_kitti360_ground_truth
from vsrd.data.kitti_labels import read_kitti_labels

UNPAIRED = -1.0


def easy_pairs(work: Path, data: str, configs: list[str]) -> dict[str, dict[int, list[tuple[int, float]]]]:
    """Per config, per Easy GT car id: ``(frame, BEV IoU)`` over its Easy frames (``UNPAIRED``
    where no label was paired with it)."""
    name = DATA["exact"].sequence_name
    exact = read_kitti360(work / "data" / "exact", name)
    root = work / "data" / data
    ground_truth = read_kitti360_ground_truth(root, name)
    true_poses = read_true_poses(root, name)
    frames = list(exact.frame_indices)
    truth, moving = frame_truth(exact, ground_truth, true_poses, frames)
    # frame_ground_truth lists the exact masks' instances that have a box, in order.
    ids = [[i for i in exact.instances(f)
            if any(b.instance_id == i for b in ground_truth.in_camera(f, true_poses[f]))] for f in frames]
    result = {}
    for config in configs:
        out = work / f"{data}-{config}"
        predictions = [read_kitti_labels(label_path(out, name, f)) if label_path(out, name, f).is_file()
                       else [] for f in frames]
        pair = {(m.frame, m.truth): m.bev_iou for m in match_labels(truth, predictions, moving) if m.truth >= 0}
        cars: dict[int, list[tuple[int, float]]] = {}
        for index, (labels, flags) in enumerate(zip(truth, moving)):
            for j, (label, is_moving) in enumerate(zip(labels, flags)):
                if is_moving or label.box2d[3] - label.box2d[1] <= EASY_MIN_HEIGHT:
                    continue
                cars.setdefault(ids[index][j], []).append((frames[index], pair.get((index, j), UNPAIRED)))
        result[config] = cars
    return result


def cell(pairs: list[tuple[int, float]]) -> str:
    """``hits/frames mean-IoU u<unpaired>[@first-last]``."""
    if not pairs:
        return "-"
    hits = sum(iou >= 0.5 for _, iou in pairs)
    unpaired = [frame for frame, iou in pairs if iou == UNPAIRED]
    mean = np.mean([max(iou, 0.0) for _, iou in pairs])
    where = f"@{unpaired[0]}-{unpaired[-1]}" if unpaired else ""
    return f"{hits}/{len(pairs)} {mean:.2f} u{len(unpaired)}{where}"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--work", type=Path, required=True)
    parser.add_argument("--data", required=True, choices=list(DATA))
    parser.add_argument("configs", nargs="+", help="configs whose run folders WORK/<data>-<config> to read")
    args = parser.parse_args()
    result = easy_pairs(args.work, args.data, args.configs)
    print("| car | " + " | ".join(args.configs) + " |")
    print("|---|" + "---|" * len(args.configs))
    for car in sorted(set().union(*[set(cars) for cars in result.values()])):
        print(f"| {car} | " + " | ".join(cell(result[c].get(car, [])) for c in args.configs) + " |")
    totals = [sum(iou >= 0.5 for pairs in result[c].values() for _, iou in pairs) for c in args.configs]
    print("| hits | " + " | ".join(str(t) for t in totals) + " |")


if __name__ == "__main__":
    main()

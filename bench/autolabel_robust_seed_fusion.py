"""Seed a ``+fuse`` run of bench/autolabel_robust.py from the finished run of its base config.

``robust.track_fusion`` changes no target's fit, only the labels written once the plan is
labeled, so a ``...+fuse`` configuration's per-target outputs are those of the same
configuration without it (the same bytes: checked on fresh runs, bench/autolabel_robust.md).
This copies a finished base run's records and labels into the ``+fuse`` folder (labels to
``labels_per_target/``), giving each record the ``label_instance_ids`` that runs before
track fusion did not write: each label line is the record box whose bottom-face centre,
carried into that frame by the poses, it holds (static world only; a line matching no box
within 1 mm is an error). Then ``autolabel_robust.py --configs ...+fuse`` labels nothing,
fuses and evaluates. A base run that is fused already (``labels_per_target/`` present: another
fusion, e.g. ``+fuse+minsrc8`` for ``+fuse+minsrc8+masks``) is copied as it is.

    python bench/autolabel_robust_seed_fusion.py --work /tmp/robust10/w --data pose@1 \\
        --base new-static+ids+cut+fill+yaw+pieces+merge+any+median
"""

from __future__ import annotations

import argparse
import json
import shutil
from pathlib import Path

import numpy as np

from autolabel_robust import DATA
from vsrd.autolabel.outputs import label_path
from vsrd.autolabel.track_fusion import PER_TARGET_LABELS
from vsrd.data.kitti360 import read_kitti360
from vsrd.data.kitti_labels import read_kitti_labels


def label_ids(record: dict, sequence, labels_root: Path) -> dict[str, list[int]]:
    """Per group frame, the instance ids of the frame's label lines (matched to the record's boxes)."""
    aligned = np.eye(4)
    aligned[:3, :3] = np.asarray(record["aligned_to_camera"])
    to_world = sequence.frame(record["target_frame"]).cam_to_world @ aligned
    ids = {}
    for frame in record["group_frames"]:
        path = label_path(labels_root, sequence.name, frame)
        to_frame = np.linalg.inv(sequence.frame(frame).cam_to_world) @ to_world
        bottoms = np.array([to_frame[:3, :3] @ np.asarray(b["centre"]) + to_frame[:3, 3]
                            + np.array([0.0, b["size_lhw"][1] / 2, 0.0])  # KITTI: camera y
                            for b in record["boxes"]]).reshape(-1, 3)
        found = []
        for line in read_kitti_labels(path) if path.is_file() else []:
            distance = np.linalg.norm(bottoms - np.asarray(line.location), axis=1)
            if distance.min() > 1e-3:
                raise SystemExit(f"{path}: a label line matches no box of target "
                                 f"{record['target_frame']} ({distance.min():.4f} m)")
            found.append(int(record["boxes"][int(np.argmin(distance))]["instance_id"]))
        ids[str(frame)] = found
    return ids


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--work", type=Path, required=True)
    parser.add_argument("--data", nargs="+", required=True, choices=list(DATA))
    parser.add_argument("--base", required=True, help="the base config's name (its run is read)")
    parser.add_argument("--suffix", default="+fuse", help="the fused config = base + this")
    args = parser.parse_args()
    for data in args.data:
        synth = DATA[data]
        sequence = read_kitti360(args.work / "data" / data, synth.sequence_name)
        base, fused = args.work / f"{data}-{args.base}", args.work / f"{data}-{args.base}{args.suffix}"
        records = sorted((base / "targets" / sequence.name).glob("*.json"))
        if not records:
            raise SystemExit(f"{base}: no finished target")
        shutil.rmtree(fused, ignore_errors=True)
        if (base / PER_TARGET_LABELS).is_dir():  # a fused base: its per-target outputs as they are
            shutil.copytree(base / PER_TARGET_LABELS, fused / PER_TARGET_LABELS)
            shutil.copytree(base / "targets", fused / "targets")
            print(f"{data}: {len(records)} targets of {base.name} -> {fused.name}", flush=True)
            continue
        shutil.copytree(base / "labels", fused / PER_TARGET_LABELS)
        (fused / "targets" / sequence.name).mkdir(parents=True)
        for path in records:
            record = json.loads(path.read_text())
            record["label_instance_ids"] = label_ids(record, sequence, base)
            (fused / "targets" / sequence.name / path.name).write_text(json.dumps(record, indent=1))
        print(f"{data}: {len(records)} targets of {base.name} -> {fused.name}", flush=True)


if __name__ == "__main__":
    main()

"""One box per parked car over the whole sequence: the consensus of the targets that label it.

Every target is fitted on its own (paper Sec. 3: a group of frames, its sources), so a parked car
seen by several targets gets one box from each. On segmenter masks with odometry poses those
boxes scatter: one target's fit lands a metre or a quarter turn off while most of the others
agree (bench/autolabel_robust.md, round of 2026-12-22 morning). With
``RobustConfig.track_fusion = "medoid"`` (off by default: the paper labels each group from its
own target), once the targets are labeled (:func:`fuse_sequence_labels`):

1. :func:`static_boxes_by_instance`: every target's static boxes of each instance, in the
   gravity-aligned frame of that instance's first target (a static world, by the poses).
2. :func:`medoid`: per instance, the box whose summed bird's-eye-view IoU with the others is
   largest, each box weighted by the frames its target labels (its group's size). Its
   *agreement* is its weighted mean IoU with the other boxes. With ``"medoid-masks"``
   (``robust``) that sum is multiplied by each box's fit to the car's masks over its whole
   track (:mod:`vsrd.autolabel.track_mask_fit`): of the boxes most targets agree with, the one
   the near and far frames of the track bear out (segmenter + pose, five noise draws, static
   world: 87.4 -> 90.8 static Easy BEV@0.5; bench/autolabel_robust.md).
3. :func:`fused_frame_labels`: every frame whose target labels the instance gets the medoid box,
   carried there by the poses, its 2D box its projection: exactly the label the medoid's own
   target gives the frames of its own group. Moving boxes (motion model) keep their target's
   labels, and so does a car only one target labels; with ``track_fusion_moving_vote`` a car
   that fewer than that share of its targets find moving is parked, in every frame.

The labels' confidence: the medoid's own (``track_fusion_confidence = "own"``), or its own times
its agreement (``"agreement"``).

Layout: with fusion on, each target writes its own labels to ``OUT/labels_per_target/`` and
the fused ones go to ``OUT/labels/`` (what ``vsrd evaluate`` and the detector read), with
``OUT/fusion/<sequence>.json`` saying per instance which target's box won and how well the
others agreed. Frames metres radians, as the records (:mod:`vsrd.report.records`).
"""

from __future__ import annotations

import json
import logging
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from vsrd.autolabel.merged_fill import merged_fill_labels
from vsrd.autolabel.outputs import label_path, target_record_path
from vsrd.conventions import CAR
from vsrd.data.kitti_labels import (
    KittiObject,
    kitti_object_from_box,
    read_kitti_labels,
    write_kitti_labels,
    write_text_atomic,
)
from vsrd.data.sequence import DataError, Sequence
from vsrd.geometry import boxes_in_camera, project_boxes
from vsrd.iou import bev_iou
from vsrd.report.records import TargetRecord, read_target_record

log = logging.getLogger(__name__)

PER_TARGET_LABELS = "labels_per_target"
"""With fusion on, the folder (under the output folder) of each target's own labels."""


@dataclass(frozen=True)
class TrackBox:
    """One target's static box of an instance.

    Attributes:
        target_frame: the target that fitted it.
        weight: the frames that target labels (its group's size).
        centre, size_lhw, yaw: the box in its own target's gravity-aligned frame (metres,
            radians), as in the record.
        reference_centre, reference_yaw: the same box in the instance's reference frame (the
            aligned frame of its first target), for comparing boxes of different targets.
        confidence: the box's confidence in its own target.
    """

    target_frame: int
    weight: int
    centre: np.ndarray
    size_lhw: np.ndarray
    yaw: float
    reference_centre: np.ndarray
    reference_yaw: float
    confidence: float


@dataclass(frozen=True)
class FusedBox:
    """The box an instance gets in every frame: the medoid of its targets' boxes."""

    instance_id: int
    box: TrackBox
    agreement: float | None
    """Weighted mean BEV IoU of the medoid with the other targets' boxes; None for one box."""
    boxes: int
    """How many targets' boxes were fused."""
    mask_fit: float | None = None
    """With a mask-fit score (``"medoid-masks"``): the winner's fit to the car's masks over its
    track, in [0, 1]; None without."""
    moving_boxes: int = 0
    """How many targets found the car moving (their boxes are not fused)."""

    def parked_by_vote(self, moving_vote: float) -> bool:
        """Whether fewer than ``moving_vote`` of the targets that label the car find it moving
        (and at least one does): it is then parked in every frame.

        >>> box = TrackBox(0, 1, np.zeros(3), np.ones(3), 0.0, np.zeros(3), 0.0, 1.0)
        >>> FusedBox(1, box, 1.0, boxes=3, moving_boxes=1).parked_by_vote(0.5)
        True
        >>> FusedBox(1, box, 1.0, boxes=2, moving_boxes=2).parked_by_vote(0.5)
        False
        """
        share = self.moving_boxes / (self.boxes + self.moving_boxes)
        return 0 < share < moving_vote

    def confidence(self, mode: str) -> float:
        """The fused labels' confidence: the medoid's own, or ``"agreement"``: times its agreement."""
        if mode == "agreement" and self.agreement is not None:
            return self.box.confidence * self.agreement
        return self.box.confidence


def aligned_to_world(record: TargetRecord, sequence: Sequence) -> np.ndarray:
    """(4, 4) map from a target's gravity-aligned frame to the world (its camera pose)."""
    aligned_to_camera = np.eye(4)
    aligned_to_camera[:3, :3] = record.aligned_to_camera
    return sequence.frame(record.target_frame).cam_to_world @ aligned_to_camera


def static_boxes_by_instance(records: list[TargetRecord], sequence: Sequence) -> dict[int, list[TrackBox]]:
    """Each instance's static boxes over the targets (in target order), carried into the aligned
    frame of the first target that labels it."""
    reference: dict[int, np.ndarray] = {}
    by_instance: dict[int, list[TrackBox]] = {}
    for record in sorted(records, key=lambda r: r.target_frame):
        to_world = aligned_to_world(record, sequence)
        to_own_aligned = np.linalg.inv(to_world)
        for box in record.boxes:
            if box.moving:
                continue
            world_to_reference = reference.setdefault(box.instance_id, to_own_aligned)
            centre, yaw = boxes_in_camera(torch.from_numpy(box.centre[None]), torch.tensor([box.yaw]),
                                          torch.from_numpy(world_to_reference @ to_world))
            by_instance.setdefault(box.instance_id, []).append(TrackBox(
                record.target_frame, len(record.group_frames), box.centre, box.size_lhw, box.yaw,
                centre[0].numpy(), float(yaw[0]), box.confidence))
    return by_instance


MaskFit = Callable[[int, list[TrackBox]], np.ndarray]
"""``(instance_id, boxes) -> (N,)``: each box's fit to the instance's masks over its track
(:class:`vsrd.autolabel.track_mask_fit.TrackMaskFit`)."""


def medoid(boxes: list[TrackBox], mask_fit: np.ndarray | None = None) -> tuple[int, float | None]:
    """Index of the box with the largest weighted sum of BEV IoU with all boxes (itself
    included, so a box of a large group counts for itself too; the first on exact ties), and its
    agreement: its weighted mean IoU with the other boxes (None for a single box). With
    ``mask_fit`` ((N,), each box's fit to the car's masks) the sum is multiplied by it first
    (the plain sum where every fit is 0: nothing to tell the boxes apart).

    >>> box = lambda x, w: TrackBox(0, w, np.zeros(3), np.array([4.0, 1.5, 1.8]), 0.0,
    ...                             np.array([x, 0.0, 10.0]), 0.0, 1.0)
    >>> medoid([box(0.0, 1), box(0.2, 1), box(5.0, 3)])   # three frames labeled off, two near
    (2, 0.0)
    >>> medoid([box(0.0, 1), box(0.3, 1), box(0.6, 1), box(5.0, 1)])[0]   # the middle one
    1
    >>> medoid([box(0.0, 1), box(0.3, 1), box(0.6, 1)], np.array([0.6, 0.7, 0.9]))[0]
    2
    """
    vectors = np.array([[*b.reference_centre, *b.size_lhw, b.reference_yaw] for b in boxes])
    weights = np.array([b.weight for b in boxes], dtype=np.float64)
    overlap = bev_iou(vectors[:, None], vectors[None])
    support = overlap @ weights
    score = support if mask_fit is None or not np.any(mask_fit > 0) else support * mask_fit
    best = int(np.argmax(score))
    others = weights.sum() - weights[best]
    agreement = None if others <= 0 else float((support[best] - weights[best]) / others)
    return best, agreement


def fuse_boxes(records: list[TargetRecord], sequence: Sequence,
               mask_fit: MaskFit | None = None) -> dict[int, FusedBox]:
    """The fused box of every instance with static boxes in two or more targets (with
    ``mask_fit``, chosen by :func:`medoid` with each box's fit to the car's masks)."""
    moving: dict[int, int] = {}
    for record in records:
        for box in record.boxes:
            moving[box.instance_id] = moving.get(box.instance_id, 0) + bool(box.moving)
    fused = {}
    for instance, boxes in static_boxes_by_instance(records, sequence).items():
        if len(boxes) < 2:
            continue
        fit = None if mask_fit is None else np.asarray(mask_fit(instance, boxes), dtype=np.float64)
        best, agreement = medoid(boxes, fit)
        fused[instance] = FusedBox(instance, boxes[best], agreement, len(boxes),
                                   None if fit is None else float(fit[best]), moving[instance])
    return fused


def fused_frame_labels(
    record: TargetRecord,
    per_target: dict[int, list[KittiObject]],
    fused: dict[int, FusedBox],
    sequence: Sequence,
    records_by_frame: dict[int, TargetRecord],
    confidence: str = "own",
    near: float = 0.1,
    moving_vote: float = 0.0,
) -> dict[int, list[tuple[int, KittiObject]]]:
    """The labels of ``record``'s group frames: its own labels (``per_target``, by frame, the
    lines in the order of ``record.label_instance_ids``) with each fused instance's line
    replaced by the fused box carried into that frame (left out where it does not project
    into the frame, as the targets' labels are); a moving box keeps its line unless its car is
    parked by ``moving_vote`` (:meth:`FusedBox.parked_by_vote`). Each label comes with its
    instance id."""
    labels = {}
    for frame in record.group_frames:
        own = dict(zip(record.label_instance_ids.get(frame, []), per_target.get(frame, [])))
        objects = []
        for box in record.boxes:
            winner = fused.get(box.instance_id)
            if winner is None or (box.moving and not winner.parked_by_vote(moving_vote)):
                label = own.get(box.instance_id)
            else:
                label = carried_label(winner, records_by_frame[winner.box.target_frame], sequence,
                                      frame, confidence, near)
            if label is not None:
                objects.append((box.instance_id, label))
        labels[frame] = objects
    return labels


def carried_label(fused: FusedBox, owner: TargetRecord, sequence: Sequence, frame: int,
                  confidence: str, near: float) -> KittiObject | None:
    """The fused box's KITTI label in ``frame`` (None where it does not project into it)."""
    aligned_to_view = torch.from_numpy(
        np.linalg.inv(sequence.frame(frame).cam_to_world) @ aligned_to_world(owner, sequence))
    box = fused.box
    centre = torch.from_numpy(box.centre[None])
    size = torch.from_numpy(box.size_lhw[None])
    yaw = torch.tensor([box.yaw], dtype=torch.float64)
    boxes2d, valid = project_boxes(centre.float(), size.float(), yaw.float(), aligned_to_view[None].float(),
                                   torch.from_numpy(sequence.intrinsics).float(), sequence.image_size, near)
    camera_centre, camera_yaw = boxes_in_camera(centre, yaw, aligned_to_view)
    if not bool(valid[0, 0]) or camera_centre[0, 2] <= 0:
        return None
    return kitti_object_from_box(camera_centre[0].numpy(), box.size_lhw, float(camera_yaw[0]),
                                 tuple(float(v) for v in boxes2d[0, 0]),
                                 score=fused.confidence(confidence), type=CAR)


def fuse_sequence_labels(sequence: Sequence, out: Path, confidence: str = "own", near: float = 0.1,
                         mask_fit: MaskFit | None = None, moving_vote: float = 0.0,
                         merged_fill: float = 0.0, merged_fill_min_height: float = 0.0) -> dict:
    """Fuse the labeled targets of ``sequence`` in ``out``: read every target record and its
    own labels (``OUT/labels_per_target``), write ``OUT/labels`` for every group frame and the
    summary ``OUT/fusion/<sequence>.json``; returns the summary. ``mask_fit``: score the
    candidates against the cars' masks too (``"medoid-masks"``); ``moving_vote``: see
    :meth:`FusedBox.parked_by_vote`; ``merged_fill`` > 0: label parked cars in the frames where
    their masks were merged into a nearer car's too (:func:`vsrd.autolabel.merged_fill.merged_fill_labels`,
    labels at least ``merged_fill_min_height`` pixels high). Raises :class:`DataError` for
    a record written before fusion existed (no ``label_instance_ids``)."""
    out = Path(out)
    folder = target_record_path(out, sequence.name, 0).parent
    records = [read_target_record(path) for path in sorted(folder.glob("*.json"))]
    for record in records:
        if record.boxes and not record.label_instance_ids:
            raise DataError(f"{record.path}: a record without label_instance_ids (written before "
                            "track fusion); relabel this folder with --overwrite")
    fused = fuse_boxes(records, sequence, mask_fit)
    by_frame = {record.target_frame: record for record in records}
    labels: dict[int, list[tuple[int, KittiObject]]] = {}
    for record in records:
        per_target = {}
        for frame in record.group_frames:
            path = label_path(out, sequence.name, frame, PER_TARGET_LABELS)
            per_target[frame] = read_kitti_labels(path) if path.is_file() else []
        labels.update(fused_frame_labels(record, per_target, fused, sequence, by_frame,
                                         confidence, near, moving_vote))
    filled: dict[int, list[int]] = {}
    if merged_fill > 0:
        parked = [i for i, f in sorted(fused.items()) if f.moving_boxes == 0 or f.parked_by_vote(moving_vote)]
        filled = merged_fill_labels(
            labels, parked,
            lambda instance, frame: carried_label(fused[instance], by_frame[fused[instance].box.target_frame],
                                                  sequence, frame, confidence, near),
            lambda frame: sequence.instance_ids(frame)[0], merged_fill, merged_fill_min_height)
        log.info("%s: %d parked cars labeled in %d frames where their masks were merged into a "
                 "nearer car's (merged_fill=%g)", sequence.name, len({i for f in filled.values() for i in f}),
                 len(filled), merged_fill)
    for frame, objects in labels.items():
        write_kitti_labels(label_path(out, sequence.name, frame), [label for _, label in objects])
    summary = {
        "sequence": sequence.name,
        "targets": len(records),
        "confidence": confidence,
        "mask_fit": mask_fit is not None,
        "moving_vote": moving_vote,
        "parked_by_vote": sorted(i for i, f in fused.items() if f.parked_by_vote(moving_vote)),
        "instances": {str(i): {"target_frame": f.box.target_frame, "boxes": f.boxes,
                               "agreement": f.agreement,
                               **({} if f.mask_fit is None else {"mask_fit": f.mask_fit})}
                      for i, f in sorted(fused.items())},
        **({} if merged_fill <= 0 else {
            "merged_fill": merged_fill,
            "merged_fill_frames": {str(i): sorted(f for f, ids in filled.items() if i in ids)
                                   for i in sorted({i for ids in filled.values() for i in ids})}}),
    }
    write_text_atomic(out / "fusion" / f"{sequence.name}.json", json.dumps(summary, indent=1))
    low = sorted(i for i, f in fused.items() if f.agreement is not None and f.agreement < 0.5)
    log.info("%s: fused the static boxes of %d instances over %d targets (%s)", sequence.name,
             len(fused), len(records), f"{len(low)} with agreement under 0.5: {low}" if low else
             "all with agreement >= 0.5")
    return summary

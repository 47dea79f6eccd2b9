"""Label a whole sequence: every target (or one shard of them), atomic outputs, resumable.

Outputs under ``out``:

- ``config.json``: the resolved configuration of the run.
- ``targets/<sequence>/<target_frame:010d>.json``: one record per target (boxes in the aligned
  target frame and in the target camera, confidences, loss history, timing, config). Written
  last, so its presence marks the target finished; a rerun skips finished targets.
- ``targets/<sequence>/<target_frame:010d>.pt``: the optimised scene's ``state_dict`` (boxes'
  raw parameters, residual field), for reports; written just before the record.
- ``labels/<sequence>/<frame:010d>.txt``: KITTI labels (16 columns, score = confidence) for every
  frame of the target's group, boxes carried there by the poses (moving boxes, with the motion
  model, at that frame's time), 2D
  box = the projected box clipped to the image; boxes that project outside a frame are left out.
  With ``robust.track_fusion`` these are the fused labels (one box per parked car over all its
  targets, :mod:`~vsrd.autolabel.track_fusion`), written once the plan is labeled, each
  target's own labels in ``labels_per_target/`` and the fusion's summary in
  ``fusion/<sequence>.json``.

Route of one target (:func:`optimise_and_score`, then :func:`~vsrd.autolabel.outputs.write_target`):
:mod:`~vsrd.autolabel.views` (masks refined once per frame) -> :mod:`~vsrd.autolabel.loop` ->
:mod:`~vsrd.autolabel.scoring` (one projection into the group: confidence) ->
:mod:`~vsrd.autolabel.outputs` (labels, record).

Reads only the :class:`~vsrd.data.sequence.Sequence` (masks, poses, intrinsics), never 3D ground
truth.
"""

from __future__ import annotations

import json
import logging
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from vsrd.autolabel.config import AutolabelConfig
from vsrd.autolabel.loop import OptimisedBoxes, optimise_target
from vsrd.autolabel.outputs import (  # noqa: F401  (paths stay importable from run)
    group_labels_by_instance,
    label_path,
    scene_state_path,
    target_record,
    target_record_path,
    write_target,
)
from vsrd.autolabel.motion_confidence import ground_contact_confidence
from vsrd.autolabel.pose_correction import with_corrections
from vsrd.autolabel.pose_smoothing import smooth_sequence_poses
from vsrd.autolabel.scoring import project_group, score_boxes
from vsrd.autolabel.targets import (
    SkippedTarget,
    Target,
    find_targets,
    spread_evenly,
    visible_ids_by_frame,
)
from vsrd.autolabel.track_fusion import PER_TARGET_LABELS, fuse_sequence_labels
from vsrd.autolabel.track_mask_fit import TrackMaskFit
from vsrd.autolabel.tracks import relink_sequence
from vsrd.autolabel.view_confidence import score_view_consistency
from vsrd.autolabel.views import RefinedMasks, load_views
from vsrd.data.kitti_labels import KittiObject, write_text_atomic
from vsrd.data.sequence import DataError, Sequence

log = logging.getLogger(__name__)


def restrict_frames(sequence: Sequence, frames: tuple[int, int] | None) -> Sequence:
    """The sequence limited to frames ``a <= index < b`` (targets and sources alike)."""
    if frames is None:
        return sequence
    start, stop = frames
    kept = [frame for frame in sequence.frames if start <= frame.index < stop]
    if not kept:
        raise DataError(f"{sequence.name}: no usable frame in the range {start}:{stop}")
    return Sequence(sequence.name, sequence.intrinsics, sequence.image_size, kept,
                    sequence.decode_instances)


def shard_of(items: list, index: int, count: int) -> list:
    """Items whose position is ``index`` modulo ``count``."""
    if count < 1 or not 0 <= index < count:
        raise ValueError(f"shard {index}/{count}: need 0 <= i < n")
    return items[index::count]


@dataclass
class LabeledTarget:
    """One target's results before they are written: boxes, confidences, labels by frame and
    the JSON record."""

    boxes: OptimisedBoxes
    confidence: np.ndarray
    labels: dict[int, list[KittiObject]]
    record: dict


def optimise_and_score(
    sequence: Sequence,
    target: Target,
    config: AutolabelConfig,
    device: str = "cpu",
    on_log: Callable[[dict[str, float]], None] | None = None,
) -> LabeledTarget:
    """The route of one target: views (masks refined once per frame) -> the loop -> one
    projection into the group -> confidence and labels -> record. Writes nothing. With
    ``config.robust.relink_max_gap`` the masks are read with id switches relinked
    (:func:`~vsrd.autolabel.tracks.relink_sequence`), as :func:`plan_targets` plans them, and
    with ``pose_smoothing_frames`` the poses smoothed (:func:`as_labeled`). With
    ``config.robust.mask_piece_fraction`` the views' (optimisation and scoring) masks keep the
    pieces of a car split by a thin occluder; the plan reads the masks as before."""
    sequence = as_labeled(sequence, config)
    masks = RefinedMasks.of_config(sequence, config)
    views = load_views(sequence, target, target.view_frames, config.targets,
                       with_sdfs=config.losses.use_silhouette, masks=masks,
                       fill_under_body=config.robust.fill_under_body,
                       cut_edge_px=config.robust.cut_edge_px,
                       border_cut_bounds=config.robust.border_cut_bounds)
    boxes = optimise_target(views, config, device, on_log=on_log)
    del views
    corrections = boxes.pose_corrections if config.robust.pose_correction_group else None
    group_views = with_corrections(load_views(sequence, target, target.group_frames,
                                              config.targets, with_sdfs=False, masks=masks),
                                   corrections)
    projection = project_group(boxes, group_views, config.optim.projection_near)
    confidence = paper_confidence = score_boxes(projection, group_views)
    if config.robust.confidence == "view-consistency":
        frames = tuple(sorted(set(target.view_frames) | set(target.group_frames)))
        all_views = load_views(sequence, target, frames, config.targets, with_sdfs=False,
                               masks=masks, cut_edge_px=config.robust.cut_edge_px
                               if config.robust.confidence_cut_edges else 0,
                               border_cut_bounds=config.robust.border_cut_bounds
                               and config.robust.confidence_cut_edges)
        all_views = with_corrections(all_views, corrections)
        confidence = score_view_consistency(boxes.centre, boxes.size, boxes.yaw,
                                            boxes.instance_ids, all_views, config)
    if config.motion is not None and config.motion.confidence == "ground-contact":
        confidence = ground_contact_confidence(confidence, boxes, projection, group_views,
                                               config.motion)
    by_instance = group_labels_by_instance(boxes, confidence, group_views, projection)
    labels = {frame: list(objects.values()) for frame, objects in by_instance.items()}
    record = target_record(target, boxes, confidence, group_views, config)
    record["label_instance_ids"] = {str(frame): list(objects) for frame, objects in by_instance.items()}
    for box, value in zip(record["boxes"], paper_confidence):
        box["confidence_paper"] = float(value)
    return LabeledTarget(boxes, confidence, labels, record)


def label_target(
    sequence: Sequence,
    target: Target,
    out: Path,
    config: AutolabelConfig,
    device: str = "cpu",
    on_log: Callable[[dict[str, float]], None] | None = None,
) -> dict:
    """Optimise one target, write its group's labels, then its record; returns the record."""
    result = optimise_and_score(sequence, target, config, device, on_log)
    folder = "labels" if config.robust.track_fusion == "none" else PER_TARGET_LABELS
    write_target(out, target, result.boxes, result.labels, result.record, folder)
    return result.record


@dataclass
class RunSummary:
    """What a run did. ``targets``: this shard's targets; ``labeled``: newly finished;
    ``existing``: skipped as already finished; ``skipped``: (frame, reason) of groups without
    enough sources (whole sequence, not only this shard); ``fused``: whether this run fused the
    labels (``robust.track_fusion``)."""

    targets: int = 0
    labeled: int = 0
    existing: int = 0
    skipped: list[tuple[int, str]] = field(default_factory=list)
    fused: bool = False


def select_targets(
    targets: list, shard: tuple[int, int], max_targets: int | None, spread: bool = False
) -> list:
    """This shard's share of ``targets``, cut to ``max_targets``: the first ones, or with
    ``spread`` ones spread evenly over the shard's list (a preview of a whole sequence).

    >>> select_targets(list(range(10)), (0, 1), 3)
    [0, 1, 2]
    >>> select_targets(list(range(10)), (0, 1), 3, spread=True)
    [1, 5, 8]
    """
    mine = shard_of(targets, *shard)
    if max_targets is None or max_targets >= len(mine):
        return mine
    if not spread:
        return mine[:max_targets]
    return [mine[i] for i in spread_evenly(list(range(len(mine))), max_targets)] if max_targets else []


def as_labeled(sequence: Sequence, config: AutolabelConfig) -> Sequence:
    """``sequence`` as labeling reads it: its poses smoothed along the drive
    (``config.robust.pose_smoothing_frames``, :mod:`vsrd.autolabel.pose_smoothing`), then its id
    switches relinked (``relink_max_gap``), split pieces joined (``split_max_gap``) and merged
    neighbours split (``merge_max_gap``) (:func:`vsrd.autolabel.tracks.relink_sequence`); itself
    when all are off. Planning, the loop, the labels' camera frames and the fusion all read this."""
    robust = config.robust
    smoothed = smooth_sequence_poses(sequence, robust.pose_smoothing_frames)
    return relink_sequence(smoothed, config.targets.class_name, robust.relink_max_gap,
                           robust.relink_min_iou, robust.merge_max_gap, robust.split_max_gap)


def plan_targets(
    sequence: Sequence,
    config: AutolabelConfig,
    shard: tuple[int, int] = (0, 1),
    max_targets: int | None = None,
    spread: bool = False,
) -> tuple[list[Target], list[tuple[int, str]]]:
    """This shard's targets (see :func:`select_targets`) and the groups skipped."""
    ids = visible_ids_by_frame(as_labeled(sequence, config), config.targets)
    targets, skipped = targets_of(ids, config, sequence.name)
    mine = select_targets(targets, shard, max_targets, spread)
    return mine, [(s.target_frame, s.reason) for s in skipped]


def targets_of(
    ids: dict[int, tuple[int, ...]], config: AutolabelConfig, sequence_name: str
) -> tuple[list[Target], list[SkippedTarget]]:
    """Every target of a sequence's visible ids under ``config`` (its target rules and the
    robust planning pieces), and the groups skipped (:func:`~vsrd.autolabel.targets.find_targets`)."""
    robust = config.robust
    return find_targets(ids, config.targets, sequence_name,
                        min_track_frames=robust.min_track_frames,
                        max_mask_gap=robust.max_mask_gap,
                        track_fill_window=robust.track_fill_window,
                        track_fill_min_views=robust.track_fill_min_views,
                        track_fill_any_frame=robust.track_fill_any_frame,
                        few_view_min_sources=robust.few_view_min_sources,
                        few_view_max_extra=robust.few_view_max_extra,
                        min_sources=robust.min_sources)


def label_sequence(
    sequence: Sequence,
    out: Path,
    config: AutolabelConfig,
    device: str = "cpu",
    shard: tuple[int, int] = (0, 1),
    max_targets: int | None = None,
    progress: bool = True,
    spread: bool = False,
) -> RunSummary:
    """Label this shard's targets of a sequence; finished targets (record present) are skipped."""
    from tqdm import tqdm

    out = Path(out)
    write_text_atomic(out / "config.json", json.dumps(config.to_dict(), indent=1))
    if config.robust.track_fusion != "none":  # fail before hours of labeling, not after
        check_pose_smoothing(out, sequence.name, config.robust.pose_smoothing_frames)
    plan, skipped = plan_targets(sequence, config)
    targets = select_targets(plan, shard, max_targets, spread)
    for frame, reason in skipped:
        log.warning("%s: skipping target frame %d (its group gets no labels): %s",
                    sequence.name, frame, reason)
    summary = RunSummary(targets=len(targets), skipped=skipped)
    bar = tqdm(targets, desc=f"autolabel {sequence.name}", unit="target", disable=not progress)
    for target in bar:
        if target_record_path(out, sequence.name, target.target_frame).is_file():
            summary.existing += 1
            continue
        bar.set_postfix(frame=target.target_frame)
        on_log = lambda record: bar.set_postfix(  # noqa: E731
            frame=target.target_frame, step=record["step"], loss=f"{record['total']:.3f}")
        label_target(sequence, target, out, config, device, on_log=on_log)
        summary.labeled += 1
    if config.robust.track_fusion != "none":
        summary.fused = fuse_when_complete(sequence, out, config, shard, plan)
    return summary


def fuse_when_complete(sequence: Sequence, out: Path, config: AutolabelConfig,
                       shard: tuple[int, int], planned: list[Target]) -> bool:
    """Fuse the static tracks (:func:`~vsrd.autolabel.track_fusion.fuse_sequence_labels`) when
    every target of the whole plan (``planned``, all shards) is finished, or, in a run of one
    shard, over the targets finished so far (nothing else writes to the folder); returns whether
    it fused. Two shards finishing together fuse the same records to the same bytes."""
    done = [t for t in planned if target_record_path(out, sequence.name, t.target_frame).is_file()]
    if len(done) < len(planned) and shard != (0, 1):
        log.info("%s: %d of %d targets finished; the shard that finishes last fuses the labels",
                 sequence.name, len(done), len(planned))
        return False
    fuse_labels(sequence, out, config)
    return True


def check_pose_smoothing(out: Path, sequence_name: str, half_window: int) -> None:
    """Raise :class:`DataError` when a finished target of ``out`` was fitted with another
    ``pose_smoothing_frames`` than ``half_window`` (its record's field; absent = 0): fusion
    carries every target's boxes by the poses of this run, so they must be the poses the fits
    used (a folder resumed under a changed setting). :func:`label_sequence` checks before it
    labels anything too, when fusion is on."""
    folder = target_record_path(out, sequence_name, 0).parent
    for path in sorted(folder.glob("*.json")):
        try:
            used = int(json.loads(path.read_text()).get("pose_smoothing_frames", 0))
        except (OSError, ValueError, AttributeError) as error:
            raise DataError(f"{path}: not a readable target record ({error})") from None
        if used != half_window:
            raise DataError(
                f"{path}: this target was fitted with robust.pose_smoothing_frames={used}, but this "
                f"run smooths the poses with {half_window}; fusing would carry its boxes by other "
                "poses. Label into a new output folder, or run with the setting it was labeled with.")


def fuse_labels(sequence: Sequence, out: Path, config: AutolabelConfig) -> dict:
    """:func:`~vsrd.autolabel.track_fusion.fuse_sequence_labels` as ``config.robust.track_fusion``
    asks (with ``"medoid-masks"`` each candidate scored on the car's masks over its track, read
    from the sequence as the plan reads it); returns the fusion summary."""
    robust = config.robust
    check_pose_smoothing(out, sequence.name, robust.pose_smoothing_frames)
    sequence = as_labeled(sequence, config)
    mask_fit = TrackMaskFit(sequence, config) if robust.track_fusion == "medoid-masks" else None
    return fuse_sequence_labels(sequence, out, robust.track_fusion_confidence,
                                config.optim.projection_near, mask_fit, robust.track_fusion_moving_vote,
                                robust.track_fusion_merged_fill, config.targets.min_box_side)

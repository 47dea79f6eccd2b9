"""Target frames and their source frames (supplementary, "Frame sampling").

Pipeline, all on 2D instance masks only (never 3D ground truth):

1. :func:`refine_mask`: keep each instance's largest external contour, filled.
2. :func:`visible_instances`: per frame, the instances of the labeled class whose refined mask
   has area >= ``min_mask_area`` and whose tight box has both sides >= ``min_box_side``.
3. :func:`drop_short_tracks` (off unless ``min_track_frames > 1``): an id visible in fewer
   frames than that (a segmenter glitch: a one-frame blob, a flickering false positive) is
   dropped from every frame's key, so it cannot split a group and cost its other cars their
   labels; the drop is logged at WARNING and listed in the target.
4. :func:`group_frames`: consecutive frames with the same tuple of visible ids form a group; the
   middle frame of a group is its target, the others receive the target's boxes by the poses.
5. :func:`covisibility_window`: walk forward, then backward from the target while a frame shows
   at least ``eta`` of the target's instances.
6. :func:`spread_evenly`: 16 sources, the middle frame of each of 16 equal chunks of the window.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import cv2
import numpy as np

from vsrd.autolabel.config import TargetConfig
from vsrd.data.sequence import Instance, Sequence

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Target:
    """One optimisation problem: a target frame, its group and its sources.

    Attributes:
        sequence: sequence name.
        target_frame: frame whose camera defines the optimisation frame.
        group_frames: frames (target included) that share the target's instance ids and get its
            boxes; sorted.
        source_frames: supervising frames other than the target; sorted.
        instance_ids: the target's visible instance ids, sorted.
        dropped_ids: ids visible in some frame of the group but dropped from its key as too
            short-lived (:func:`drop_short_tracks`), sorted; they get no label.
    """

    sequence: str
    target_frame: int
    group_frames: tuple[int, ...]
    source_frames: tuple[int, ...]
    instance_ids: tuple[int, ...]
    dropped_ids: tuple[int, ...] = ()

    @property
    def view_frames(self) -> tuple[int, ...]:
        """The frames that supervise the optimisation: the target first, then the sources."""
        return (self.target_frame, *self.source_frames)


@dataclass(frozen=True)
class SkippedTarget:
    """A group whose target could not be labeled, and why (for the log)."""

    target_frame: int
    reason: str


def refine_mask(mask: np.ndarray) -> np.ndarray:
    """The largest external contour of a binary mask, filled (holes closed, specks dropped).

    Args:
        mask: (H, W) bool.

    Returns:
        (H, W) bool; all False for an empty mask.
    """
    contours, _ = cv2.findContours(mask.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    refined = np.zeros(mask.shape, dtype=np.uint8)
    if contours:
        largest = max(contours, key=cv2.contourArea)
        cv2.drawContours(refined, [largest], -1, color=1, thickness=cv2.FILLED)
    return refined.astype(bool)


def tight_box(mask: np.ndarray) -> tuple[float, float, float, float] | None:
    """``(x1, y1, x2, y2)`` of the pixel centres a mask covers (pixels), None if empty."""
    rows = np.flatnonzero(mask.any(axis=1))
    cols = np.flatnonzero(mask.any(axis=0))
    if rows.size == 0:
        return None
    return (float(cols[0]), float(rows[0]), float(cols[-1]), float(rows[-1]))


def passes_limits(instance: Instance, min_area: float, min_side: float) -> bool:
    """Whether a (refined) instance has area >= ``min_area`` and both tight-box sides (pixel
    counts) >= ``min_side``."""
    x1, y1, x2, y2 = instance.box2d
    side = min(x2 - x1 + 1, y2 - y1 + 1)
    return instance.area >= min_area and side >= min_side


def is_large_enough(instance: Instance, config: TargetConfig) -> bool:
    """Whether a (refined) instance passes the target (and co-visibility) thresholds."""
    return passes_limits(instance, config.min_mask_area, config.min_box_side)


def refined_instances(sequence: Sequence, frame: int, class_name: str) -> dict[int, Instance]:
    """Every non-empty refined instance of ``class_name`` in one frame (no size limits)."""
    result = {}
    for instance_id, instance in sequence.instances(frame, class_name).items():
        mask = refine_mask(instance.mask)
        box = tight_box(mask)
        if box is not None:
            result[instance_id] = Instance(instance_id, instance.class_name, mask, box)
    return result


def visible_instances(sequence: Sequence, frame: int, config: TargetConfig) -> dict[int, Instance]:
    """Refined instances of the labeled class that pass the target thresholds in one frame."""
    return {
        instance_id: instance
        for instance_id, instance in refined_instances(sequence, frame, config.class_name).items()
        if is_large_enough(instance, config)
    }


def visible_ids_by_frame(sequence: Sequence, config: TargetConfig) -> dict[int, tuple[int, ...]]:
    """Sorted visible instance ids of every frame of the sequence, in frame order."""
    return {
        frame: tuple(sorted(visible_instances(sequence, frame, config)))
        for frame in sequence.frame_indices
    }


def track_frames(ids_by_frame: dict[int, tuple[int, ...]]) -> dict[int, list[int]]:
    """The frames in which each id is visible, in the given frame order.

    >>> track_frames({0: (1,), 1: (1, 2), 2: (1,)})
    {1: [0, 1, 2], 2: [1]}
    """
    frames: dict[int, list[int]] = {}
    for frame, ids in ids_by_frame.items():
        for instance_id in ids:
            frames.setdefault(instance_id, []).append(frame)
    return dict(sorted(frames.items()))


def drop_short_tracks(
    ids_by_frame: dict[int, tuple[int, ...]], min_track_frames: int
) -> tuple[dict[int, tuple[int, ...]], dict[int, list[int]]]:
    """Remove every id visible in fewer than ``min_track_frames`` frames from every frame.

    Returns:
        ``(kept, dropped)``: the ids per frame without the short tracks (same frames, same
        order), and the frames of each dropped id.

    >>> drop_short_tracks({0: (1,), 1: (1, 9), 2: (1,)}, 2)
    ({0: (1,), 1: (1,), 2: (1,)}, {9: [1]})
    """
    dropped = {
        instance_id: frames
        for instance_id, frames in track_frames(ids_by_frame).items()
        if len(frames) < min_track_frames
    }
    kept = {
        frame: tuple(i for i in ids if i not in dropped) for frame, ids in ids_by_frame.items()
    }
    return kept, dropped


def group_frames(ids_by_frame: dict[int, tuple[int, ...]]) -> list[tuple[int, ...]]:
    """Runs of consecutive frames (in the given order) with the same non-empty tuple of ids.

    >>> group_frames({0: (1,), 1: (1,), 2: (), 3: (1, 2), 4: (1,)})
    [(0, 1), (3,), (4,)]
    """
    groups: list[list[int]] = []
    previous: tuple[int, ...] | None = None
    for frame, ids in ids_by_frame.items():
        if ids and ids == previous:
            groups[-1].append(frame)
        elif ids:
            groups.append([frame])
        previous = ids
    return [tuple(group) for group in groups]


def middle(frames: tuple[int, ...]) -> int:
    """The middle frame of a group (the earlier one of two middles)."""
    return frames[(len(frames) - 1) // 2]


def covisibility(target_ids: tuple[int, ...], ids: tuple[int, ...]) -> float:
    """Fraction of the target's instances visible in a frame: ``|I_t & I_s| / |I_t|``."""
    return len(set(target_ids) & set(ids)) / len(target_ids)


def covisibility_window(
    ids_by_frame: dict[int, tuple[int, ...]], target_frame: int, eta: float
) -> list[int]:
    """Frames around the target (target excluded) that each show >= ``eta`` of its instances.

    Walks forward from the target until the first frame below ``eta``, then backward likewise;
    the result is the contiguous run found, sorted.
    """
    frames = list(ids_by_frame)
    position = frames.index(target_frame)
    target_ids = ids_by_frame[target_frame]
    window = []
    for step in (1, -1):
        index = position + step
        while 0 <= index < len(frames) and covisibility(target_ids, ids_by_frame[frames[index]]) >= eta:
            window.append(frames[index])
            index += step
    return sorted(window)


def spread_evenly(frames: list[int], count: int) -> list[int]:
    """``count`` frames spread over ``frames``: the middle one of each of ``count`` equal chunks.

    >>> spread_evenly(list(range(10)), 3)
    [1, 5, 8]
    """
    if count > len(frames):
        raise ValueError(f"cannot pick {count} of {len(frames)} frames")
    chunks = np.array_split(np.asarray(frames), count)
    return [int(chunk[(len(chunk) - 1) // 2]) for chunk in chunks]


def find_targets(
    ids_by_frame: dict[int, tuple[int, ...]],
    config: TargetConfig,
    sequence_name: str,
    min_track_frames: int = 1,
) -> tuple[list[Target], list[SkippedTarget]]:
    """All targets of a sequence and the groups skipped for lack of sources.

    Args:
        ids_by_frame: visible ids per frame, in frame order (:func:`visible_ids_by_frame`).
        min_track_frames: ids visible in fewer frames are dropped from the group keys and the
            co-visibility counts (:func:`drop_short_tracks`), each drop logged at WARNING;
            1 (the released code) drops nothing.
    """
    original = ids_by_frame
    ids_by_frame, dropped = drop_short_tracks(ids_by_frame, min_track_frames)
    for instance_id, frames in dropped.items():
        log.warning(
            "%s: instance %d visible in only %d frame(s) (%s), fewer than min_track_frames=%d: "
            "dropped from the group keys, not labeled", sequence_name, instance_id, len(frames),
            ", ".join(map(str, frames[:8])) + (", ..." if len(frames) > 8 else ""),
            min_track_frames,
        )
    targets, skipped = [], []
    for group in group_frames(ids_by_frame):
        target_frame = middle(group)
        window = covisibility_window(ids_by_frame, target_frame, config.covisibility)
        if len(window) < config.num_sources:
            skipped.append(SkippedTarget(
                target_frame,
                f"only {len(window)} co-visible source frames (need {config.num_sources})",
            ))
            continue
        targets.append(Target(
            sequence=sequence_name,
            target_frame=target_frame,
            group_frames=group,
            source_frames=tuple(spread_evenly(window, config.num_sources)),
            instance_ids=ids_by_frame[target_frame],
            dropped_ids=tuple(sorted(
                {i for frame in group for i in original[frame]} & set(dropped)
            )),
        ))
    return targets, skipped

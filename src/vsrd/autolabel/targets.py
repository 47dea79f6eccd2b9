"""Target frames and their source frames (supplementary, "Frame sampling").

Pipeline, all on 2D instance masks only (never 3D ground truth):

1. :func:`refine_mask`: keep each instance's largest external contour, filled.
2. :func:`visible_instances`: per frame, the instances of the labeled class whose refined mask
   has area >= ``min_mask_area`` and whose tight box has both sides >= ``min_box_side``.
3. :func:`drop_short_tracks` (off unless ``min_track_frames > 1``): an id visible in fewer
   frames than that (a segmenter glitch: a one-frame blob, a flickering false positive) is
   dropped from every frame's key, so it cannot split a group and cost its other cars their
   labels; the drop is logged at WARNING and listed in the target.
4. :func:`fill_gaps` (off unless ``max_mask_gap > 0``): an id missing in at most that many
   consecutive frames between two frames where it is visible (a missed mask, a small car
   flickering at the visibility threshold) counts as present there, so its flicker cannot split
   the group; logged at WARNING and listed in the target.
5. :func:`group_frames`: consecutive frames with the same tuple of (gap-filled) ids form a group;
   the middle frame of a group is its target (with gaps filled: the frame nearest the middle
   where every key id has a mask, :func:`pick_target`), the others receive the target's boxes by
   the poses.
6. :func:`covisibility_window`: walk forward, then backward from the target while a frame shows
   at least ``eta`` of the target's instances.
7. :func:`spread_evenly`: 16 sources, the middle frame of each of 16 equal chunks of the window.
8. :func:`track_fill_ids` (off unless ``track_fill_window > 0``): an id without a mask in the
   target frame whose masks in the sources bracket the target closely becomes an instance of
   the target anyway (merged into a neighbour there, or missed); logged at WARNING and listed in
   the target.
"""

from __future__ import annotations

import logging
import math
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
        instance_ids: the target's visible instance ids and its track-filled ones, sorted.
        dropped_ids: ids visible in some frame of the group that get no label, sorted: dropped
            from its key as too short-lived (:func:`drop_short_tracks`), or key ids without a
            mask in any frame of the group the target could be (:func:`pick_target`).
        gap_filled_ids: key ids whose mask is missing in some group frames, counted present
            there by :func:`fill_gaps`, sorted; they are labeled (from the target's masks).
        track_filled_ids: ids without a mask in the target frame made instances of the target
            by :func:`track_fill_ids` (in ``instance_ids`` too), sorted; the target view is
            unknown for them.
    """

    sequence: str
    target_frame: int
    group_frames: tuple[int, ...]
    source_frames: tuple[int, ...]
    instance_ids: tuple[int, ...]
    dropped_ids: tuple[int, ...] = ()
    gap_filled_ids: tuple[int, ...] = ()
    track_filled_ids: tuple[int, ...] = ()

    @property
    def view_frames(self) -> tuple[int, ...]:
        """The frames that supervise the optimisation: the target first, then the sources."""
        return (self.target_frame, *self.source_frames)


@dataclass(frozen=True)
class SkippedTarget:
    """A group whose target could not be labeled, and why (for the log)."""

    target_frame: int
    reason: str


@dataclass(frozen=True)
class UprightPieces:
    """Smaller pieces of a split mask kept when they look like the car's own end behind an
    upright occluder (a pole, a tree trunk): :func:`refine_mask`'s second rule (the values
    come from ``RobustConfig.mask_upright_piece_*``, whose defaults are the measured ones;
    fractions of the largest piece's area or height).

    Attributes:
        fraction: a piece of at least this fraction of the largest piece's area counts.
        min_height: its bounding box is at least this fraction of the largest piece's height
            (a car's end is a vertical slice of the car; a neighbour's sliver often is not).
        max_rise: its bottom row is at most this fraction of the largest piece's height above
            the largest piece's bottom row (the car's own end reaches down to about its wheels).
        min_area: it has at least this many pixels (contour area): below it a car's own end and
            a neighbour's fragment left by a low-resolution mask head look alike.
    """

    fraction: float
    min_height: float
    max_rise: float
    min_area: float

    def keeps(self, piece: np.ndarray, largest: np.ndarray) -> bool:
        """Whether contour ``piece`` is kept beside contour ``largest`` (both ``cv2`` contours)."""
        _, top, _, height = cv2.boundingRect(largest)
        _, piece_top, _, piece_height = cv2.boundingRect(piece)
        rise = (top + height) - (piece_top + piece_height)
        area = cv2.contourArea(piece)
        return (area >= max(self.fraction * cv2.contourArea(largest), self.min_area)
                and piece_height >= self.min_height * height and rise <= self.max_rise * height)


def refine_mask(
    mask: np.ndarray, min_piece_fraction: float = 0.0, upright: UprightPieces | None = None,
) -> np.ndarray:
    """The largest external contour of a binary mask, filled (holes closed, specks dropped).

    Args:
        mask: (H, W) bool.
        min_piece_fraction: > 0: every external contour whose area (``cv2.contourArea``,
            pixels) is at least this fraction of the largest one's is kept too, each filled: a
            car split into pieces by a thin occluder (a pole, a tree trunk in front of it) keeps
            all its pieces, so its mask box spans the whole car
            (``RobustConfig.mask_piece_fraction``).
            0: the largest contour only (released code).
        upright: smaller pieces kept too where they pass its shape rules
            (:class:`UprightPieces`); None: none.

    Returns:
        (H, W) bool; all False for an empty mask.
    """
    contours, _ = cv2.findContours(mask.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    refined = np.zeros(mask.shape, dtype=np.uint8)
    if contours:
        largest = max(contours, key=cv2.contourArea)
        floor = min_piece_fraction * cv2.contourArea(largest) if min_piece_fraction > 0 else math.inf
        kept = [c for c in contours if c is largest or cv2.contourArea(c) >= floor
                or (upright is not None and upright.keeps(c, largest))]
        cv2.drawContours(refined, kept, -1, color=1, thickness=cv2.FILLED)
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


def refined_instances(
    sequence: Sequence, frame: int, class_name: str, min_piece_fraction: float = 0.0,
    upright: UprightPieces | None = None,
) -> dict[int, Instance]:
    """Every non-empty refined instance of ``class_name`` in one frame (no size limits); the
    piece rules as :func:`refine_mask`'s."""
    result = {}
    for instance_id, instance in sequence.instances(frame, class_name).items():
        mask = refine_mask(instance.mask, min_piece_fraction, upright)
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


def fill_gaps(
    ids_by_frame: dict[int, tuple[int, ...]], max_gap: int
) -> tuple[dict[int, tuple[int, ...]], dict[int, list[int]]]:
    """Count an id as present in every run of at most ``max_gap`` consecutive frames (in the
    given order) where it is missing between two frames where it is visible.

    Returns:
        ``(filled, gaps)``: the ids per frame with the gaps filled (same frames, same order,
        sorted tuples), and for each id that had a gap filled the frames filled.

    >>> fill_gaps({0: (1, 2), 1: (1,), 2: (1, 2), 3: (1,), 4: (1,), 5: (1,), 6: (1, 2)}, 2)
    ({0: (1, 2), 1: (1, 2), 2: (1, 2), 3: (1,), 4: (1,), 5: (1,), 6: (1, 2)}, {2: [1]})
    """
    frames = list(ids_by_frame)
    filled = {frame: set(ids) for frame, ids in ids_by_frame.items()}
    gaps: dict[int, list[int]] = {}
    if max_gap > 0:
        position = {frame: index for index, frame in enumerate(frames)}
        for instance_id, seen in track_frames(ids_by_frame).items():
            indices = [position[frame] for frame in seen]
            for before, after in zip(indices, indices[1:]):
                if 1 < after - before <= max_gap + 1:
                    for index in range(before + 1, after):
                        filled[frames[index]].add(instance_id)
                        gaps.setdefault(instance_id, []).append(frames[index])
    return {frame: tuple(sorted(ids)) for frame, ids in filled.items()}, gaps


def pick_target(group: tuple[int, ...], key: tuple[int, ...], visible: dict[int, tuple[int, ...]]) -> int:
    """The target frame of a group with key ``key``: the frame nearest the group's middle (the
    earlier one on a tie) where every key id has a mask (``visible``), else where the most do.

    >>> pick_target((0, 1, 2, 3, 4), (1, 2), {0: (1, 2), 1: (1,), 2: (1,), 3: (1, 2), 4: (1, 2)})
    3
    """
    centre = (len(group) - 1) // 2
    order = sorted(range(len(group)), key=lambda index: (abs(index - centre), index))
    present = lambda frame: len(set(key) & set(visible[frame]))  # noqa: E731
    return group[max(order, key=lambda index: (present(group[index]), -order.index(index)))]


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


def track_fill_ids(
    visible: dict[int, tuple[int, ...]],
    target_frame: int,
    source_frames: tuple[int, ...],
    window: int,
    min_views: int,
    any_frame: bool = False,
) -> tuple[int, ...]:
    """Ids without a mask in the target frame that the target's sources bracket: a mask in a
    source frame at most ``window`` frames (positions in ``visible``'s order) before the target
    and one at most ``window`` after it, in at least ``min_views`` source frames in all. With
    ``any_frame`` the bracketing masks may be in any frame of ``visible`` (sources spread far
    apart leave the target's neighbours out); the count is still over the sources.

    >>> visible = {0: (1, 2), 1: (1, 2), 2: (1,), 3: (1, 2), 4: (1,), 5: (1, 3)}
    >>> track_fill_ids(visible, 2, (0, 1, 3, 4, 5), window=1, min_views=2)
    (2,)
    >>> track_fill_ids(visible, 4, (0, 1, 2, 3, 5), window=1, min_views=2)
    ()
    >>> track_fill_ids(visible, 2, (0, 4, 5), window=1, min_views=1), track_fill_ids(
    ...     visible, 2, (0, 4, 5), window=1, min_views=1, any_frame=True)
    ((), (2,))
    """
    if window <= 0:
        return ()
    position = {frame: index for index, frame in enumerate(visible)}
    centre = position[target_frame]
    counted: dict[int, int] = {}
    for frame in source_frames:
        for instance_id in visible[frame]:
            counted[instance_id] = counted.get(instance_id, 0) + 1
    bracketing = visible if any_frame else source_frames
    offsets: dict[int, list[int]] = {}
    for frame in bracketing:
        if 0 < abs(position[frame] - centre) <= window:
            for instance_id in visible[frame]:
                offsets.setdefault(instance_id, []).append(position[frame] - centre)
    return tuple(sorted(
        instance_id for instance_id, count in counted.items()
        if instance_id not in visible[target_frame] and count >= min_views
        and any(o < 0 for o in offsets.get(instance_id, ())) and any(o > 0 for o in offsets.get(instance_id, ()))
    ))


def few_view_sources(
    visible: dict[int, tuple[int, ...]],
    instance_ids: tuple[int, ...],
    source_frames: tuple[int, ...],
    window: list[int],
    min_views: int,
    max_extra: int,
    target_frame: int | None = None,
) -> tuple[int, ...]:
    """Extra source frames for the instances the evenly spread sources barely see (a near car
    seen only in the few frames around the target): per instance in fewer than ``min_views``
    of ``source_frames`` (fewest first), the frames of ``window`` where it has a mask, nearest
    the target first, until it has ``min_views`` or ``max_extra`` frames are added in all.

    Returns the added frames, sorted (none with ``min_views`` 0).

    >>> visible = {0: (1,), 1: (1, 2), 2: (1, 2), 3: (1, 2), 4: (1,), 5: (1,), 6: (1,)}
    >>> few_view_sources(visible, (1, 2), (0, 4, 6), [0, 1, 3, 4, 5, 6], 3, 4, target_frame=2)
    (1, 3)
    """
    if min_views <= 0 or max_extra <= 0:
        return ()
    position = {frame: index for index, frame in enumerate(visible)}
    centre = position[target_frame] if target_frame is not None else 0
    chosen = set(source_frames)
    added: list[int] = []

    def views(instance_id: int) -> int:
        return sum(instance_id in visible[frame] for frame in chosen)

    for instance_id in sorted(instance_ids, key=lambda i: (views(i), i)):
        candidates = sorted((f for f in window if f not in chosen and instance_id in visible[f]),
                            key=lambda f: (abs(position[f] - centre), f))
        for frame in candidates:
            if views(instance_id) >= min_views or len(added) >= max_extra:
                break
            chosen.add(frame)
            added.append(frame)
    return tuple(sorted(added))


def find_targets(
    ids_by_frame: dict[int, tuple[int, ...]],
    config: TargetConfig,
    sequence_name: str,
    min_track_frames: int = 1,
    max_mask_gap: int = 0,
    track_fill_window: int = 0,
    track_fill_min_views: int = 4,
    track_fill_any_frame: bool = False,
    few_view_min_sources: int = 0,
    few_view_max_extra: int = 4,
    min_sources: int = 0,
) -> tuple[list[Target], list[SkippedTarget]]:
    """All targets of a sequence and the groups skipped for lack of sources.

    Args:
        ids_by_frame: visible ids per frame, in frame order (:func:`visible_ids_by_frame`).
        min_track_frames: ids visible in fewer frames are dropped from the group keys and the
            co-visibility counts (:func:`drop_short_tracks`), each drop logged at WARNING;
            1 (the released code) drops nothing.
        max_mask_gap: gaps of up to this many frames in an id's masks are filled for the group
            keys and the co-visibility counts (:func:`fill_gaps`), each logged at WARNING;
            0 (the released code) fills nothing.
        track_fill_window, track_fill_min_views: ids without a mask in a target frame that its
            sources bracket within that many frames, in that many sources, become instances of
            the target (:func:`track_fill_ids`), each logged at WARNING; 0 (the released code)
            adds none. The groups and sources do not change. ``track_fill_any_frame``: the
            bracketing masks may be in any frame (:func:`track_fill_ids`' ``any_frame``).
        few_view_min_sources, few_view_max_extra: instances of the target with a mask in fewer
            than that many sources get extra source frames of the co-visibility window
            (:func:`few_view_sources`, at most ``few_view_max_extra`` per target), logged at
            INFO; 0 (the released code) adds none.
        min_sources: > 0: a group whose co-visibility window has fewer than
            ``config.num_sources`` frames but at least this many is labeled from all of them
            (logged at WARNING) instead of skipped; 0 (the released code): skipped.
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
    visible = ids_by_frame
    ids_by_frame, gaps = fill_gaps(visible, max_mask_gap)
    for instance_id, frames in gaps.items():
        log.warning(
            "%s: instance %d has no mask in %d frame(s) (%s) between frames where it has one: "
            "counted present for the group keys (max_mask_gap=%d)", sequence_name, instance_id,
            len(frames), ", ".join(map(str, frames[:8])) + (", ..." if len(frames) > 8 else ""),
            max_mask_gap,
        )
    targets, skipped = [], []
    for group in group_frames(ids_by_frame):
        key = ids_by_frame[group[0]]
        target_frame = pick_target(group, key, visible)
        missing = sorted(set(key) - set(visible[target_frame]))
        window = covisibility_window(ids_by_frame, target_frame, config.covisibility)
        need = config.num_sources if min_sources <= 0 else min(min_sources, config.num_sources)
        if len(window) < need:
            skipped.append(SkippedTarget(
                target_frame,
                f"only {len(window)} co-visible source frames (need {need})",
            ))
            continue
        if len(window) < config.num_sources:
            log.warning("%s: target %d: only %d co-visible source frames (num_sources=%d): "
                        "labeled from all of them (min_sources=%d)", sequence_name, target_frame,
                        len(window), config.num_sources, min_sources)
        short = {i for frame in group for i in original[frame]} & set(dropped)
        sources = tuple(spread_evenly(window, min(config.num_sources, len(window))))
        filled = track_fill_ids(visible, target_frame, sources, track_fill_window,
                                track_fill_min_views, track_fill_any_frame)
        if set(missing) - set(filled):
            log.warning(
                "%s: group of frames %d..%d: no frame has a mask of every key id; target %d "
                "lacks %s, which get no label", sequence_name, group[0], group[-1], target_frame,
                ", ".join(map(str, sorted(set(missing) - set(filled)))),
            )
        if filled:
            log.warning(
                "%s: target %d: instance(s) %s have no mask in the target frame but masks in "
                "frames within %d frames before and after it: labeled, the target view "
                "unknown for them (track_fill_window=%d)", sequence_name, target_frame,
                ", ".join(map(str, filled)), track_fill_window, track_fill_window,
            )
        instance_ids = tuple(sorted({i for i in key if i in visible[target_frame]} | set(filled)))
        extra = few_view_sources(visible, instance_ids, sources, window, few_view_min_sources,
                                 few_view_max_extra, target_frame)
        if extra:
            log.info("%s: target %d: extra source frames %s for instances seen in fewer than %d "
                     "sources (few_view_min_sources)", sequence_name, target_frame,
                     ", ".join(map(str, extra)), few_view_min_sources)
            sources = tuple(sorted(set(sources) | set(extra)))
        targets.append(Target(
            sequence=sequence_name,
            target_frame=target_frame,
            group_frames=group,
            source_frames=sources,
            instance_ids=instance_ids,
            dropped_ids=tuple(sorted((short | set(missing)) - set(filled))),
            gap_filled_ids=tuple(sorted(
                i for i in key if i not in missing and any(i not in visible[f] for f in group)
            )),
            track_filled_ids=filled,
        ))
    return targets, skipped

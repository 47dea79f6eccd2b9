"""Track repair before planning (issue 12): a tracker's id switch relinked to the track it
broke, and a neighbour merged into a nearer car's mask split off again.

An off-the-shelf tracker sometimes gives a car a new id from some frame on (an id switch). The
released target rules then see two cars: the old id ends, a new one starts in the same place.
Each half supervises only its own frames, and worse, in the frames of the other half the car's
pixels belong to no target instance, so its silhouette there says "no car here".

:func:`relinked_ids` finds such switches on the 2D masks alone: an id whose track *starts*
within ``max_gap`` frames after another id's track *ends*, with their boxes (last of the old,
first of the new) overlapping by at least ``min_iou``, continues that track (the best overlap
wins; each old track takes at most one continuation). :func:`relink_sequence` renames the new
ids to the old ones in every frame the Sequence decodes, so planning (group keys,
co-visibility) and the views read one track. The two ids never share a frame, so the renaming
cannot collide. Off unless ``RobustConfig.relink_max_gap > 0``.

A segmenter also merges touching cars: in some frame the farther car's pixels come out under
the nearer car's id, so the far car has no mask there (a gap in its track) and the near car's
mask is too large (it pulls the near car's box, and in a target frame it costs the far car its
label). :func:`merge_repairs` finds such frames on the boxes alone: id ``B`` missing in frame
``f`` with boxes within ``max_gap`` frames before and after (interpolated linearly to ``f``), and
an id ``A`` present at ``f`` (and at its own neighbouring frames) whose box at ``f`` covers at
least ``min_cover`` of ``B``'s interpolated box and has grown beyond its own interpolated box.
The repair gives ``B`` back the pixels of ``A``'s mask inside ``B``'s interpolated box and
outside ``A``'s (the near car hides the far one where they overlap). Off unless
``RobustConfig.merge_max_gap > 0``.

A segmenter also cuts a car in two now and then: one half keeps the id, the other comes out
under a new id in that frame only. :func:`split_repairs` joins such a piece (an id of at most
two frames) back to the car whose box, joined with the piece's, matches that car's box
interpolated from its neighbouring frames. Off unless ``RobustConfig.split_max_gap > 0``.

Pixels; frames in the sequence's order.
"""

from __future__ import annotations

import dataclasses
import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from vsrd.data.sequence import Sequence, read_instance_png

log = logging.getLogger(__name__)

Box = tuple[float, float, float, float]


def box_iou(a: Box, b: Box) -> float:
    """IoU of two ``(x1, y1, x2, y2)`` pixel boxes (inclusive pixel centres, as ``box2d``).

    >>> box_iou((0, 0, 9, 9), (5, 0, 14, 9))
    0.3333333333333333
    """
    w = min(a[2], b[2]) - max(a[0], b[0]) + 1
    h = min(a[3], b[3]) - max(a[1], b[1]) + 1
    if w <= 0 or h <= 0:
        return 0.0
    area = lambda box: (box[2] - box[0] + 1) * (box[3] - box[1] + 1)  # noqa: E731
    return float(w * h / (area(a) + area(b) - w * h))


def _tracks_by_index(boxes_by_frame: dict[int, dict[int, Box]]) -> dict[int, dict[int, Box]]:
    """Per id, its box at each frame *index* (position in ``boxes_by_frame``'s order).

    >>> _tracks_by_index({5: {1: (0, 0, 9, 9)}, 7: {1: (1, 0, 10, 9), 2: (0, 0, 3, 3)}})
    {1: {0: (0, 0, 9, 9), 1: (1, 0, 10, 9)}, 2: {1: (0, 0, 3, 3)}}
    """
    tracks: dict[int, dict[int, Box]] = {}
    for index, boxes in enumerate(boxes_by_frame.values()):
        for instance_id, box in boxes.items():
            tracks.setdefault(instance_id, {})[index] = box
    return tracks


def relinked_ids(
    boxes_by_frame: dict[int, dict[int, Box]], max_gap: int, min_iou: float, min_frames: int = 2
) -> dict[int, int]:
    """``{new id: old id}`` of the id switches found (module docstring); chains resolve to the
    first id of the track. ``boxes_by_frame``: per frame (in order), the box of each id there.
    Both tracks must span at least ``min_frames`` frames (a one-frame split half or false blob
    is no track to continue).

    >>> relinked_ids({0: {1: (0, 0, 9, 9)}, 1: {1: (1, 0, 10, 9)}, 2: {7: (2, 0, 11, 9)},
    ...               3: {7: (3, 0, 12, 9)}}, max_gap=1, min_iou=0.5)
    {7: 1}
    """
    if max_gap <= 0:
        return {}
    order = list(boxes_by_frame)
    first: dict[int, int] = {}
    last: dict[int, int] = {}
    counts: dict[int, int] = {}
    for index, frame in enumerate(order):
        for instance_id in boxes_by_frame[frame]:
            first.setdefault(instance_id, index)
            last[instance_id] = index
            counts[instance_id] = counts.get(instance_id, 0) + 1
    long = {i for i, count in counts.items() if count >= min_frames}
    first = {i: v for i, v in first.items() if i in long}
    last = {i: v for i, v in last.items() if i in long}
    candidates = []
    for new, start in first.items():
        if start == 0:
            continue
        new_box = boxes_by_frame[order[start]][new]
        for old, end in last.items():
            if old == new or not (start - 1 - max_gap <= end <= start - 1):
                continue
            iou = box_iou(boxes_by_frame[order[end]][old], new_box)
            if iou >= min_iou:
                candidates.append((iou, new, old))
    links: dict[int, int] = {}
    taken: set[int] = set()
    for iou, new, old in sorted(candidates, reverse=True):
        if new in links or old in taken:
            continue
        links[new] = old
        taken.add(old)
    resolved = {}
    for new in links:
        root = links[new]
        while root in links:
            root = links[root]
        resolved[new] = root
    return dict(sorted(resolved.items()))


def _interpolated(track: dict[int, Box], index: int, max_gap: int) -> Box | None:
    """The box of a track at position ``index`` (absent there) interpolated linearly between its
    nearest boxes within ``max_gap`` positions before and after; None without both."""
    before = [i for i in track if index - max_gap <= i < index]
    after = [i for i in track if index < i <= index + max_gap]
    if not before or not after:
        return None
    lo, hi = max(before), min(after)
    t = (index - lo) / (hi - lo)
    return tuple(float(a + t * (b - a)) for a, b in zip(track[lo], track[hi]))


def _cover(box: Box, by: Box) -> float:
    """Share of ``box``'s area inside ``by`` (inclusive pixel boxes)."""
    w = min(box[2], by[2]) - max(box[0], by[0]) + 1
    h = min(box[3], by[3]) - max(box[1], by[1]) + 1
    if w <= 0 or h <= 0:
        return 0.0
    return float(w * h / ((box[2] - box[0] + 1) * (box[3] - box[1] + 1)))


def merge_repairs(
    boxes_by_frame: dict[int, dict[int, Box]], max_gap: int, min_cover: float = 0.6,
    min_growth: float = 1.2,
) -> dict[int, tuple[tuple[int, int, Box, Box], ...]]:
    """Per frame, the merges found (module docstring): ``(A, B, B's interpolated box, A's
    interpolated box)``, A the id whose mask took B's pixels. ``min_growth``: A's box at the
    frame must have at least this area ratio to A's own interpolated box.

    >>> boxes = {0: {1: (0, 0, 9, 9), 2: (10, 0, 19, 9)}, 1: {1: (0, 0, 19, 9)},
    ...          2: {1: (0, 0, 9, 9), 2: (10, 0, 19, 9)}}
    >>> merge_repairs(boxes, max_gap=1)
    {1: ((1, 2, (10.0, 0.0, 19.0, 9.0), (0.0, 0.0, 9.0, 9.0)),)}
    """
    if max_gap <= 0:
        return {}
    order, tracks = list(boxes_by_frame), _tracks_by_index(boxes_by_frame)
    area = lambda box: (box[2] - box[0] + 1) * (box[3] - box[1] + 1)  # noqa: E731
    repairs: dict[int, list] = {}
    for index, frame in enumerate(order):
        present = boxes_by_frame[frame]
        for absorbed, track in tracks.items():
            if index in track:
                continue
            lost = _interpolated(track, index, max_gap)
            if lost is None:
                continue
            best = None
            for absorber, box in present.items():
                own = _interpolated({i: b for i, b in tracks[absorber].items() if i != index},
                                    index, max_gap)
                if own is None or area(box) < min_growth * area(own):
                    continue
                cover = _cover(lost, box)
                if cover >= min_cover and (best is None or cover > best[0]):
                    best = (cover, absorber, own)
            if best is not None:
                repairs.setdefault(frame, []).append((best[1], absorbed, lost, best[2]))
    return {frame: tuple(items) for frame, items in repairs.items()}


def split_repairs(
    boxes_by_frame: dict[int, dict[int, Box]], max_gap: int, max_piece_frames: int = 2,
    min_iou: float = 0.6,
) -> dict[int, tuple[tuple[int, int], ...]]:
    """Per frame, the split halves found: ``(piece, car)``: an id seen in at most
    ``max_piece_frames`` frames (a piece, not a track) whose box joined to the box of a car
    ``car`` at that frame matches ``car``'s box interpolated from its frames within ``max_gap``
    (IoU >= ``min_iou``) better than ``car``'s own box there does; each piece joins one car.

    >>> boxes = {0: {1: (0, 0, 19, 9)}, 1: {1: (0, 0, 9, 9), 9: (10, 0, 19, 9)},
    ...          2: {1: (0, 0, 19, 9)}}
    >>> split_repairs(boxes, max_gap=1)
    {1: ((9, 1),)}
    """
    if max_gap <= 0:
        return {}
    order, tracks = list(boxes_by_frame), _tracks_by_index(boxes_by_frame)
    pieces = {i for i, track in tracks.items() if len(track) <= max_piece_frames}
    repairs: dict[int, list] = {}
    for index, frame in enumerate(order):
        present = boxes_by_frame[frame]
        for piece in sorted(pieces & set(present)):
            best = None
            for car, box in present.items():
                if car in pieces:
                    continue
                own = _interpolated({i: b for i, b in tracks[car].items() if i != index},
                                    index, max_gap)
                if own is None:
                    continue
                joined = (min(box[0], present[piece][0]), min(box[1], present[piece][1]),
                          max(box[2], present[piece][2]), max(box[3], present[piece][3]))
                iou = box_iou(joined, own)
                if iou >= min_iou and iou > box_iou(box, own) and (best is None or iou > best[0]):
                    best = (iou, car)
            if best is not None:
                repairs.setdefault(frame, []).append((piece, best[1]))
    return {frame: tuple(items) for frame, items in repairs.items()}


def _inside(shape: tuple[int, int], box: Box) -> np.ndarray:
    """(H, W) bool: pixels whose centres lie in ``box`` (inclusive, rounded outward)."""
    inside = np.zeros(shape, dtype=bool)
    x1, y1 = max(int(np.floor(box[0])), 0), max(int(np.floor(box[1])), 0)
    x2, y2 = min(int(np.ceil(box[2])), shape[1] - 1), min(int(np.ceil(box[3])), shape[0] - 1)
    if x2 >= x1 and y2 >= y1:
        inside[y1:y2 + 1, x1:x2 + 1] = True
    return inside


@dataclass(frozen=True)
class RenamedIds:
    """An instance decoder that renames ids after the sequence's own decoder: hashable (the
    sequence's decoded-map cache keys on it)."""

    base: object
    renames: tuple[tuple[int, int], ...]
    repairs: tuple[tuple[str, tuple[tuple[int, int, Box, Box], ...]], ...] = ()
    """Per instance-map path, the merges to split (:func:`merge_repairs`), after renaming."""
    joins: tuple[tuple[str, tuple[tuple[int, int], ...]], ...] = ()
    """Per instance-map path, the split pieces to join back to their car (:func:`split_repairs`)."""

    def decode_frame(self, path: Path, image_size: tuple[int, int]) -> tuple[np.ndarray, dict[int, str]]:
        decode_frame = getattr(self.base, "decode_frame", None)
        if decode_frame is not None:
            ids, classes = decode_frame(path, image_size)
        else:
            ids, classes = self.base(read_instance_png(path, image_size))
        ids, classes = ids.copy(), dict(classes)
        for new, old in self.renames:
            if new in classes and old not in classes:
                ids[ids == new] = old
                classes[old] = classes.pop(new)
        for piece, car in dict(self.joins).get(str(path), ()):
            if piece in classes and car in classes:
                ids[ids == piece] = car
                classes.pop(piece)
        for absorber, absorbed, lost, own in dict(self.repairs).get(str(path), ()):
            if absorbed in classes or absorber not in classes:
                continue
            give = (ids == absorber) & _inside(ids.shape, lost) & ~_inside(ids.shape, own)
            if give.any():
                ids[give] = absorbed
                classes[absorbed] = classes[absorber]
        return ids, classes

    def __call__(self, raw: np.ndarray) -> tuple[np.ndarray, dict[int, str]]:
        raise TypeError("RenamedIds decodes whole frames (decode_frame)")


_LINKS: dict[tuple, tuple[dict[int, int], dict, dict]] = {}
"""(links, split joins, merge repairs) by (sequence name, instance-map paths, decoder, class,
options): computed once per sequence."""


def relink_sequence(
    sequence: Sequence, class_name: str, max_gap: int, min_iou: float, merge_max_gap: int = 0,
    split_max_gap: int = 0,
) -> Sequence:
    """``sequence`` with the id switches of ``class_name`` relinked (:func:`relinked_ids`, on
    the raw masks' boxes), then, with ``split_max_gap``, split pieces joined back to their car
    (:func:`split_repairs`) and, with ``merge_max_gap``, merged neighbours split
    (:func:`merge_repairs`), each logged at WARNING; ``sequence`` itself when both are off or
    find nothing. Computed once per sequence (cached on its frames' instance-map paths)."""
    if (max(max_gap, merge_max_gap, split_max_gap) <= 0
            or isinstance(sequence.decode_instances, RenamedIds)):
        return sequence
    key = (sequence.name, tuple(str(frame.instance_path) for frame in sequence.frames),
           sequence.decode_instances, class_name, max_gap, min_iou, merge_max_gap, split_max_gap)
    if key not in _LINKS:
        boxes = {frame: {i: inst.box2d for i, inst in sequence.instances(frame, class_name).items()}
                 for frame in sequence.frame_indices}
        links = relinked_ids(boxes, max_gap, min_iou)
        renamed = {frame: {links.get(i, i): box for i, box in row.items()}
                   for frame, row in boxes.items()}
        joins = split_repairs(renamed, split_max_gap)
        for frame, items in joins.items():
            row = renamed[frame]
            for piece, car in items:
                a, b = row.pop(piece), row[car]
                row[car] = (min(a[0], b[0]), min(a[1], b[1]), max(a[2], b[2]), max(a[3], b[3]))
        repairs = merge_repairs(renamed, merge_max_gap)
        _LINKS[key] = (links, joins, repairs)
    links, joins, repairs = _LINKS[key]
    if not links and not repairs and not joins:
        return sequence
    for new, old in links.items():
        log.warning("%s: instance %d starts where instance %d ended (an id switch): read as %d "
                    "(relink_max_gap=%d)", sequence.name, new, old, old, max_gap)
    for frame, items in repairs.items():
        log.warning("%s: frame %d: %s (merged neighbours split, merge_max_gap=%d)", sequence.name,
                    frame, ", ".join(f"instance {b} taken back from {a}" for a, b, _, _ in items),
                    merge_max_gap)
    for frame, items in joins.items():
        log.warning("%s: frame %d: %s (split_max_gap=%d)", sequence.name, frame,
                    ", ".join(f"piece {p} joined back to instance {c}" for p, c in items),
                    split_max_gap)
    paths = {frame.index: str(frame.instance_path) for frame in sequence.frames}
    return dataclasses.replace(sequence, decode_instances=RenamedIds(
        sequence.decode_instances, tuple(links.items()),
        tuple((paths[frame], items) for frame, items in repairs.items()),
        tuple((paths[frame], items) for frame, items in joins.items())))

"""A parked car labeled in the frames where the segmenter merged it into a neighbour's mask.

A segmenter that merges two touching cars gives the farther one's pixels to the nearer one's
id: the far car has no mask of its own in that frame, so no group holds it there and it goes
unlabeled, however well its fused box (:mod:`vsrd.autolabel.track_fusion`) is known from the
frames where it was seen alone (bench/autolabel_robust.md: 7-14 Easy car-frames a noise draw
unlabeled on the bench street, 1 on exact data). Filling every frame of the car's track labels it behind nearer
cars as well, where it is hidden and no ground truth holds it; a 2D box test cannot tell the
two apart, since a nearer car's box covers the far car in both.

The masks can: where the far car is hidden, the nearer car's mask lies within the nearer car's
own box; where it was merged, the far car's visible pixels lie *outside* every nearer label's
2D box and still carry a nearer car's id. :func:`merged_share` measures that, and
:func:`merged_fill_labels` adds the fused box to each labeled frame where the car has no mask
and label of its own, its projected 2D box lies in good part outside the nearer labels'
boxes, and that part is mostly those nearer cars' mask pixels. With
``RobustConfig.track_fusion_merged_fill`` 0 (the default: the paper labels a car only where its
mask is) nothing is added; ``robust`` uses 0.5 (segmenter + pose, five noise draws: static Easy
BEV@0.5 89.9 -> 90.8, exact data unchanged). A label added is only as good as the fused box.

Boxes (x1, y1, x2, y2) pixels; depths metres along the camera's z axis.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from vsrd.data.kitti_labels import KittiObject

MIN_UNEXPLAINED = 0.25
"""The least share of a car's projected 2D box outside the nearer labels' boxes: below it the
car is behind them (hidden, or seen too little to tell)."""


def merged_share(
    box: tuple[float, float, float, float],
    nearer: list[tuple[float, float, float, float]],
    ids: np.ndarray,
    nearer_ids: list[int],
    margin_px: float = 2.0,
) -> tuple[float, float]:
    """How much of ``box`` no nearer label explains, and how much of that the nearer cars'
    masks cover.

    Args:
        box: the car's projected 2D box (clipped to the image), pixels.
        nearer: 2D boxes of the labels nearer to the camera in the same frame, each grown by
            ``margin_px`` before use.
        ids: (H, W) int instance ids of the frame (0 = none).
        nearer_ids: the instance ids of those nearer labels: their mask pixels are the ones
            counted as covering.

    Returns:
        ``(unexplained, covered)``: the share of the box's pixels outside every nearer box, and
        the share of those that belong to a nearer car's mask (0 where there are none).

    >>> ids = np.zeros((10, 20), int); ids[2:8, 0:16] = 1             # a mask holding two cars
    >>> merged_share((8, 2, 16, 8), [(0, 2, 8, 8)], ids, [1], margin_px=0)   # far car merged in
    (1.0, 1.0)
    >>> merged_share((8, 2, 16, 8), [(0, 2, 8, 8)], ids, [1])         # 2 of its 8 columns in the margin
    (0.75, 1.0)
    >>> ids[2:8, 8:16] = 0                                            # far car hidden instead
    >>> merged_share((4, 2, 8, 8), [(0, 2, 8, 8)], ids, [1])
    (0.0, 0.0)
    """
    height, width = ids.shape
    x1, y1 = max(int(np.floor(box[0])), 0), max(int(np.floor(box[1])), 0)
    x2, y2 = min(int(np.ceil(box[2])), width), min(int(np.ceil(box[3])), height)
    if x2 <= x1 or y2 <= y1:
        return 0.0, 0.0
    free = np.ones((y2 - y1, x2 - x1), dtype=bool)
    for nx1, ny1, nx2, ny2 in nearer:
        ax1, ay1 = max(int(np.floor(nx1 - margin_px)) - x1, 0), max(int(np.floor(ny1 - margin_px)) - y1, 0)
        ax2, ay2 = int(np.ceil(nx2 + margin_px)) - x1, int(np.ceil(ny2 + margin_px)) - y1
        if ax2 > 0 and ay2 > 0:
            free[ay1:max(ay2, 0), ax1:max(ax2, 0)] = False
    unexplained = int(free.sum())
    if unexplained == 0:
        return 0.0, 0.0
    covered = int(np.isin(ids[y1:y2, x1:x2][free], nearer_ids).sum())
    return unexplained / free.size, covered / unexplained


def present_ids(ids: np.ndarray) -> set[int]:
    """The values of an (H, W) id map (a count per value: many times faster than sorting).

    >>> sorted(present_ids(np.array([[0, 26003], [26003, 7]])))
    [0, 7, 26003]
    """
    if ids.size == 0:
        return set()
    if ids.min() < 0 or ids.max() > 10_000_000:
        return set(np.unique(ids).tolist())
    return set(np.flatnonzero(np.bincount(ids.ravel())).tolist())


CarriedLabel = Callable[[int, int], KittiObject | None]
"""``(instance_id, frame) -> label``: a fused car's box carried into a frame (None where it does
not project into it)."""


def merged_fill_labels(
    labels: dict[int, list[tuple[int, KittiObject]]],
    fused_ids: list[int],
    carried: CarriedLabel,
    frame_masks: Callable[[int], np.ndarray],
    min_covered: float,
    min_height_px: float = 0.0,
) -> dict[int, list[int]]:
    """Add fused parked cars to the labeled frames where their masks were merged into a
    neighbour's (``labels`` is changed in place); returns the instances added, by frame.

    Args:
        labels: per labeled frame, ``(instance_id, label)`` of its labels.
        fused_ids: the parked instances with a fused box.
        carried: the fused box's label in a frame (:data:`CarriedLabel`).
        frame_masks: ``frame -> ids``: the frame's (H, W) int instance ids (0 = none), as the
            targets were planned on (tracks repaired).
        min_covered: the least share of the unexplained part of the box that must be car
            pixels (:func:`merged_share`); the unexplained part must be at least
            :data:`MIN_UNEXPLAINED` of the box.
        min_height_px: the least 2D box height of a label added.
    """
    added: dict[int, list[int]] = {}
    for frame in sorted(labels):
        present = {instance for instance, _ in labels[frame]}
        candidates = [i for i in fused_ids if i not in present]
        if not candidates:
            continue
        carried_here = {}
        for instance in candidates:
            label = carried(instance, frame)
            if label is not None and label.box2d[3] - label.box2d[1] >= min_height_px:
                carried_here[instance] = label
        if not carried_here:
            continue
        ids = frame_masks(frame)
        with_mask = present_ids(ids)
        for instance, label in carried_here.items():
            if instance in with_mask:
                continue
            nearer = [(i, other) for i, other in labels[frame] if other.location[2] < label.location[2]]
            if not nearer:
                continue
            unexplained, covered = merged_share(label.box2d, [other.box2d for _, other in nearer],
                                                ids, [i for i, _ in nearer])
            if unexplained >= MIN_UNEXPLAINED and covered >= min_covered:
                added.setdefault(frame, []).append(instance)
        for instance in added.get(frame, []):
            labels[frame].append((instance, carried_here[instance]))
    return added

"""Exact IoU of axis-aligned 2D boxes and of yaw-only 3D boxes (bird's-eye view and 3D), in numpy.

All functions are elementwise with numpy broadcasting: ``iou_3d(a[:, None], b[None, :])`` gives
the (A, B) matrix. Nothing loops in Python over pairs.

Box conventions (see :mod:`vsrd.conventions`):

- 2D box: ``(x1, y1, x2, y2)`` in pixels; area = ``(x2 - x1) * (y2 - y1)`` (no ``+1``, as the KITTI
  devkit).
- 3D box: ``(cx, cy, cz, length, height, width, yaw)``: centre in the camera frame (metres), size
  along the box's local (x, y, z), yaw about the camera y axis (radians). The bird's-eye view is
  the camera x-z plane; the footprint is the rectangle ``centre + a * (cos yaw, -sin yaw) +
  b * (sin yaw, cos yaw)`` in (x, z) with ``|a| <= length / 2``, ``|b| <= width / 2``.

The BEV overlap clips one footprint by the four closed half-planes of the other
(Sutherland-Hodgman, vectorised over pairs). Closed half-planes make identical boxes overlap
fully (IoU 1) and touching boxes overlap with zero area (IoU 0); both are exact.
"""

from __future__ import annotations

import numpy as np
from jaxtyping import Float

BOX3D_COLUMNS = ("cx", "cy", "cz", "length", "height", "width", "yaw")
"""Column order of the 3D boxes taken by :func:`bev_iou` and :func:`iou_3d`."""


def iou_2d(
    boxes_a: Float[np.ndarray, "*batch_a 4"], boxes_b: Float[np.ndarray, "*batch_b 4"]
) -> Float[np.ndarray, "*batch"]:
    """IoU of axis-aligned boxes ``(x1, y1, x2, y2)`` (pixels), broadcast over leading dims.

    Example: ``(0, 0, 2, 2)`` and ``(1, 0, 3, 2)`` overlap by 2 of a union of 6: IoU 1/3.
    """
    a, b = np.asarray(boxes_a, dtype=np.float64), np.asarray(boxes_b, dtype=np.float64)
    width = np.minimum(a[..., 2], b[..., 2]) - np.maximum(a[..., 0], b[..., 0])
    height = np.minimum(a[..., 3], b[..., 3]) - np.maximum(a[..., 1], b[..., 1])
    intersection = np.clip(width, 0, None) * np.clip(height, 0, None)
    area_a = (a[..., 2] - a[..., 0]) * (a[..., 3] - a[..., 1])
    area_b = (b[..., 2] - b[..., 0]) * (b[..., 3] - b[..., 1])
    return _safe_ratio(intersection, area_a + area_b - intersection)


def footprint_corners(boxes: Float[np.ndarray, "*batch 7"]) -> Float[np.ndarray, "*batch 4 2"]:
    """Bird's-eye-view corners ``(x, z)`` (metres) of 3D boxes, counter-clockwise in (x, z).

    Order: local (+x, +z), (-x, +z), (-x, -z), (+x, -z), i.e. positive orientation in the (x, z)
    coordinate plane (shoelace area > 0).
    """
    boxes = np.asarray(boxes, dtype=np.float64)
    cos, sin = np.cos(boxes[..., 6]), np.sin(boxes[..., 6])
    half_length, half_width = boxes[..., 3] / 2, boxes[..., 5] / 2
    signs = np.array([[1.0, 1.0], [-1.0, 1.0], [-1.0, -1.0], [1.0, -1.0]])
    a = signs[:, 0] * half_length[..., None]
    b = signs[:, 1] * half_width[..., None]
    x = boxes[..., 0, None] + a * cos[..., None] + b * sin[..., None]
    z = boxes[..., 2, None] - a * sin[..., None] + b * cos[..., None]
    return np.stack([x, z], axis=-1)


def bev_intersection_area(
    boxes_a: Float[np.ndarray, "*batch_a 7"], boxes_b: Float[np.ndarray, "*batch_b 7"]
) -> Float[np.ndarray, "*batch"]:
    """Exact area (m^2) of the intersection of the boxes' footprints in the camera x-z plane."""
    return _bev_areas(boxes_a, boxes_b)[0]


def bev_iou(
    boxes_a: Float[np.ndarray, "*batch_a 7"], boxes_b: Float[np.ndarray, "*batch_b 7"]
) -> Float[np.ndarray, "*batch"]:
    """IoU of the boxes' footprints in the camera x-z plane (exact rotated-rectangle overlap)."""
    intersection, area_a, area_b = _bev_areas(boxes_a, boxes_b)
    return _safe_ratio(intersection, area_a + area_b - intersection)


def iou_3d(
    boxes_a: Float[np.ndarray, "*batch_a 7"], boxes_b: Float[np.ndarray, "*batch_b 7"]
) -> Float[np.ndarray, "*batch"]:
    """3D IoU of yaw-only boxes: BEV intersection area times the overlap along the camera y axis."""
    return bev_and_3d_iou(boxes_a, boxes_b)[1]


def bev_and_3d_iou(
    boxes_a: Float[np.ndarray, "*batch_a 7"], boxes_b: Float[np.ndarray, "*batch_b 7"]
) -> tuple[Float[np.ndarray, "*batch"], Float[np.ndarray, "*batch"]]:
    """(:func:`bev_iou`, :func:`iou_3d`) at the cost of one footprint intersection."""
    a, b = np.asarray(boxes_a, dtype=np.float64), np.asarray(boxes_b, dtype=np.float64)
    top_a, bottom_a = a[..., 1] - a[..., 4] / 2, a[..., 1] + a[..., 4] / 2
    top_b, bottom_b = b[..., 1] - b[..., 4] / 2, b[..., 1] + b[..., 4] / 2
    vertical_overlap = np.clip(np.minimum(bottom_a, bottom_b) - np.maximum(top_a, top_b), 0, None)
    area_intersection, area_a, area_b = _bev_areas(a, b)
    intersection = area_intersection * vertical_overlap
    volume_a = area_a * (bottom_a - top_a)
    volume_b = area_b * (bottom_b - top_b)
    bev = _safe_ratio(area_intersection, area_a + area_b - area_intersection)
    return bev, _safe_ratio(intersection, volume_a + volume_b - intersection)


def _bev_areas(
    boxes_a: np.ndarray, boxes_b: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Footprint intersection area and the two footprint areas (m^2), broadcast over pairs.

    The areas come from the same shoelace sum as the intersection, so a box clipped by itself
    (every vertex kept, none added) gives exactly its own area: identical boxes have IoU 1.
    """
    a, b = np.broadcast_arrays(
        np.asarray(boxes_a, dtype=np.float64), np.asarray(boxes_b, dtype=np.float64)
    )
    batch_shape = a.shape[:-1]
    a, b = a.reshape(-1, 7).copy(), b.reshape(-1, 7).copy()
    # Work relative to the first box's centre: far-away boxes keep full precision.
    origin = a[:, [0, 2]].copy()
    a[:, [0, 2]] -= origin
    b[:, [0, 2]] -= origin
    polygon, clipper = footprint_corners(a), footprint_corners(b)
    four = np.full(len(a), 4)
    area_a, area_b = _polygon_area(polygon, four), _polygon_area(clipper, four)
    # Only pairs whose circumscribed circles meet can overlap; clip just those.
    reach = (np.hypot(a[:, 3], a[:, 5]) + np.hypot(b[:, 3], b[:, 5])) / 2
    near = np.hypot(b[:, 0], b[:, 2]) <= reach
    polygon, clipper, count = polygon[near], clipper[near], four[near]
    for edge in range(4):
        start, end = clipper[:, edge], clipper[:, (edge + 1) % 4]
        polygon, count = _clip_by_half_plane(polygon, count, start, end)
    intersection = np.zeros(len(a))
    intersection[near] = np.minimum(
        _polygon_area(polygon, count), np.minimum(area_a[near], area_b[near])
    )
    return tuple(value.reshape(batch_shape) for value in (intersection, area_a, area_b))


def _safe_ratio(intersection, union) -> np.ndarray:
    """``intersection / union`` clipped to [0, 1]; 0 where the union is empty (always an array,
    0-d for single boxes)."""
    positive = np.asarray(union) > 0
    ratio = np.divide(intersection, np.where(positive, union, 1.0))
    return np.asarray(np.clip(np.where(positive, ratio, 0.0), 0.0, 1.0))


def _clip_by_half_plane(
    polygon: np.ndarray, count: np.ndarray, start: np.ndarray, end: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """One Sutherland-Hodgman step, vectorised over P polygons.

    Args:
        polygon: (P, M, 2) vertices, the first ``count[p]`` of row p valid, in cyclic order.
        count: (P,) number of valid vertices.
        start, end: (P, 2) a directed edge; the kept side is the closed half-plane on its left.

    Returns:
        The clipped polygons (P, M', 2) and their vertex counts (P,). M' is the largest count, so
        no vertex is ever dropped for lack of room.
    """
    pairs, slots = polygon.shape[:2]
    if slots == 0:
        return polygon, count
    direction = end - start
    offset = polygon - start[:, None, :]
    side = direction[:, None, 0] * offset[..., 1] - direction[:, None, 1] * offset[..., 0]
    index = np.arange(slots)
    valid = index[None, :] < count[:, None]
    previous = np.where(index[None, :] == 0, count[:, None] - 1, index[None, :] - 1)
    previous = np.clip(previous, 0, None)
    previous_side = np.take_along_axis(side, previous, axis=1)
    previous_vertex = np.take_along_axis(polygon, previous[..., None], axis=1)
    inside, previous_inside = side >= 0, previous_side >= 0
    crossing = valid & (inside != previous_inside)
    denominator = np.where(crossing, previous_side - side, 1.0)
    fraction = (previous_side / denominator)[..., None]
    crossing_point = previous_vertex + fraction * (polygon - previous_vertex)
    # Per vertex: the crossing of the incoming edge (if any), then the vertex itself (if kept).
    candidates = np.stack([crossing_point, polygon], axis=2).reshape(pairs, 2 * slots, 2)
    emitted = np.stack([crossing, valid & inside], axis=2).reshape(pairs, 2 * slots)
    new_count = emitted.sum(axis=1)
    position = np.cumsum(emitted, axis=1) - 1
    clipped = np.zeros((pairs, max(int(new_count.max(initial=0)), 1), 2))
    rows = np.broadcast_to(np.arange(pairs)[:, None], emitted.shape)
    clipped[rows[emitted], position[emitted]] = candidates[emitted]
    return clipped, new_count


def _polygon_area(polygon: np.ndarray, count: np.ndarray) -> np.ndarray:
    """Shoelace area of (P, M, 2) polygons with ``count`` valid vertices (0 below 3 vertices)."""
    slots = polygon.shape[1]
    index = np.arange(slots)
    following = np.where(index[None, :] + 1 >= count[:, None], 0, index[None, :] + 1)
    next_vertex = np.take_along_axis(polygon, following[..., None], axis=1)
    cross = polygon[..., 0] * next_vertex[..., 1] - polygon[..., 1] * next_vertex[..., 0]
    cross = np.where(index[None, :] < count[:, None], cross, 0.0)
    return np.where(count >= 3, np.abs(cross.sum(axis=1)) / 2, 0.0)

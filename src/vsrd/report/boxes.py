"""Boxes as the pictures see them, and their 3D edges clipped at the near plane and projected.

Convention: camera frame (x right, y down, z forward), metres, radians, pixels; see
:mod:`vsrd.conventions`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from vsrd.conventions import BOX_EDGES, FRONT_CORNERS
from vsrd.data.kitti_labels import KittiObject
from vsrd.data.sequence import CameraBox
from vsrd.geometry import box_corners

FRONT_DIAGONALS: tuple[tuple[int, int], ...] = (
    (FRONT_CORNERS[0], FRONT_CORNERS[2]),
    (FRONT_CORNERS[1], FRONT_CORNERS[3]),
)
"""The two diagonals of the front (heading) face: drawn as a cross to mark the heading."""


@dataclass(frozen=True)
class DrawnBox:
    """A yaw-only 3D box to draw.

    Attributes:
        centre: (3,) box centre, metres (camera frame unless a caller says otherwise).
        size_lhw: (3,) length, height, width along local (x, y, z), metres.
        yaw: rotation about the y axis, radians (KITTI's ``R_y``).
        score: confidence or detection score in [0, 1]; None for ground truth.
        instance_id: instance the box belongs to, when known.
    """

    centre: np.ndarray
    size_lhw: np.ndarray
    yaw: float
    score: float | None = None
    instance_id: int | None = None

    def corners(self) -> np.ndarray:
        """(8, 3) corners in :data:`vsrd.conventions.CORNER_SIGNS` order."""
        corners = box_corners(
            torch.as_tensor(np.asarray(self.centre, dtype=np.float64)),
            torch.as_tensor(np.asarray(self.size_lhw, dtype=np.float64)),
            torch.tensor(float(self.yaw), dtype=torch.float64),
        )
        return corners.numpy()


def box_from_kitti(obj: KittiObject) -> DrawnBox:
    """A KITTI label line (bottom-centre location, h w l) as a drawable box."""
    return DrawnBox(
        centre=np.array(obj.centre, dtype=np.float64),
        size_lhw=np.array(obj.size_lhw, dtype=np.float64),
        yaw=float(obj.rotation_y),
        score=obj.score,
    )


def box_from_camera_box(box: CameraBox) -> DrawnBox:
    """A ground-truth box in a frame's camera as a drawable box (no score)."""
    return DrawnBox(
        centre=np.asarray(box.centre, dtype=np.float64),
        size_lhw=np.asarray(box.size_lhw, dtype=np.float64),
        yaw=float(box.yaw),
        instance_id=box.instance_id,
    )


def clip_segments_at_near_plane(
    starts: np.ndarray, ends: np.ndarray, near: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Cut 3D segments to the part in front of the plane ``z = near``.

    Args:
        starts, ends: (S, 3) segment end points, camera frame, metres.
        near: near-plane depth, metres (> 0).

    Returns:
        Clipped starts (S, 3), clipped ends (S, 3), and (S,) bool: whether any part of the segment
        lies in front of the plane (segments entirely behind it are to be dropped).
    """
    starts = np.asarray(starts, dtype=np.float64)
    ends = np.asarray(ends, dtype=np.float64)
    depth_start, depth_end = starts[:, 2], ends[:, 2]
    keep = (depth_start >= near) | (depth_end >= near)
    span = depth_end - depth_start
    safe_span = np.where(np.abs(span) > 0, span, 1.0)
    fraction = np.clip((near - depth_start) / safe_span, 0.0, 1.0)[:, None]
    crossing = starts + fraction * (ends - starts)
    clipped_starts = np.where((depth_start < near)[:, None], crossing, starts)
    clipped_ends = np.where((depth_end < near)[:, None], crossing, ends)
    return clipped_starts, clipped_ends, keep


def project_to_pixels(points: np.ndarray, intrinsics: np.ndarray) -> np.ndarray:
    """(P, 3) camera points in front of the camera to (P, 2) pixels: ``u = fx x / z + cx``."""
    homogeneous = np.asarray(points, dtype=np.float64) @ np.asarray(intrinsics, dtype=np.float64).T
    return homogeneous[:, :2] / homogeneous[:, 2:3]


def projected_segments(
    box: DrawnBox, intrinsics: np.ndarray, near: float
) -> tuple[np.ndarray, np.ndarray]:
    """The box's 12 edges and 2 front-face diagonals clipped at ``z = near`` and projected.

    Returns:
        (E, 2, 2) pixel segments ``[[u0, v0], [u1, v1]]`` of the edges (E <= 12), and (F, 2, 2)
        of the front-face diagonals (F <= 2). Parts behind the near plane are cut away, so a box
        that reaches behind the camera never draws lines through infinity.
    """
    corners = box.corners()
    return (
        _project_pairs(corners, BOX_EDGES, intrinsics, near),
        _project_pairs(corners, FRONT_DIAGONALS, intrinsics, near),
    )


def _project_pairs(
    corners: np.ndarray, pairs: tuple[tuple[int, int], ...], intrinsics: np.ndarray, near: float
) -> np.ndarray:
    index = np.array(pairs)
    starts, ends, keep = clip_segments_at_near_plane(corners[index[:, 0]], corners[index[:, 1]], near)
    if not keep.any():
        return np.zeros((0, 2, 2))
    return np.stack(
        [project_to_pixels(starts[keep], intrinsics), project_to_pixels(ends[keep], intrinsics)],
        axis=1,
    )


def clip_segment_to_rectangle(
    start: np.ndarray, end: np.ndarray, low: tuple[float, float], high: tuple[float, float]
) -> tuple[np.ndarray, np.ndarray] | None:
    """Liang-Barsky clipping of a 2D segment to ``[low, high]``; None when it misses."""
    start = np.asarray(start, dtype=np.float64)
    delta = np.asarray(end, dtype=np.float64) - start
    t_enter, t_exit = 0.0, 1.0
    for axis in range(2):
        for direction, bound in ((-1.0, low[axis]), (1.0, high[axis])):
            p = direction * delta[axis]
            q = direction * (bound - start[axis])
            if p == 0:
                if q < 0:
                    return None
                continue
            t = q / p
            if p < 0:
                t_enter = max(t_enter, t)
            else:
                t_exit = min(t_exit, t)
    if t_enter > t_exit:
        return None
    return start + t_enter * delta, start + t_exit * delta

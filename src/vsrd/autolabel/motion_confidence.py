"""Confidence of moving boxes: the paper's 2D fit times how well the ground contact fixes depth.

A static box's depth comes from parallax over the views; a moving box's depth comes almost only
from its ground contact: the bottom edge of its mask meets the road at ``y_b - c_y = f h / Z``
(pinhole, camera ``h`` metres above a flat road), so one pixel of bottom edge moves it by

    dZ / dy_b = Z^2 / (f h)   metres per pixel.

A far moving car whose reprojections fit its mask boxes well (high paper confidence) can still
be metres off in depth; its label is then a confident false positive. Per view ``v`` where the
moving box is matched to a visible mask (the paper's Hungarian matching of
:func:`vsrd.autolabel.confidence.confidence_scores`) and the mask's bottom is not cut by the
image border, the depth uncertainty is

    sigma_v = Z_v^2 / (f h) * sqrt(r_v^2 + p^2)

with ``r_v`` the bottom-edge residual (projected box bottom minus mask bottom, pixels; how well
the views agree at their times) and ``p`` the floor of bottom-edge precision (``bottom_edge_px``).
Its BEV overlap with itself shifted by ``sigma_v`` along the viewing ray is ``(e_v - sigma_v) /
(e_v + sigma_v)``, ``e_v`` the box's extent along that ray (``l |cos a| + w |sin a|``, ``a`` the
angle between heading and ray). The factor is the median of that over the counted views (1 where
no view counts); a moving box's confidence is the paper confidence times the factor. Static boxes
keep the paper confidence.

Frames: boxes in the target's aligned frame at each view's time (``GroupProjection.centre``,
``yaw``), carried into each view's camera by ``aligned_to_view``. Metres, pixels. Never reads
ground truth.
"""

from __future__ import annotations

import numpy as np
import torch
from jaxtyping import Bool, Float
from torch import Tensor

from vsrd.autolabel.confidence import confidence_scores


def ground_contact_factor(
    view_centre: Float[Tensor, "V N 3"],
    size: Float[Tensor, "N 3"],
    view_yaw: Float[Tensor, "V N"],
    projected: Float[Tensor, "V N 4"],
    projected_valid: Bool[Tensor, "V N"],
    mask_boxes: Float[Tensor, "V M 4"],
    mask_visible: Bool[Tensor, "V M"],
    aligned_to_view: Float[Tensor, "V 4 4"],
    intrinsics: Float[Tensor, "3 3"],
    image_height: int,
    camera_height: float,
    bottom_edge_px: float,
) -> Float[Tensor, " N"]:
    """Per box, the expected BEV self-overlap under its ground-contact depth uncertainty, in
    [0, 1] (see the module docstring); 1 for a box matched to no mask or counted in no view.

    ``view_centre`` / ``view_yaw``: each box's pose at each view's time, aligned frame;
    ``projected``: its 2D boxes there (pixels); ``mask_boxes``: the masks' tight boxes.
    """
    with torch.no_grad():
        count = projected.shape[1]
        factor = torch.ones(count, dtype=torch.float64)
        if count == 0 or mask_boxes.shape[1] == 0:
            return factor
        match, _ = confidence_scores(projected, projected_valid, mask_boxes, mask_visible)
        rotation = aligned_to_view[:, None, :3, :3].double()
        translation = aligned_to_view[:, None, :3, 3].double()
        in_view = (rotation @ view_centre.double()[..., None])[..., 0] + translation
        depth = in_view[..., 2]
        focal = float(intrinsics[1, 1])
        yaw = view_yaw.double()
        heading = torch.stack([torch.cos(yaw), torch.zeros_like(yaw), -torch.sin(yaw)], -1)
        heading_in_view = (rotation @ heading[..., None])[..., 0][..., [0, 2]]
        heading_in_view = heading_in_view / heading_in_view.norm(dim=-1, keepdim=True).clamp(min=1e-6)
        ray = in_view[..., [0, 2]] / in_view[..., [0, 2]].norm(dim=-1, keepdim=True).clamp(min=1e-6)
        cos_angle = (heading_in_view * ray).sum(-1).abs().clamp(max=1.0)
        sin_angle = (1.0 - cos_angle**2).clamp(min=0.0).sqrt()
        length, width = size[:, 0].double(), size[:, 2].double()
        extent = length[None] * cos_angle + width[None] * sin_angle
        for n in range(count):
            m = int(match[n])
            if m < 0:
                continue
            counted = (projected_valid[:, n] & mask_visible[:, m]
                       & (mask_boxes[:, m, 3] < image_height - 1.5) & (depth[:, n] > 0))
            if not bool(counted.any()):
                continue
            residual = (projected[:, n, 3] - mask_boxes[:, m, 3]).double()[counted]
            z = depth[counted, n]
            sigma = z**2 / (focal * camera_height) * torch.sqrt(residual**2 + bottom_edge_px**2)
            e = extent[counted, n]
            overlap = ((e - sigma) / (e + sigma)).clamp(0.0, 1.0)
            factor[n] = overlap.median()
        return factor


def moving_confidence(
    confidence: np.ndarray,
    moving: np.ndarray | None,
    factor: np.ndarray,
) -> np.ndarray:
    """The paper confidence, times ``factor`` for moving boxes; static boxes keep theirs. (N,).

    Example:
        >>> moving_confidence(np.array([0.9, 0.9]), np.array([True, False]), np.array([0.5, 0.5])).tolist()
        [0.45, 0.9]
    """
    if moving is None:
        return confidence
    return np.where(np.asarray(moving, dtype=bool), confidence * factor, confidence)


def ground_contact_confidence(confidence: np.ndarray, boxes, projection, group_views,
                              motion_config) -> np.ndarray:
    """The hook of the scoring route: ``confidence`` (N,) with the moving boxes' scaled by
    :func:`ground_contact_factor` in the group frames.

    Args:
        boxes: the target's :class:`~vsrd.autolabel.loop.OptimisedBoxes` (``moving`` set with a
            motion model).
        projection: its :class:`~vsrd.autolabel.scoring.GroupProjection` (per-view poses set
            where boxes move).
        group_views: the group's :class:`~vsrd.autolabel.views.TargetViews`.
        motion_config: the :class:`~vsrd.autolabel.config.MotionConfig`.
    """
    if boxes.moving is None or not bool(np.any(boxes.moving)) or projection.centre is None:
        return confidence
    factor = ground_contact_factor(
        projection.centre, torch.from_numpy(np.asarray(boxes.size)), projection.yaw,
        projection.boxes2d, projection.valid, group_views.mask_boxes.cpu(),
        group_views.mask_visible.cpu(), group_views.aligned_to_view.cpu(),
        group_views.intrinsics.cpu(), group_views.image_size[1], motion_config.camera_height,
        motion_config.bottom_edge_px,
    ).numpy()
    return moving_confidence(confidence, boxes.moving, factor)

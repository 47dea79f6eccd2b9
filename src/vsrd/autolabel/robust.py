"""Robust pieces of the fit for segmenter masks and odometry poses (issue 12).

Each piece is a pure function the optimisation loop calls where the plain term would go; all
are off in the ``paper`` preset (the released code's behaviour):

- :func:`robust_view_weights` / :func:`robust_projection_loss`: the projection loss as an
  M-estimator over views. Each (view, instance) residual is weighed by how well it agrees with
  that instance's other views (Cauchy or Geman-McClure weights at a scale set by the
  instance's median residual, or a trimmed mean), so one bad mask (a merged neighbour, a cut or
  a false blob) cannot pull a box.
- :func:`silhouette_known`: where an instance has no mask in a view, its silhouette there is
  *unknown* (a missed detection), not background, unless its current box projects well inside
  the image, large enough to pass the size thresholds, and clear of other instances' masks
  (which could hide it).
- :func:`clearance_projected_boxes`: the 2D box a car's *mask* has, given its 3D box: the body
  stands ``ground_clearance`` above the box bottom (bumpers, sills) and only the wheels, set in
  from the box's ends and sides, reach the ground; the mask's bottom edge is the lower of the
  two, not the box's bottom corner.
- :func:`fill_under_body`: the silhouette target of a car mask with the gap between its wheels
  (the road seen under the body, inside the mask's convex hull and below mask pixels) filled, so
  the silhouette loss of a cuboid does not shrink the box to avoid it.

Frames: boxes in the target's gravity-aligned frame; pixels; metres.
"""

from __future__ import annotations

from collections.abc import Callable

import cv2
import numpy as np
import torch
from jaxtyping import Bool, Float, Int
from torch import Tensor

from vsrd.autolabel.config import RobustConfig
from vsrd.autolabel.losses import box_diou, silhouette_loss_part
from vsrd.conventions import CORNER_SIGNS
from vsrd.geometry import points_in_views, project_boxes, projected_box_2d, rotation_y


def per_view_projection_residual(
    projected: Float[Tensor, "V N 4"],
    mask_boxes: Float[Tensor, "V N 4"],
    huber_weight: float = 1.0,
    diou_weight: float = 0.1,
) -> Float[Tensor, "V N"]:
    """The projection loss of each (view, instance) pair: ``huber_weight * smooth_l1`` (beta
    1 px, mean of the 4 coordinates) ``+ diou_weight * (1 - DIoU)``, as
    :func:`vsrd.autolabel.losses.projection_loss` averages it."""
    huber = torch.nn.functional.smooth_l1_loss(projected, mask_boxes, reduction="none", beta=1.0)
    return huber_weight * huber.mean(dim=-1) + diou_weight * (1 - box_diou(projected, mask_boxes))


def robust_view_weights(
    residual: Float[Tensor, "V N"],
    visible: Bool[Tensor, "V N"],
    config: RobustConfig,
) -> Float[Tensor, "V N"]:
    """Weight of each (view, instance) residual (detached, in [0, 1]; 0 where not visible).

    Scale ``s_n = max(min_scale, scale_factor * median_v r_vn)`` over the views where instance
    ``n`` is visible; Cauchy ``w = 1 / (1 + (r/s)^2)``, Geman-McClure ``w = 1 / (1 + (r/s)^2)^2``,
    trimmed: 1 for all but the worst ``trim_fraction`` of the visible views (at least one view is
    always kept). "none": 1 where visible. With ``config.view_reject_factor > 0`` (Cauchy /
    Geman-McClure), a view whose residual exceeds ``view_reject_factor * s_n`` gets weight 0:
    the box is fitted to the other views alone (re-decided every step, so a view rejected
    early comes back once the box agrees with it).

    Example:
        >>> r = torch.tensor([[1.0], [1.5], [1.2], [40.0]])
        >>> w = robust_view_weights(r, torch.ones(4, 1, dtype=torch.bool),
        ...                         RobustConfig(view_weighting="cauchy"))
        >>> [round(float(v), 3) for v in w[:, 0]]
        [0.852, 0.719, 0.8, 0.004]
    """
    residual = residual.detach()
    visible_f = visible.to(residual.dtype)
    if config.view_weighting == "none":
        return visible_f
    masked = torch.where(visible, residual, torch.full_like(residual, float("nan")))
    if config.view_weighting == "trimmed":
        counts = visible.sum(dim=0)
        keep = torch.clamp(counts - torch.floor(counts * config.trim_fraction).long(), min=1)
        order = torch.where(visible, residual, torch.full_like(residual, float("inf")))
        ranks = order.argsort(dim=0).argsort(dim=0)
        return (visible & (ranks < keep[None, :])).to(residual.dtype)
    median = torch.nanmedian(masked, dim=0).values.nan_to_num(0.0)
    scale = torch.clamp(config.scale_factor * median, min=config.min_scale)
    ratio = (residual / scale[None, :]) ** 2
    if config.view_weighting == "cauchy":
        weights = 1.0 / (1.0 + ratio)
    elif config.view_weighting == "geman-mcclure":
        weights = 1.0 / (1.0 + ratio) ** 2
    else:
        raise ValueError(f"unknown view weighting {config.view_weighting!r}")
    if config.view_reject_factor > 0:
        weights = torch.where(residual > config.view_reject_factor * scale[None, :],
                              torch.zeros_like(weights), weights)
    return weights * visible_f


def robust_projection_loss(
    projected: Float[Tensor, "V N 4"],
    mask_boxes: Float[Tensor, "V N 4"],
    visible: Bool[Tensor, "V N"],
    config: RobustConfig,
    huber_weight: float = 1.0,
    diou_weight: float = 0.1,
) -> Float[Tensor, ""]:
    """The multi-view projection loss with :func:`robust_view_weights` (iteratively reweighted:
    the weights come from the current residuals, detached): ``sum w r / sum w``, normalised so
    that with all weights 1 it equals :func:`vsrd.autolabel.losses.projection_loss`.

    Example:
        >>> box = torch.tensor([[[0.0, 0.0, 10.0, 10.0]]])
        >>> float(robust_projection_loss(box, box, torch.tensor([[True]]), RobustConfig()))
        0.0
    """
    per_instance = robust_projection_loss_per_instance(projected, mask_boxes, visible, config,
                                                       huber_weight, diou_weight)
    # Each instance keeps its share of the total (its visible views), whatever its weights.
    views = visible.to(per_instance.dtype).sum(dim=0)
    return (per_instance * views).sum() / views.sum().clamp(min=1.0)


def robust_projection_loss_per_instance(
    projected: Float[Tensor, "V N 4"],
    mask_boxes: Float[Tensor, "V N 4"],
    visible: Bool[Tensor, "V N"],
    config: RobustConfig,
    huber_weight: float = 1.0,
    diou_weight: float = 0.1,
) -> Float[Tensor, " N"]:
    """Per instance, the :func:`robust_view_weights`-weighted mean of its views' projection
    residuals ``sum_v w r / sum_v w`` (per (view, edge) weights with ``config.edge_weights``);
    with all weights 1 it is :func:`vsrd.autolabel.losses.projection_loss_per_instance`
    (0 for an instance visible nowhere)."""
    residual = per_view_projection_residual(projected, mask_boxes, huber_weight, diou_weight)
    weights = robust_view_weights(residual, visible, config)
    if config.edge_weights:
        return edge_weighted_projection(projected, mask_boxes, visible, weights, config,
                                        huber_weight, diou_weight)
    return (weights * residual).sum(dim=0) / weights.sum(dim=0).clamp(min=1e-9)


def edge_weighted_projection(
    projected: Float[Tensor, "V N 4"],
    mask_boxes: Float[Tensor, "V N 4"],
    visible: Bool[Tensor, "V N"],
    view_weights: Float[Tensor, "V N"],
    config: RobustConfig,
    huber_weight: float = 1.0,
    diou_weight: float = 0.1,
) -> Float[Tensor, " N"]:
    """Per instance, the projection loss with one robust weight per (view, edge) for the
    smooth-L1 part (``config.edge_weights``): each edge coordinate's residual weighed by
    :func:`robust_view_weights` of that edge's column (views x one edge of one instance), the
    weighted mean over views and edges; plus ``diou_weight`` x the ``view_weights``-weighted
    mean of ``1 - DIoU`` over views. With all weights 1 it is
    :func:`vsrd.autolabel.losses.projection_loss_per_instance`.

    Example:
        >>> from vsrd.autolabel.losses import projection_loss_per_instance
        >>> p = torch.tensor([[[0.0, 0.0, 10.0, 10.0]], [[1.0, 0.0, 11.0, 10.0]]])
        >>> m = torch.tensor([[[0.0, 0.0, 10.0, 10.0]], [[0.0, 0.0, 10.0, 12.0]]])
        >>> v = torch.ones(2, 1, dtype=torch.bool)
        >>> plain = edge_weighted_projection(p, m, v, torch.ones(2, 1), RobustConfig())
        >>> bool(torch.isclose(plain, projection_loss_per_instance(p, m, v)).all())
        True
    """
    views, count = visible.shape
    huber = huber_weight * torch.nn.functional.smooth_l1_loss(
        projected, mask_boxes, reduction="none", beta=1.0)
    columns = huber.permute(0, 2, 1).reshape(views, 4 * count)  # (V, 4N): edge-major per view
    edge_visible = visible[:, None, :].expand(views, 4, count).reshape(views, 4 * count)
    weights = robust_view_weights(columns, edge_visible, config)
    huber_part = ((weights * columns).reshape(views, 4, count).sum(dim=(0, 1))
                  / weights.reshape(views, 4, count).sum(dim=(0, 1)).clamp(min=1e-9))
    diou = diou_weight * (1 - box_diou(projected, mask_boxes))
    diou_part = (view_weights * diou).sum(dim=0) / view_weights.sum(dim=0).clamp(min=1e-9)
    return huber_part + diou_part


def mask_edge_cuts(
    mask: np.ndarray, box: tuple[float, float, float, float], occluders: np.ndarray, reach_px: int,
) -> np.ndarray:
    """Which edges ``(x1, y1, x2, y2)`` of a mask's tight box are cut by ``occluders``: of the
    rows (for x1 / x2) or columns (for y1 / y2) whose extreme mask pixel lies on the box edge
    (within 1 px), at least half have an occluder pixel within ``reach_px`` beyond that extreme
    (the pixels that make the edge end at an occluder, not at the car's own outline).

    Args:
        mask: (H, W) bool, one instance; ``box`` its tight box (pixel centres, inclusive).
        occluders: (H, W) bool, the pixels of the nearer cars' masks.

    Returns:
        (4,) bool.

    >>> m = np.zeros((8, 10), bool); m[2:6, 4:8] = True
    >>> o = np.zeros((8, 10), bool); o[0:8, 1:3] = True      # a car covering the left end
    >>> mask_edge_cuts(m, (4, 2, 7, 5), o, 2).tolist()
    [True, False, False, False]
    >>> o[:] = False; o[6:8, 0:5] = True                      # only the bottom-left corner
    >>> mask_edge_cuts(m, (4, 2, 7, 5), o, 2).tolist()
    [False, False, False, False]
    """
    cuts = np.zeros(4, dtype=bool)
    if reach_px <= 0 or not mask.any() or not occluders.any():
        return cuts
    x1, y1, x2, y2 = (int(round(v)) for v in box)
    for edge in range(4):
        along_rows = edge in (0, 2)  # x1 / x2: each row's extreme column
        lines = mask[y1:y2 + 1, :] if along_rows else mask[:, x1:x2 + 1].T
        near = occluders[y1:y2 + 1, :] if along_rows else occluders[:, x1:x2 + 1].T
        size = lines.shape[1]
        present = lines.any(axis=1)
        if edge < 2:
            extreme = np.argmax(lines, axis=1)
            bound, outward = (x1, y1)[edge], -1
        else:
            extreme = size - 1 - np.argmax(lines[:, ::-1], axis=1)
            bound, outward = (x2, y2)[edge - 2], 1
        on_edge = np.flatnonzero(present & (np.abs(extreme - bound) <= 1))
        if not len(on_edge):
            continue
        hits = 0
        for line in on_edge:
            low, high = sorted((extreme[line] + outward, extreme[line] + outward * reach_px))
            low, high = max(low, 0), min(high, size - 1)
            hits += bool(low <= high and near[line, low:high + 1].any())
        cuts[edge] = 2 * hits >= len(on_edge)
    return cuts


def bounded_mask_boxes(
    projected: Float[Tensor, "V N 4"],
    mask_boxes: Float[Tensor, "V N 4"],
    cuts: Bool[Tensor, "V N 4"] | None,
) -> Float[Tensor, "V N 4"]:
    """The mask boxes the projection loss compares with when cut edges are bounds
    (``RobustConfig.cut_edge_px``): a cut edge's target is the projected edge itself (detached:
    no cost) where the projection reaches beyond the mask edge, the mask edge otherwise.

    Example:
        >>> p = torch.tensor([[[0.0, 0.0, 12.0, 10.0]]]); m = torch.tensor([[[2.0, 0.0, 10.0, 10.0]]])
        >>> bounded_mask_boxes(p, m, torch.tensor([[[True, False, True, False]]])).tolist()
        [[[0.0, 0.0, 12.0, 10.0]]]
    """
    if cuts is None:
        return mask_boxes
    with torch.no_grad():
        p = projected.detach()
        beyond = torch.stack([torch.minimum(p[..., 0], mask_boxes[..., 0]),
                              torch.minimum(p[..., 1], mask_boxes[..., 1]),
                              torch.maximum(p[..., 2], mask_boxes[..., 2]),
                              torch.maximum(p[..., 3], mask_boxes[..., 3])], dim=-1)
        return torch.where(cuts, beyond, mask_boxes)


def share_inside(projected: Float[Tensor, "V N 4"], boxes: Float[Tensor, "V M 4"]) -> Float[Tensor, "V N M"]:
    """Per view, the share of each projected box ``n``'s area inside each box ``m`` (pixels;
    0 for an empty projection)."""
    low = torch.maximum(projected[:, :, None, :2], boxes[:, None, :, :2])
    high = torch.minimum(projected[:, :, None, 2:], boxes[:, None, :, 2:])
    overlap = (high - low).clamp(min=0).prod(dim=-1)
    area = (projected[..., 2:] - projected[..., :2]).clamp(min=0).prod(dim=-1).clamp(min=1e-9)
    return overlap / area[:, :, None]


def clipped_into(boxes: Float[Tensor, "*b 4"], bounds: Float[Tensor, "*b 4"]) -> Float[Tensor, "*b 4"]:
    """``boxes`` with each edge that lies outside ``bounds`` moved onto it (the target of an
    inward bound: an edge inside costs nothing)."""
    return torch.cat([torch.maximum(boxes[..., :2], bounds[..., :2]),
                      torch.minimum(boxes[..., 2:], bounds[..., 2:])], dim=-1)


def absorbed_instances(
    projected: Float[Tensor, "V N 4"],
    mask_boxes: Float[Tensor, "V N 4"],
    has_mask: Bool[Tensor, "V N"],
    config: RobustConfig,
) -> tuple[Bool[Tensor, "V N"], Int[Tensor, "V N"]]:
    """Which instances are absorbed by another's mask in each view, and by which
    (``RobustConfig.merge_overlap``): instance ``j`` without a mask in view ``v`` whose
    projected box (detached) has more than ``merge_overlap`` of its area inside the mask box of
    an instance with a mask there; the absorber is the one holding the largest share (its
    column; meaningless where not absorbed)."""
    with torch.no_grad():
        p = projected.detach()
        share = share_inside(p, mask_boxes)  # (V, j, i)
        sides = (p[..., 2:] - p[..., :2]).clamp(min=0)
        candidate = ((sides > 0).all(dim=-1) & ~has_mask)[:, :, None] & has_mask[:, None, :]
        share = torch.where(candidate, share, torch.zeros_like(share))
        best, absorber = share.max(dim=-1)
        return best > config.merge_overlap, absorber


def merged_mask_targets(
    projected: Float[Tensor, "V N 4"],
    mask_boxes: Float[Tensor, "V N 4"],
    compared: Float[Tensor, "V N 4"],
    has_mask: Bool[Tensor, "V N"],
    visible: Bool[Tensor, "V N"],
    config: RobustConfig,
) -> tuple[Float[Tensor, "V N 4"], Bool[Tensor, "V N"]]:
    """The projection loss's targets and views with merged masks read as bounds
    (``RobustConfig.merge_overlap``; columns already matched to the boxes).

    An instance ``j`` with no mask in view ``v`` is *absorbed* there by the instance ``i`` with
    a mask whose mask box holds the largest share (more than ``merge_overlap``) of ``j``'s
    projected box: ``j``'s pixels there are ``i``'s (merged), or hidden behind ``i``. Then
    ``(v, j)`` gets a projection term against ``i``'s mask box with every edge an inward bound
    (the projection may lie inside at no cost), and each edge of ``i``'s mask box that ``j``'s
    projected edge on the same side comes within ``merge_edge_px + merge_edge_fraction x``
    (``j``'s projected width or height) of becomes an inward bound for ``i`` (the mask may end
    at ``j``'s outline, not at ``i``'s). Decided on the detached boxes of the step.

    Args:
        projected: the boxes' projections, pixels.
        mask_boxes: the matched instances' mask boxes as they are (the decision's input).
        compared: the targets so far (:func:`bounded_mask_boxes`: cut edges as outward bounds).
        has_mask: whether the instance has a mask in the view.
        visible: the views the projection loss uses so far (``has_mask`` less unknown masks).

    Returns:
        (targets, visible): ``compared`` with the inward bounds and the absorbed views' targets,
        and ``visible`` with the absorbed views added.

    Example:
        >>> p = torch.tensor([[[10.0, 0.0, 30.0, 10.0], [25.0, 2.0, 40.0, 9.0]]])
        >>> m = torch.tensor([[[12.0, 0.0, 40.0, 10.0], [0.0, 0.0, 0.0, 0.0]]])
        >>> has = torch.tensor([[True, False]])
        >>> t, v = merged_mask_targets(p, m, m, has, has, RobustConfig(merge_overlap=0.5))
        >>> t.tolist(), v.tolist()
        ([[[12.0, 0.0, 30.0, 10.0], [25.0, 2.0, 40.0, 9.0]]], [[True, True]])
    """
    with torch.no_grad():
        p = projected.detach()
        absorbed, absorber = absorbed_instances(p, mask_boxes, has_mask, config)
        sides = (p[..., 2:] - p[..., :2]).clamp(min=0)
        index = absorber[..., None].expand(-1, -1, 4)
        absorber_box = mask_boxes.gather(1, index)  # (V, j, 4): i's mask box
        tolerance = config.merge_edge_px + config.merge_edge_fraction * sides.repeat(1, 1, 2)
        reaches = absorbed[..., None] & ((p - absorber_box).abs() <= tolerance)  # (V, j, 4)
        # (V, i, 4): reached by any absorbed car (a count, so it runs on every device).
        swollen = torch.zeros_like(p).scatter_add_(1, index, reaches.to(p.dtype)) > 0
        inner, contained = clipped_into(p, mask_boxes), clipped_into(p, absorber_box)
        # A swollen edge that is also cut (an outward bound already) is free both ways.
        targets = torch.where(swollen, torch.where(compared == mask_boxes, inner, p), compared)
        targets = torch.where(absorbed[..., None], contained, targets)
        return targets, visible | absorbed


def with_cut_bounds(
    instance_loss: Callable[[Tensor, Tensor, Tensor], Tensor], cuts: Bool[Tensor, "V N 4"]
) -> Callable[[Tensor, Tensor, Tensor], Tensor]:
    """``instance_loss(projected, mask_boxes, visible)`` of the start search's ``K = h N``
    stacked boxes (``h`` hypotheses of ``N`` instances, hypothesis-major) with the cut mask box
    edges as bounds (:func:`bounded_mask_boxes`, re-decided at each call; ``cuts`` of the ``N``
    instances, repeated over the hypotheses) (``RobustConfig.start_cut_bounds``)."""
    def loss(projected: Tensor, mask_boxes: Tensor, visible: Tensor) -> Tensor:
        stacked = cuts.repeat(1, projected.shape[1] // cuts.shape[1], 1)
        return instance_loss(projected, bounded_mask_boxes(projected, mask_boxes, stacked), visible)
    return loss


def silhouette_known(
    mask_visible: Bool[Tensor, "V N"],
    mask_boxes: Float[Tensor, "V N 4"],
    projected: Float[Tensor, "V N 4"],
    projected_valid: Bool[Tensor, "V N"],
    image_size: tuple[int, int],
    config: RobustConfig,
) -> Bool[Tensor, "V N"]:
    """Whether instance ``n``'s silhouette in view ``v`` is known: it has a mask there, or
    ``config.missing_mask_unknown`` is off, or it has none although its (current) box projects
    at least ``inside_margin_px`` inside the image, with both sides >= ``min_box_side_px`` and
    no other visible instance's mask box covering more than ``occlusion_overlap`` of it (then
    the missing mask is real evidence of absence)."""
    if not config.missing_mask_unknown:
        return torch.ones_like(mask_visible)
    with torch.no_grad():
        width, height = image_size
        margin = config.inside_margin_px
        x1, y1, x2, y2 = projected.unbind(dim=-1)
        inside = (x1 >= margin) & (y1 >= margin) & (x2 <= width - 1 - margin) & (y2 <= height - 1 - margin)
        large = ((x2 - x1) >= config.min_box_side_px) & ((y2 - y1) >= config.min_box_side_px)
        share = share_inside(projected, mask_boxes)
        others = mask_visible[:, None, :] & ~torch.eye(
            projected.shape[1], mask_boxes.shape[1], dtype=torch.bool, device=projected.device
        )[None]
        occluded = ((share > config.occlusion_overlap) & others).any(dim=-1)
        expected = projected_valid & inside & large & ~occluded
        return mask_visible | expected


def _project_per_view(
    centre: Float[Tensor, "V N 3"],
    size: Float[Tensor, "N 3"],
    yaw: Float[Tensor, "V N"],
    aligned_to_view: Float[Tensor, "V 4 4"],
    intrinsics: Float[Tensor, "3 3"],
    image_size: tuple[int, int],
    near: float,
) -> tuple[Float[Tensor, "V N 4"], Bool[Tensor, "V N"]]:
    """:func:`vsrd.autolabel.motion.project_boxes_per_view`, the corners as
    :func:`vsrd.geometry.box_corners` makes them but with ``size`` broadcast over the views in
    the rotation (not expanded first): the gradients then sum over the views in the order the
    earlier per-view ``vmap`` of :func:`project_boxes` summed them (bitwise, tests)."""
    signs = torch.tensor(CORNER_SIGNS, dtype=centre.dtype, device=centre.device)
    local = signs * (size[:, None, :] / 2)  # (N, 8, 3), as box_corners has it
    corners = local @ rotation_y(yaw).transpose(-1, -2) + centre[..., None, :]
    in_view = points_in_views(corners, aligned_to_view)
    return projected_box_2d(in_view, intrinsics.expand(*in_view.shape[:2], 3, 3), image_size,
                            near=near)


def clearance_projected_boxes(
    centre: Float[Tensor, "*v N 3"],
    size: Float[Tensor, "N 3"],
    yaw: Float[Tensor, "*v N"],
    aligned_to_view: Float[Tensor, "V 4 4"],
    intrinsics: Float[Tensor, "3 3"],
    image_size: tuple[int, int],
    near: float,
    config: RobustConfig,
) -> tuple[Float[Tensor, "V N 4"], Bool[Tensor, "V N"]]:
    """The 2D box a car's mask has, given its 3D box (gravity-aligned frame, y down): the union
    of the body's 2D box (the box with its bottom raised by ``ground_clearance``) and that of the
    wheel contacts (a flat rectangle on the box bottom, ``wheel_inset_length * l`` in from the
    ends and ``wheel_inset_width`` m in from the sides). With ``ground_clearance == 0`` this is
    :func:`vsrd.geometry.project_boxes`. Static boxes (``centre`` (N, 3), ``yaw`` (N,)) or boxes
    given per view (``centre`` (V, N, 3), ``yaw`` (V, N): view ``v`` sees box ``n`` at
    ``centre[v, n]``; then the projection is
    :func:`_project_per_view`, in one batched closed form).

    Example:
        >>> eye = torch.eye(4)[None]
        >>> k = torch.tensor([[500.0, 0, 500], [0, 500.0, 200], [0, 0, 1]])
        >>> box = (torch.tensor([[0.0, 0.8, 10.0]]), torch.tensor([[4.0, 1.6, 1.8]]),
        ...        torch.tensor([0.3]))
        >>> plain, _ = project_boxes(*box, eye, k, (1000, 400), 0.1)
        >>> mask, _ = clearance_projected_boxes(*box, eye, k, (1000, 400), 0.1,
        ...                                     RobustConfig(ground_clearance=0.3))
        >>> bool(mask[0, 0, 3] < plain[0, 0, 3]), bool(torch.allclose(mask[..., :3], plain[..., :3]))
        (True, True)
    """
    project = project_boxes if centre.dim() == 2 else _project_per_view
    if config.ground_clearance <= 0:
        return project(centre, size, yaw, aligned_to_view, intrinsics, image_size, near)
    clearance = torch.minimum(torch.full_like(size[:, 1], config.ground_clearance), 0.5 * size[:, 1])
    x, y, z = centre.unbind(dim=-1)
    body_centre = torch.stack([x, y - clearance / 2, z], dim=-1)
    body_size = torch.stack([size[:, 0], size[:, 1] - clearance, size[:, 2]], dim=-1)
    thin = 1e-2
    wheel_centre = torch.stack([x, y + size[:, 1] / 2 - thin / 2, z], dim=-1)
    wheel_size = torch.stack([
        size[:, 0] * (1 - 2 * config.wheel_inset_length),
        torch.full_like(size[:, 1], thin),
        (size[:, 2] - 2 * config.wheel_inset_width).clamp(min=thin),
    ], dim=-1)
    # Body and wheel contacts in one projection (half the kernel launches of two).
    both_boxes, both_valid = project(
        torch.cat([body_centre, wheel_centre], dim=-2), torch.cat([body_size, wheel_size]),
        torch.cat([yaw, yaw], dim=-1), aligned_to_view, intrinsics, image_size, near)
    count = centre.shape[-2]
    body, wheels = both_boxes[:, :count], both_boxes[:, count:]
    body_valid, wheels_valid = both_valid[:, :count], both_valid[:, count:]
    both = body_valid & wheels_valid
    union = torch.stack([
        torch.minimum(body[..., 0], wheels[..., 0]), body[..., 1],
        torch.maximum(body[..., 2], wheels[..., 2]), torch.maximum(body[..., 3], wheels[..., 3]),
    ], dim=-1)
    boxes = torch.where(both[..., None], union, torch.where(body_valid[..., None], body, wheels))
    return boxes, body_valid | wheels_valid


def fill_under_body(mask: np.ndarray) -> np.ndarray:
    """A car mask with the gap under its body filled: pixels inside the mask's convex hull that
    have a mask pixel above them in their column (the road seen between the wheels and under
    the bumpers' chamfers); the region above the hood and roof slopes is left as it is.

    Args:
        mask: (H, W) bool, one instance.

    Returns:
        (H, W) bool, a superset of ``mask``.

    >>> m = np.zeros((6, 7), bool); m[1:3, 1:6] = True; m[3:5, 1] = m[3:5, 5] = True
    >>> bool(fill_under_body(m)[1:5, 1:6].all())
    True
    """
    if not mask.any():
        return mask.copy()
    points = cv2.findNonZero(mask.astype(np.uint8))
    hull = cv2.convexHull(points)
    inside = np.zeros(mask.shape, dtype=np.uint8)
    cv2.fillConvexPoly(inside, hull, 1)
    below_mask = np.maximum.accumulate(mask, axis=0)
    return mask | (inside.astype(bool) & below_mask)


def project_mask_boxes(
    centre: Float[Tensor, "*v N 3"],
    size: Float[Tensor, "N 3"],
    yaw: Float[Tensor, "*v N"],
    aligned_to_view: Float[Tensor, "V 4 4"],
    intrinsics: Float[Tensor, "3 3"],
    image_size: tuple[int, int],
    near: float,
    config: RobustConfig,
) -> tuple[Float[Tensor, "V N 4"], Bool[Tensor, "V N"]]:
    """:func:`clearance_projected_boxes` of static boxes (``centre`` (N, 3)) or of boxes given
    per view (``centre`` (V, N, 3), ``yaw`` (V, N), as a motion model gives them: view ``v``
    sees box ``n`` at ``centre[v, n]``, ``yaw[v, n]``).

    Both cases are one batched call of :func:`clearance_projected_boxes` (no ``vmap``), equal
    to looping over the views, differentiable as usual.

    Example:
        >>> eye = torch.eye(4).repeat(2, 1, 1); eye[1, 0, 3] = 1.0
        >>> k = torch.tensor([[500.0, 0, 500], [0, 500.0, 200], [0, 0, 1]])
        >>> centre = torch.tensor([[[0.0, 0.8, 10.0]], [[0.5, 0.8, 10.0]]])
        >>> size, yaw = torch.tensor([[4.0, 1.6, 1.8]]), torch.tensor([[0.3], [0.3]])
        >>> boxes, valid = project_mask_boxes(centre, size, yaw, eye, k, (1000, 400), 0.1,
        ...                                   RobustConfig(ground_clearance=0.3))
        >>> loop = [clearance_projected_boxes(centre[v], size, yaw[v], eye[v:v + 1], k,
        ...                                   (1000, 400), 0.1, RobustConfig(ground_clearance=0.3))[0]
        ...         for v in range(2)]
        >>> bool(torch.allclose(boxes, torch.cat(loop))), valid.shape
        (True, torch.Size([2, 1]))
    """
    return clearance_projected_boxes(centre, size, yaw, aligned_to_view, intrinsics, image_size,
                                     near, config)


def silhouette_ray_weights(
    projected: Float[Tensor, "V N 4"],
    mask_boxes: Float[Tensor, "V N 4"],
    mask_visible: Bool[Tensor, "V N"],
    ray_views: Tensor,
    image_size: tuple[int, int],
    config: RobustConfig,
    huber_weight: float = 1.0,
    diou_weight: float = 0.1,
    unknown: Bool[Tensor, "V N"] | None = None,
) -> Float[Tensor, "R N"] | None:
    """Per ray and instance (columns already matched to the boxes), the weight of its silhouette
    BCE: 0 where the instance's silhouette in the ray's view is unknown
    (:func:`silhouette_known`, or ``unknown``: masks set aside as track outliers,
    :func:`track_outlier_views`), else 1, times the view's robust projection weight where
    ``silhouette_view_weights`` is on (a view without the instance's mask, but where it would
    be seen, keeps weight 1: its evidence is absence). None when no piece is on."""
    if not (config.missing_mask_unknown or config.silhouette_view_weights or unknown is not None):
        return None
    with torch.no_grad():
        valid = (projected[..., 2] > projected[..., 0]) & (projected[..., 3] > projected[..., 1])
        weights = silhouette_known(mask_visible, mask_boxes, projected, valid, image_size,
                                   config).to(projected.dtype)
        if config.silhouette_view_weights:
            residual = per_view_projection_residual(projected, mask_boxes, huber_weight, diou_weight)
            view_weights = robust_view_weights(residual, mask_visible, config)
            weights = weights * torch.where(mask_visible, view_weights, torch.ones_like(view_weights))
        if unknown is not None:
            weights = weights * (~unknown).to(weights.dtype)
        return weights[ray_views]


def weighted_silhouette_loss(
    rendered: Float[Tensor, "R N"], targets: Float[Tensor, "R N"], weights: Float[Tensor, "R N"]
) -> Float[Tensor, ""]:
    """Binary cross entropy as :func:`vsrd.autolabel.losses.silhouette_loss`, each (ray,
    instance) term weighted, normalised by the total weight (equal to it for all weights 1).

    Example:
        >>> from vsrd.autolabel.losses import silhouette_loss
        >>> r, t = torch.tensor([[0.9, 0.2]]), torch.tensor([[1.0, 0.0]])
        >>> bool(torch.isclose(weighted_silhouette_loss(r, t, torch.ones(1, 2)), silhouette_loss(r, t)))
        True
    """
    return silhouette_loss_part(rendered, targets, weights, weights.sum().clamp(min=1e-9))


def track_outlier_views(
    frames: tuple[int, ...],
    mask_boxes: Float[Tensor, "V N 4"],
    mask_visible: Bool[Tensor, "V N"],
    growth: float,
    window: int = 8,
    min_growth_px: float = 4.0,
    spike: float = 0.0,
) -> Bool[Tensor, "V N"]:
    """Views whose mask of an instance is an outlier of that instance's own track: its box
    suddenly wider or taller than the same id's boxes in the neighbouring views (a merge that
    swallowed a neighbour, ``RobustConfig.track_outlier_growth``).

    For each instance and visible view ``v``, the other visible views within ``window`` frames
    give a robust trend (Theil-Sen line over frame number, at least 2 of them) of the log box
    width and of the log box height (pixel counts ``x2 - x1 + 1``); ``v`` is an outlier where
    its width or height exceeds the trend's value at its frame by more than the factor
    ``1 + growth`` and by more than ``min_growth_px`` pixels. Only growth is flagged (a mask cut
    short by an occluder is handled as a bound, :func:`bounded_mask_boxes`). With ``spike`` > 0
    the growth must also be a spike, not a step: that side must exceed the same side of the
    nearest visible view before *and* of the nearest after it (within ``window``) by the factor
    ``1 + spike`` (a car seen whole after it was cut by an occluder or the image border, or one
    the camera nears fast, stays large in the later views; a merge comes and goes).

    Args:
        frames: (V,) frame number of each view (any order).
        mask_boxes: (V, N, 4) tight mask boxes, pixels.
        mask_visible: (V, N).

    Returns:
        (V, N) bool, False where not visible.

    Example:
        >>> widths = [40, 42, 44, 90, 48, 50]       # view 3 swallowed a neighbour
        >>> boxes = torch.tensor([[[0.0, 0.0, w - 1.0, 29.0]] for w in widths])
        >>> track_outlier_views((0, 2, 4, 6, 8, 10), boxes, torch.ones(6, 1, dtype=torch.bool),
        ...                     0.25)[:, 0].tolist()
        [False, False, False, True, False, False]
    """
    flagged = torch.zeros_like(mask_visible)
    if growth <= 0:
        return flagged
    frame = np.asarray(frames, dtype=np.float64)
    boxes = mask_boxes.detach().cpu().double().numpy()
    visible = mask_visible.cpu().numpy()
    sides = np.stack([boxes[..., 2] - boxes[..., 0] + 1, boxes[..., 3] - boxes[..., 1] + 1], -1)
    logs = np.log(np.clip(sides, 1.0, None))
    limit = np.log1p(growth)
    for n in range(visible.shape[1]):
        seen = np.flatnonzero(visible[:, n])
        for v in seen:
            near = seen[(seen != v) & (np.abs(frame[seen] - frame[v]) <= window)]
            if len(near) < 2:
                continue
            before, after = near[frame[near] < frame[v]], near[frame[near] > frame[v]]
            if spike > 0 and (not len(before) or not len(after)):
                continue
            for side in range(2):
                trend = theil_sen_at(frame[near], logs[near, n, side], frame[v])
                excess = logs[v, n, side] - trend
                if not (excess > limit and sides[v, n, side] - np.exp(trend) > min_growth_px):
                    continue
                if spike > 0:
                    closest = (before[np.argmax(frame[before])], after[np.argmin(frame[after])])
                    if min(logs[v, n, side] - logs[u, n, side] for u in closest) <= np.log1p(spike):
                        continue
                flagged[v, n] = True
    return flagged


def theil_sen_at(x: np.ndarray, y: np.ndarray, at: float) -> float:
    """The Theil-Sen line through ``(x, y)`` (median pairwise slope, median intercept) at
    ``at``; the median of ``y`` when all ``x`` are equal. ``x``, ``y``: (K,), K >= 1."""
    dx = x[:, None] - x[None, :]
    pairs = np.triu(np.ones(dx.shape, dtype=bool), 1) & (dx != 0)
    if not pairs.any():
        return float(np.median(y))
    slope = float(np.median(((y[:, None] - y[None, :])[pairs]) / dx[pairs]))
    return float(np.median(y - slope * x) + slope * at)


def interpolated_mask_boxes(
    frames: tuple[int, ...],
    mask_boxes: Float[Tensor, "V N 4"],
    mask_visible: Bool[Tensor, "V N"],
    at_view: int = 0,
) -> Float[Tensor, "N 4"]:
    """Each instance's mask box at view ``at_view``'s frame, linearly interpolated (by frame
    number) between its nearest visible other views before and after it; the nearest visible
    view's box where it has views on one side only; zeros where it has none. The start of a
    target-frame track fill (``RobustConfig.track_fill_window``): a car with no mask of its own
    in the target frame starts from where its track says its mask would be.

    Args:
        frames: (V,) frame number of each view.
        mask_boxes: (V, N, 4) tight mask boxes, pixels.
        mask_visible: (V, N).

    Example:
        >>> boxes = torch.tensor([[[0.0, 0, 0, 0]], [[10.0, 10, 20, 20]], [[20.0, 10, 40, 20]]])
        >>> interpolated_mask_boxes((5, 4, 8), boxes, torch.tensor([[False], [True], [True]]))
        tensor([[12.5000, 10.0000, 25.0000, 20.0000]])
    """
    frame = torch.as_tensor(frames, dtype=mask_boxes.dtype, device=mask_boxes.device)
    offset = frame - frame[at_view]
    result = torch.zeros_like(mask_boxes[at_view])
    for n in range(mask_boxes.shape[1]):
        seen = mask_visible[:, n].clone()
        seen[at_view] = False
        before = (seen & (offset < 0)).nonzero().flatten()
        after = (seen & (offset > 0)).nonzero().flatten()
        if len(before) and len(after):
            b, a = before[offset[before].argmax()], after[offset[after].argmin()]
            share = -offset[b] / (offset[a] - offset[b])
            result[n] = mask_boxes[b, n] + share * (mask_boxes[a, n] - mask_boxes[b, n])
        elif len(before) or len(after):
            near = seen.nonzero().flatten()
            result[n] = mask_boxes[near[offset[near].abs().argmin()], n]
    return result



def near_yaw_choice(
    loss: Float[Tensor, "K N"], near: Bool[Tensor, " N"], margin: float
) -> Int[Tensor, " N"]:
    """Per box, the yaw hypothesis with the lowest projection loss where the box is ``near`` and
    that loss is below hypothesis 0's (the start's own yaw, refitted) by more than the relative
    ``margin``; hypothesis 0 otherwise.

    >>> loss = torch.tensor([[10.0, 10.0, 10.0], [8.0, 9.95, 5.0]])
    >>> near_yaw_choice(loss, torch.tensor([True, True, False]), 0.01).tolist()
    [1, 0, 0]
    """
    best_loss, best = loss.min(dim=0)
    better = best_loss < loss[0] * (1.0 - margin)
    return torch.where(near & better, best, torch.zeros_like(best))

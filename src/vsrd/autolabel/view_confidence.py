"""Confidence from view consistency: does the box fit the masks in *all* the views that saw
the target (its optimisation views and its group), and did they see it?

The paper's confidence (:mod:`vsrd.autolabel.confidence`) is the mean 2D IoU over the group's
frames: consecutive frames around the target, often only a few, where a box's depth error barely
shows (no parallax), and where a car cut by the image border fits its clipped mask box whatever
its depth. Here:

``C_n = mean_v IoU(proj_vn, mask_vn) * (seen_n / V) ** visible_power``
(``visible_power`` = ``robust.confidence_visible_power``, 0.25)

over the ``V`` views given (the target's optimisation views and its group frames), the mean
over the views where instance ``n`` has a mask (``seen_n`` of them): wide-baseline views expose
depth errors, and a car seen in few views (near, cut by the border, occluded) is less certain.
Projected boxes may come from :func:`vsrd.autolabel.robust.clearance_projected_boxes`, so a
right box is not marked down for the gap between a mask's bottom and the box's bottom corner.
On exact synthetic data (55 boxes of 6 targets) Spearman with the BEV IoU at the target frame
rose from 0.57 (paper) to 0.81 (bench/autolabel_robust.md). Under segmenter-like masks (missed
masks of right boxes) the power 0.25 ranks better than 0.5: rescoring the same boxes offline,
Spearman 0.53-0.71 -> 0.65-0.75 over five runs of 28-39 boxes (exact and segmenter + pose).
"""

from __future__ import annotations

import numpy as np
import torch
from jaxtyping import Bool, Float
from torch import Tensor

from vsrd.autolabel.config import AutolabelConfig
from vsrd.autolabel.losses import box_iou
from vsrd.autolabel.robust import bounded_mask_boxes, project_mask_boxes
from vsrd.autolabel.views import TargetViews


def view_consistency_confidence(
    projected: Float[Tensor, "V N 4"],
    projected_valid: Bool[Tensor, "V N"],
    mask_boxes: Float[Tensor, "V N 4"],
    mask_visible: Bool[Tensor, "V N"],
    visible_power: float = 0.5,
    reduction: str = "mean",
) -> Float[Tensor, " N"]:
    """Per box, the mean IoU of its projections with its instance's mask boxes over the views
    where that instance has a mask, times the share of views with a mask to ``visible_power``;
    in [0, 1], 0 for a box whose instance is never seen.

    Args:
        projected: the boxes' 2D boxes in each view (pixels); column ``n`` is instance ``n``.
        projected_valid: whether box ``n`` projects into view ``v`` (IoU 0 where not).
        mask_boxes: the instances' tight mask boxes (pixels), same columns.
        mask_visible: whether instance ``n`` has a mask in view ``v``.
        reduction: "mean" or "median" of the IoUs over the views with a mask.

    Example:
        >>> box = torch.tensor([[[0.0, 0.0, 10.0, 10.0]]]).repeat(4, 1, 1)
        >>> seen = torch.tensor([[True], [True], [False], [False]])
        >>> view_consistency_confidence(box, torch.ones(4, 1, dtype=torch.bool), box, seen)
        tensor([0.7071])
    """
    with torch.no_grad():
        iou = box_iou(projected, mask_boxes) * projected_valid.to(projected.dtype)
        seen = mask_visible.to(projected.dtype)
        count = seen.sum(dim=0)
        if reduction == "median":
            typical = torch.where(mask_visible, iou, torch.nan).nanmedian(dim=0).values
            typical = torch.nan_to_num(typical, nan=0.0)
        elif reduction == "mean":
            typical = (iou * seen).sum(dim=0) / count.clamp(min=1.0)
        else:
            raise ValueError(f"reduction must be 'mean' or 'median', got {reduction!r}")
        share = count / max(projected.shape[0], 1)
        return (typical * share**visible_power).clamp(0.0, 1.0)


def score_view_consistency(
    centre: np.ndarray,
    size: np.ndarray,
    yaw: np.ndarray,
    instance_ids: tuple[int, ...],
    views: TargetViews,
    config: AutolabelConfig,
) -> np.ndarray:
    """:func:`view_consistency_confidence` of optimised boxes (aligned frame; box ``n`` belongs
    to ``instance_ids[n]``) over ``views`` (e.g. the target's optimisation and group frames),
    projected as the loop projects them for the masks
    (:func:`vsrd.autolabel.robust.project_mask_boxes`); with ``views.mask_edge_cuts`` a cut edge
    is compared as the loss compares it, a bound (:func:`vsrd.autolabel.robust.bounded_mask_boxes`:
    a box reaching behind its occluder is not marked down), and the confidence is multiplied by
    ``(1 - cut_share) ** robust.confidence_cut_power`` (:func:`cut_share`). (N,) in [0, 1]."""
    projected, valid = project_mask_boxes(
        torch.from_numpy(centre).float(), torch.from_numpy(size).float(),
        torch.from_numpy(yaw).float(), views.aligned_to_view.cpu(), views.intrinsics.cpu(),
        views.image_size, config.optim.projection_near, config.robust,
    )
    column = {instance_id: c for c, instance_id in enumerate(views.instance_ids)}
    columns = torch.tensor([column[i] for i in instance_ids], dtype=torch.long)
    cuts = None if views.mask_edge_cuts is None else views.mask_edge_cuts.cpu()[:, columns]
    mask_boxes = bounded_mask_boxes(projected, views.mask_boxes.cpu()[:, columns], cuts)
    confidence = view_consistency_confidence(
        projected, valid, mask_boxes, views.mask_visible.cpu()[:, columns],
        visible_power=config.robust.confidence_visible_power,
        reduction=config.robust.confidence_view_reduction,
    )
    if cuts is not None:
        confidence = confidence * (1 - cut_share(cuts, views.mask_visible.cpu()[:, columns])) ** (
            config.robust.confidence_cut_power)
    return confidence.double().numpy()


def cut_share(cuts: Bool[Tensor, "V N 4"], mask_visible: Bool[Tensor, "V N"]) -> Float[Tensor, " N"]:
    """Per box, the share of its mask box edges cut by a nearer car over the views where it has
    a mask (0 where it has none).

    Example:
        >>> cuts = torch.tensor([[[True, False, False, False]], [[False] * 4]])
        >>> cut_share(cuts, torch.ones(2, 1, dtype=torch.bool))
        tensor([0.1250])
    """
    seen = mask_visible.to(torch.float32)
    return (cuts.to(torch.float32).mean(dim=-1) * seen).sum(dim=0) / seen.sum(dim=0).clamp(min=1.0)

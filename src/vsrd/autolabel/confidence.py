"""Confidence of optimised boxes (paper Sec. 3.2.1): how well their reprojections fit the mask
boxes over the frames of a group, after a Hungarian matching on the same criterion.

Cost ``Q_nm = mean_v (1 - IoU(proj_vn, mask_vm))`` over the views ``v`` where mask ``m`` is
visible; a box that projects outside view ``v`` (``projected_valid`` false) has IoU 0 there.
Confidence ``C_n = mean_v IoU(proj_vn, mask_v,match(n))`` over the same views.
"""

from __future__ import annotations

import torch
from jaxtyping import Bool, Float, Int
from torch import Tensor

from vsrd.autolabel.losses import box_iou
from vsrd.autolabel.matching import hungarian_match


def mean_iou_matrix(
    projected: Float[Tensor, "V N 4"],
    projected_valid: Bool[Tensor, "V N"],
    mask_boxes: Float[Tensor, "V M 4"],
    mask_visible: Bool[Tensor, "V M"],
) -> Float[Tensor, "N M"]:
    """Mean IoU of every projected box with every mask box over the views where the mask is
    visible (0 for a mask visible in no view)."""
    views, num_boxes, num_masks = projected.shape[0], projected.shape[1], mask_boxes.shape[1]
    pairs_shape = (views, num_boxes, num_masks, 4)
    iou = box_iou(
        projected[:, :, None, :].expand(pairs_shape), mask_boxes[:, None, :, :].expand(pairs_shape)
    )
    iou = iou * projected_valid[:, :, None].to(iou.dtype)
    counted = mask_visible[:, None, :].to(iou.dtype)
    views = counted.sum(dim=0)
    return (iou * counted).sum(dim=0) / views.clamp(min=1.0)


def confidence_scores(
    projected: Float[Tensor, "V N 4"],
    projected_valid: Bool[Tensor, "V N"],
    mask_boxes: Float[Tensor, "V M 4"],
    mask_visible: Bool[Tensor, "V M"],
) -> tuple[Int[Tensor, " N"], Float[Tensor, " N"]]:
    """Match boxes to masks (Hungarian on ``Q = 1 - mean IoU``) and score them.

    Args:
        projected: reprojected optimised boxes per view, pixels.
        projected_valid: whether box ``n`` projects into view ``v`` at all.
        mask_boxes: tight boxes of the instance masks per view, pixels.
        mask_visible: whether instance ``m`` has a mask in view ``v``.

    Returns:
        ``match[n]``: index into M, or -1 for a box left unmatched (N > M) or matched to a mask
        never visible; ``confidence[n]`` in [0, 1] (0 where unmatched).
    """
    with torch.no_grad():
        num_boxes = projected.shape[1]
        match = torch.full((num_boxes,), -1, dtype=torch.long, device=projected.device)
        confidence = torch.zeros(num_boxes, dtype=projected.dtype, device=projected.device)
        if num_boxes == 0 or mask_boxes.shape[1] == 0:
            return match, confidence
        mean_iou = mean_iou_matrix(projected, projected_valid, mask_boxes, mask_visible)
        rows, cols = hungarian_match(1.0 - mean_iou)
        seen = mask_visible.any(dim=0)[cols]
        rows, cols = rows[seen], cols[seen]
        match[rows] = cols
        confidence[rows] = mean_iou[rows, cols].clamp(0.0, 1.0)
        return match, confidence

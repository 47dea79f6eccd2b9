"""Losses of the auto-labeler (paper Sec. 3.1.6); the matching they rely on is in
:mod:`vsrd.autolabel.matching`.

2D boxes are ``(x1, y1, x2, y2)`` in pixels with ``x2 >= x1``, ``y2 >= y1``.
"""

from __future__ import annotations

import torch
from jaxtyping import Bool, Float
from torch import Tensor

BOX_EPSILON = 1e-9
"""Guards the divisions of IoU and DIoU (square pixels)."""

PROBABILITY_CLAMP = 1e-6
"""Rendered labels are clamped to [eps, 1 - eps] before the BCE (as the released code)."""


def _area(boxes: Float[Tensor, "*b 4"]) -> Float[Tensor, "*b"]:
    width = (boxes[..., 2] - boxes[..., 0]).clamp(min=0)
    height = (boxes[..., 3] - boxes[..., 1]).clamp(min=0)
    return width * height


def _intersection(a: Float[Tensor, "*b 4"], b: Float[Tensor, "*b 4"]) -> Float[Tensor, "*b"]:
    low = torch.maximum(a[..., :2], b[..., :2])
    high = torch.minimum(a[..., 2:], b[..., 2:])
    extent = (high - low).clamp(min=0)
    return extent[..., 0] * extent[..., 1]


def box_iou(a: Float[Tensor, "*b 4"], b: Float[Tensor, "*b 4"]) -> Float[Tensor, "*b"]:
    """Intersection over union of axis-aligned boxes, in [0, 1] (0 for two empty boxes).

    Example:
        >>> box_iou(torch.tensor([0.0, 0.0, 2.0, 2.0]), torch.tensor([1.0, 0.0, 3.0, 2.0]))
        tensor(0.3333)
    """
    intersection = _intersection(a, b)
    union = _area(a) + _area(b) - intersection
    return intersection / (union + BOX_EPSILON)


def box_diou(a: Float[Tensor, "*b 4"], b: Float[Tensor, "*b 4"]) -> Float[Tensor, "*b"]:
    """Distance-IoU (Zheng et al. 2020): ``IoU - rho^2 / c^2`` with ``rho`` the distance of the
    box centres and ``c`` the diagonal of the smallest box enclosing both; in [-1, 1].

    Example:
        >>> box_diou(torch.tensor([0.0, 0.0, 1.0, 1.0]), torch.tensor([2.0, 0.0, 3.0, 1.0]))
        tensor(-0.4000)
    """
    centre_a = (a[..., :2] + a[..., 2:]) / 2
    centre_b = (b[..., :2] + b[..., 2:]) / 2
    centre_distance = ((centre_a - centre_b) ** 2).sum(dim=-1)
    enclosing = torch.maximum(a[..., 2:], b[..., 2:]) - torch.minimum(a[..., :2], b[..., :2])
    diagonal = (enclosing**2).sum(dim=-1)
    return box_iou(a, b) - centre_distance / (diagonal + BOX_EPSILON)


def projection_loss(
    projected: Float[Tensor, "V N 4"],
    mask_boxes: Float[Tensor, "V N 4"],
    visible: Bool[Tensor, "V N"],
    huber_weight: float = 1.0,
    diou_weight: float = 0.1,
) -> Float[Tensor, ""]:
    """Multi-view projection loss: ``huber_weight * smooth_l1(projected, mask box)`` (beta 1 px,
    mean over the 4 coordinates) ``+ diou_weight * (1 - DIoU)``, averaged over the visible
    (view, instance) pairs; ``mask_boxes[v, n]`` is the box matched to instance ``n``.

    Returns 0 (still attached to ``projected``) when nothing is visible.

    Example:
        >>> box = torch.tensor([[[0.0, 0.0, 10.0, 10.0]]])
        >>> float(projection_loss(box, box, torch.tensor([[True]])))
        0.0
    """
    huber = torch.nn.functional.smooth_l1_loss(projected, mask_boxes, reduction="none", beta=1.0)
    diou_term = 1 - box_diou(projected, mask_boxes)
    per_pair = huber_weight * huber.mean(dim=-1) + diou_weight * diou_term
    weights = visible.to(per_pair.dtype)
    return (per_pair * weights).sum() / weights.sum().clamp(min=1.0)


def projection_loss_per_instance(
    projected: Float[Tensor, "V N 4"],
    mask_boxes: Float[Tensor, "V N 4"],
    visible: Bool[Tensor, "V N"],
    huber_weight: float = 1.0,
    diou_weight: float = 0.1,
) -> Float[Tensor, " N"]:
    """:func:`projection_loss` of each instance column alone: the same per-pair terms averaged
    over the views where that instance is visible (0 for one visible nowhere).

    Example:
        >>> box = torch.tensor([[[0.0, 0.0, 10.0, 10.0], [0.0, 0.0, 10.0, 10.0]]])
        >>> projection_loss_per_instance(box, box + 2, torch.tensor([[True, False]]))
        tensor([1.5557, 0.0000])
    """
    huber = torch.nn.functional.smooth_l1_loss(projected, mask_boxes, reduction="none", beta=1.0)
    diou_term = 1 - box_diou(projected, mask_boxes)
    per_pair = huber_weight * huber.mean(dim=-1) + diou_weight * diou_term
    weights = visible.to(per_pair.dtype)
    return (per_pair * weights).sum(dim=0) / weights.sum(dim=0).clamp(min=1.0)


def size_prior_penalty(
    size: Float[Tensor, "N 3"],
    prior: tuple[float, float, float],
    sigma: tuple[float, float, float],
) -> Float[Tensor, " N"]:
    """Per box, ``sum_d ((log size[n, d] - log prior[d]) / sigma[d])^2 / 2`` over (length,
    height, width) in metres: the negative log of a log-normal size prior, up to a constant.

    Example:
        >>> size_prior_penalty(torch.tensor([[4.6, 1.6, 1.84], [4.6 * 1.1, 1.6, 1.84]]),
        ...                    (4.6, 1.6, 1.84), (0.1, 0.1, 0.1))
        tensor([0.0000, 0.4542])
    """
    log_prior = torch.log(size.new_tensor(prior))
    scaled = (torch.log(size) - log_prior) / size.new_tensor(sigma)
    return 0.5 * (scaled**2).sum(dim=-1)


def silhouette_loss(
    rendered: Float[Tensor, "R N"], targets: Float[Tensor, "R N"]
) -> Float[Tensor, ""]:
    """Binary cross entropy between rendered soft instance labels and the soft target masks at
    the sampled pixels, mean over rays and instances (rendered clamped to ``[eps, 1 - eps]``)."""
    clamped = rendered.clamp(PROBABILITY_CLAMP, 1.0 - PROBABILITY_CLAMP)
    return torch.nn.functional.binary_cross_entropy(clamped, targets)


def silhouette_loss_part(
    rendered: Float[Tensor, "R N"],
    targets: Float[Tensor, "R N"],
    weights: Float[Tensor, "R N"],
    total_weight: Float[Tensor, ""],
) -> Float[Tensor, ""]:
    """One part of the rays' share of the (weighted) silhouette BCE: the weighted sum of its
    terms over ``total_weight``, the weights' sum over all rays. Summed over parts that cover
    the rays, it is :func:`silhouette_loss` (weights 1) or the weighted BCE of
    :func:`vsrd.autolabel.robust.weighted_silhouette_loss`.

    Example:
        >>> r, t = torch.tensor([[0.9, 0.2], [0.4, 0.7]]), torch.tensor([[1.0, 0.0], [0.0, 1.0]])
        >>> ones = torch.ones(2, 2)
        >>> parts = sum(silhouette_loss_part(r[i:i + 1], t[i:i + 1], ones[i:i + 1], ones.sum())
        ...             for i in range(2))
        >>> bool(torch.isclose(parts, silhouette_loss(r, t)))
        True
    """
    clamped = rendered.clamp(PROBABILITY_CLAMP, 1.0 - PROBABILITY_CLAMP)
    terms = torch.nn.functional.binary_cross_entropy(clamped, targets, reduction="none")
    return (terms * weights).sum() / total_weight

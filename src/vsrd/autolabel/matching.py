"""Assignment of optimised boxes to mask instances: the Hungarian solver and the paper's
instance matching (``-DIoU`` in the target view, reused in every source view by instance id).

2D boxes are ``(x1, y1, x2, y2)`` in pixels.
"""

from __future__ import annotations

import numpy as np
import torch
from jaxtyping import Float, Int
from scipy.optimize import linear_sum_assignment
from torch import Tensor

from vsrd.autolabel.losses import box_diou


def hungarian_match(cost: Float[Tensor, "N M"]) -> tuple[Int[Tensor, " K"], Int[Tensor, " K"]]:
    """Minimum-cost assignment (scipy's ``linear_sum_assignment``); ``K = min(N, M)`` pairs,
    rows sorted. Raises ``ValueError`` on NaN or infinite costs.

    Example:
        >>> hungarian_match(torch.tensor([[1.0, 0.0], [0.0, 1.0]]))
        (tensor([0, 1]), tensor([1, 0]))
    """
    values = cost.detach().cpu().double().numpy()
    if not np.isfinite(values).all():
        raise ValueError("matching cost contains NaN or infinite values")
    rows, cols = linear_sum_assignment(values)
    return (
        torch.as_tensor(rows, dtype=torch.long, device=cost.device),
        torch.as_tensor(cols, dtype=torch.long, device=cost.device),
    )


def match_instances(
    projected: Float[Tensor, "N 4"], mask_boxes: Float[Tensor, "N 4"]
) -> Int[Tensor, " N"]:
    """Instance column of each box: Hungarian matching on ``-DIoU`` between the boxes'
    projections and the mask boxes of one view (the target view), pixels.

    Example:
        >>> boxes = torch.tensor([[0.0, 0.0, 10.0, 10.0], [50.0, 0.0, 60.0, 10.0]])
        >>> match_instances(boxes, boxes.flip(0))
        tensor([1, 0])
    """
    pairs = (projected.shape[0], mask_boxes.shape[0], 4)
    cost = -box_diou(projected[:, None, :].expand(pairs), mask_boxes[None, :, :].expand(pairs))
    rows, cols = hungarian_match(cost.detach().cpu())
    instance_of_box = torch.empty(projected.shape[0], dtype=torch.long)
    instance_of_box[rows] = cols
    return instance_of_box.to(projected.device)

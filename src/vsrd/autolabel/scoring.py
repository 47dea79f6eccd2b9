"""Optimised boxes carried into every frame of their target's group (static world): one
projection (:func:`project_group`) serves the confidence (:func:`score_boxes`, paper Sec.
3.2.1 via :mod:`vsrd.autolabel.confidence`) and the labels (:mod:`vsrd.autolabel.outputs`).

Frames: boxes in the target's aligned frame; ``group_views.aligned_to_view`` carries them into
each group frame's camera. Metres, radians, pixels.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from jaxtyping import Bool, Float
from torch import Tensor

from vsrd.autolabel.confidence import confidence_scores
from vsrd.autolabel.loop import OptimisedBoxes
from vsrd.autolabel.views import TargetViews
from vsrd.geometry import project_boxes


@dataclass(frozen=True)
class GroupProjection:
    """The boxes' 2D boxes in every group frame (CPU)."""

    boxes2d: Float[Tensor, "V N 4"]
    """(x1, y1, x2, y2) pixels, clipped to the image; zeros where not valid."""
    valid: Bool[Tensor, "V N"]
    """Whether box ``n`` projects into frame ``v`` (in front of ``near``, inside the image)."""


def project_group(boxes: OptimisedBoxes, group_views: TargetViews, near: float) -> GroupProjection:
    """Project the optimised boxes into every group frame, edges clipped at ``near`` metres."""
    projected, valid = project_boxes(
        torch.from_numpy(boxes.centre).float(), torch.from_numpy(boxes.size).float(),
        torch.from_numpy(boxes.yaw).float(), group_views.aligned_to_view.cpu(),
        group_views.intrinsics.cpu(), group_views.image_size, near,
    )
    return GroupProjection(projected, valid)


def score_boxes(projection: GroupProjection, group_views: TargetViews) -> np.ndarray:
    """Confidence of each box: Hungarian-matched mean 2D IoU with the mask boxes over the
    group's frames. (N,) in [0, 1]."""
    _, confidence = confidence_scores(
        projection.boxes2d, projection.valid, group_views.mask_boxes.cpu(),
        group_views.mask_visible.cpu(),
    )
    return confidence.double().numpy()

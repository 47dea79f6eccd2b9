"""Which labelled cars become training targets, and which become "don't care" regions.

Ground truth holds every car with a mask: cars a few pixels tall, cars hidden behind others but
for a sliver, cars 1-2 m away whose 3D centre projects outside the image. None of these can be
regressed from the image (a 4-pixel sliver says nothing about a car's 3D centre, an off-image
centre needs an offset of tens of cells), and together they were most of the ground truth of the
synthetic benchmark (70 % of its training boxes under 25 px tall). Trained on, they dominated
the regression losses and taught the heatmap to fire on nothing. Pseudo labels mostly lack them
because auto-labeling needs enough mask in enough frames. The same rule applies to every label
source, so pseudo labels and ground truth are trained on comparable targets:

- a car is a *target* when its depth is at least ``near``, its 2D box at least ``min_box_height``
  tall (and ``min_box_side`` on every side), its projected 3D centre inside the input image
  (``centre_in_image``), and its 2D box covers at least ``min_visible_fraction`` of its projected
  3D box (clipped to the image; the rest is occluded);
- every other car with a box on the image is *ignored* (``ignore_regions``): heatmap cells inside
  its 2D box are neither positives nor negatives, as KITTI's DontCare regions are;
- optionally (``ignore_unlabelled_masks``), so is every instance mask of the frame that no label
  accounts for (:func:`unlabelled_mask_boxes`): pseudo labels leave out cars that auto-labeling
  could not fit, and those would otherwise be background.

All quantities in the network input's pixels and the camera frame (metres).
"""

from __future__ import annotations

import numpy as np
import torch
from jaxtyping import Bool, Float
from torch import Tensor

from vsrd.detector.config import OUTPUT_STRIDE, TargetConfig
from vsrd.geometry import box_corners, project_points, projected_box_2d
from vsrd.iou import iou_2d


def box_area(boxes: Float[Tensor, "N 4"]) -> Float[Tensor, "N"]:
    """Area of (x1, y1, x2, y2) boxes, pixels^2 (0 for inverted boxes)."""
    return (boxes[:, 2] - boxes[:, 0]).clamp(min=0) * (boxes[:, 3] - boxes[:, 1]).clamp(min=0)


def visible_fraction(
    centre: Float[Tensor, "N 3"],
    size: Float[Tensor, "N 3"],
    yaw: Float[Tensor, "N"],
    box2d: Float[Tensor, "N 4"],
    intrinsics: Float[Tensor, "3 3"],
    input_size: tuple[int, int],
) -> Float[Tensor, "N"]:
    """Area of the (mask's) 2D box over the area of the projected 3D box, both clipped to the
    image: about 1 for an unoccluded car, small for a car mostly hidden behind others."""
    width, height = input_size
    projected, valid = projected_box_2d(
        box_corners(centre, size, yaw), intrinsics.expand(centre.shape[0], 3, 3), input_size
    )
    limits = torch.tensor([width - 1, height - 1, width - 1, height - 1], dtype=box2d.dtype)
    clipped = torch.minimum(box2d.clamp(min=0), limits)
    fraction = box_area(clipped) / box_area(projected).clamp(min=1.0)
    return torch.where(valid, fraction.clamp(max=1.0), torch.zeros_like(fraction))


def select_targets(
    centre: Float[Tensor, "N 3"],
    size: Float[Tensor, "N 3"],
    yaw: Float[Tensor, "N"],
    box2d: Float[Tensor, "N 4"],
    intrinsics: Float[Tensor, "3 3"],
    input_size: tuple[int, int],
    config: TargetConfig,
) -> tuple[Bool[Tensor, "N"], Bool[Tensor, "N"]]:
    """(target, ignored) flags of each labelled car (see the module docstring).

    A car is ignored when it is not a target, ``config.ignore_regions`` is on and its 2D box
    overlaps the image; otherwise a non-target is simply left out (a negative).
    """
    width, height = input_size
    sides = torch.stack([box2d[:, 2] - box2d[:, 0], box2d[:, 3] - box2d[:, 1]], dim=-1)
    target = (centre[:, 2] >= config.near) & (sides.amin(dim=-1) >= config.min_box_side)
    target &= sides[:, 1] >= config.min_box_height
    if config.centre_in_image:
        safe = torch.where(target[:, None], centre, torch.ones_like(centre))
        uv = project_points(safe, intrinsics)
        target &= (uv[:, 0] >= 0) & (uv[:, 0] <= width - 1) & (uv[:, 1] >= 0) & (uv[:, 1] <= height - 1)
    if config.min_visible_fraction > 0 and centre.shape[0] > 0:
        safe = torch.where(target[:, None], centre, torch.ones_like(centre))
        fraction = visible_fraction(safe, size, yaw, box2d, intrinsics, input_size)
        target &= fraction >= config.min_visible_fraction
    on_image = (box2d[:, 2] > 0) & (box2d[:, 0] < width - 1) & (box2d[:, 3] > 0) & (box2d[:, 1] < height - 1)
    ignored = ~target & on_image & config.ignore_regions
    return target, ignored


def ignore_map(
    box2d: Float[Tensor, "N 4"], shape: tuple[int, int]
) -> Float[Tensor, "H W"]:
    """1 on heatmap cells (stride :data:`OUTPUT_STRIDE`) that any of the 2D boxes (input
    pixels) touches, else 0."""
    cells_h, cells_w = shape
    ignore = torch.zeros(cells_h, cells_w, dtype=torch.float32)
    for x1, y1, x2, y2 in box2d.tolist():
        left = max(int(x1 // OUTPUT_STRIDE), 0)
        top = max(int(y1 // OUTPUT_STRIDE), 0)
        right = min(int(x2 // OUTPUT_STRIDE), cells_w - 1)
        bottom = min(int(y2 // OUTPUT_STRIDE), cells_h - 1)
        if right >= left and bottom >= top:
            ignore[top : bottom + 1, left : right + 1] = 1.0
    return ignore


def unlabelled_mask_boxes(
    mask_boxes: Float[np.ndarray, "M 4"], label_boxes: Float[np.ndarray, "N 4"], min_iou: float
) -> Float[np.ndarray, "K 4"]:
    """The mask boxes that no label box matches: 2D IoU < ``min_iou`` with every label box.

    Args:
        mask_boxes: (M, 4) tight boxes ``(x1, y1, x2, y2)`` of a frame's instance masks, pixels.
        label_boxes: (N, 4) the 2D boxes of the frame's labels, same pixels.
        min_iou: IoU at which a label accounts for a mask.

    Returns:
        (K, 4) the unmatched mask boxes, in input order.
    """
    mask_boxes = np.asarray(mask_boxes, dtype=np.float64).reshape(-1, 4)
    label_boxes = np.asarray(label_boxes, dtype=np.float64).reshape(-1, 4)
    if mask_boxes.shape[0] == 0 or label_boxes.shape[0] == 0:
        return mask_boxes
    overlap = iou_2d(mask_boxes[:, None, :], label_boxes[None, :, :])
    return mask_boxes[~(overlap >= min_iou).any(axis=1)]

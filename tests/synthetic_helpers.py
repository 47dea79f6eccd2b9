"""Helpers the synthetic-generator tests share (a module, not a test file to import from)."""

from __future__ import annotations

import numpy as np
import torch

from vsrd.geometry import box_corners, projected_box_2d


def projected_gt_boxes(sequence, ground_truth, frame: int) -> dict[int, np.ndarray]:
    """Projected (x1, y1, x2, y2) of every GT box at a frame, through vsrd.geometry."""
    result = {}
    pose = sequence.frame(frame).cam_to_world
    intrinsics = torch.tensor(sequence.intrinsics)
    for box in ground_truth.in_camera(frame, pose):
        corners = box_corners(
            torch.tensor(box.centre), torch.tensor(box.size_lhw), torch.tensor(box.yaw, dtype=torch.float64)
        )
        projected, valid = projected_box_2d(corners, intrinsics, sequence.image_size)
        if bool(valid):
            result[box.instance_id] = projected.numpy()
    return result

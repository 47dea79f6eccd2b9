"""A camera driving past two cars for the motion-model tests: one parked, one driving ahead.

The camera drives forward at 10 m/s; nine views from -0.4 s to +0.4 s around the target (view 0
at 0 s). Car 1 is parked 4 m left, 14 m ahead; car 2 drives ahead at 9 m/s, 2 m right, 18 m
ahead; both rest on the ground plane ``CAMERA_HEIGHT`` below the camera, heading along the
optical axis. Frame: the target's gravity-aligned frame; metres, seconds, pixels.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from vsrd.autolabel.motion import boxes_at_views, project_boxes_per_view
from vsrd.autolabel.views import TargetViews

INTRINSICS = torch.tensor([[500.0, 0.0, 320.0], [0.0, 500.0, 120.0], [0.0, 0.0, 1.0]])
IMAGE_SIZE = (640, 240)
CAMERA_HEIGHT = 1.55


@dataclass(frozen=True)
class DrivingScene:
    """The views (mask boxes from ``project``), the cars' true target-time boxes and their
    boxes at each view's time (``view_centre`` (V, 2, 3), ``view_yaw`` (V, 2))."""

    views: TargetViews
    truth: torch.Tensor
    size: torch.Tensor
    yaw: torch.Tensor
    view_centre: torch.Tensor
    view_yaw: torch.Tensor


def views_of_cars(truth, size, yaw, speed, yaw_rate, moving, dt,
                  project=None) -> tuple[TargetViews, torch.Tensor, torch.Tensor]:
    """Views of cars (true target-time ``truth`` centres (N, 3), ``size`` (N, 3), ``yaw`` (N,),
    ``speed`` m/s, ``yaw_rate`` rad/s, ``moving`` flags) from a camera driving forward at 10
    m/s, one view per time offset ``dt`` (s, view 0 the target); mask boxes from ``project``
    (default: the boxes' own 2D boxes per view). Returns the views and the cars' boxes at each
    view's time (``view_centre`` (V, N, 3), ``view_yaw`` (V, N))."""
    project = project_boxes_per_view if project is None else project
    aligned_to_view = torch.eye(4).repeat(len(dt), 1, 1)
    aligned_to_view[:, 2, 3] = -10.0 * dt
    view_centre, view_yaw = boxes_at_views(truth, size, yaw, speed, yaw_rate, moving, dt,
                                           CAMERA_HEIGHT)
    mask_boxes, visible = project(view_centre, size, view_yaw, aligned_to_view, INTRINSICS,
                                  IMAGE_SIZE, 0.1)
    views = TargetViews(frames=tuple(range(len(dt))), instance_ids=tuple(range(1, len(truth) + 1)),
                        intrinsics=INTRINSICS, image_size=IMAGE_SIZE,
                        aligned_to_camera=torch.eye(3), aligned_to_view=aligned_to_view,
                        mask_boxes=mask_boxes, mask_visible=visible, instance_sdfs=None,
                        timestamps=dt)
    return views, view_centre, view_yaw


def driving_scene(project=None) -> DrivingScene:
    """The scene, its mask boxes ``project(view_centre, size, view_yaw, aligned_to_view,
    intrinsics, image_size, near)`` (default: the boxes' own 2D boxes per view)."""
    dt = torch.tensor([0.0, -0.4, -0.3, -0.2, -0.1, 0.1, 0.2, 0.3, 0.4])
    size = torch.tensor([[4.2, 1.5, 1.8], [4.4, 1.6, 1.8]])
    truth = torch.tensor([[-4.0, CAMERA_HEIGHT - 0.75, 14.0], [2.0, CAMERA_HEIGHT - 0.8, 18.0]])
    yaw = torch.tensor([-math.pi / 2, -math.pi / 2])
    views, view_centre, view_yaw = views_of_cars(
        truth, size, yaw, torch.tensor([0.0, 9.0]), torch.zeros(2), torch.tensor([False, True]),
        dt, project)
    return DrivingScene(views, truth, size, yaw, view_centre, view_yaw)

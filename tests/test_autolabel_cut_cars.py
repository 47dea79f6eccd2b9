"""Cars cut by the image's side border (issue 12): the top and bottom of their mask boxes are
bounds (``RobustConfig.border_cut_bounds``), so the projection loss stops preferring a car
shortened at its unseen end."""

from __future__ import annotations

import cv2
import numpy as np
import torch

from vsrd.autolabel.losses import projection_loss
from vsrd.autolabel.robust import bounded_mask_boxes
from vsrd.autolabel.views import side_border_cuts
from vsrd.conventions import BOX_EDGES
from vsrd.geometry import box_corners, project_boxes, project_points, points_in_views

K = torch.tensor([[552.0, 0.0, 682.0], [0.0, 552.0, 238.0], [0.0, 0.0, 1.0]], dtype=torch.float64)
IMAGE = (1408, 376)


def clip_polygon(polygon: np.ndarray, axis: int, limit: float, keep_below: bool) -> np.ndarray:
    """One Sutherland-Hodgman pass: the part of a convex polygon ((P, 2), in order) on one side
    of the line ``x[axis] = limit``."""
    inside = lambda p: p[axis] <= limit if keep_below else p[axis] >= limit  # noqa: E731
    out = []
    for index in range(len(polygon)):
        a, b = polygon[index - 1], polygon[index]
        if inside(a) != inside(b):
            out.append(a + (limit - a[axis]) / (b[axis] - a[axis]) * (b - a))
        if inside(b):
            out.append(b)
    return np.array(out).reshape(-1, 2)


def reference_box(corners: torch.Tensor, near: float = 0.1) -> np.ndarray | None:
    """The reference for the visible part's box, computed another way: the convex hull of the
    near-clipped box's projected vertices, clipped to the image rectangle polygon by polygon
    (Sutherland-Hodgman), then its box."""
    points = [corner for corner in corners if corner[2] >= near]
    for start, end in BOX_EDGES:
        a, b = corners[start], corners[end]
        if (a[2] - near) * (b[2] - near) < 0:
            points.append(a + (near - a[2]) / (b[2] - a[2]) * (b - a))
    if not points:
        return None
    pixels = project_points(torch.stack(points), K).numpy()
    polygon = cv2.convexHull(pixels.astype(np.float64).astype(np.float32))[:, 0].astype(np.float64)
    width, height = IMAGE
    for axis, limit, keep_below in ((0, 0.0, False), (0, width - 1.0, True), (1, 0.0, False),
                                    (1, height - 1.0, True)):
        polygon = clip_polygon(polygon, axis, limit, keep_below)
        if not len(polygon):
            return None
    low, high = polygon.min(axis=0), polygon.max(axis=0)
    return np.array([*low, *high]) if (high > low).all() else None


def beside_the_camera(lengths: list[float]) -> tuple[torch.Tensor, torch.Tensor]:
    """A parked car 5 m left of a camera driving past it (views 0.8 m apart), its far (rear)
    end fixed, for each of ``lengths``: the released clipped projections (L, V, 1, 4), and the
    ideal mask boxes of the true 4.6 m car (the box of its projection's part inside the
    image, :func:`reference_box`) (V, 1, 4)."""
    views = torch.eye(4).repeat(5, 1, 1)
    views[:, 2, 3] = -torch.arange(5, dtype=torch.float32) * 0.8
    yaw = torch.tensor([1.5708])
    centre_of = lambda length: torch.tensor([[-5.0, 0.7, 8.0 - length / 2]])  # noqa: E731
    projected = torch.stack([
        project_boxes(centre_of(length), torch.tensor([[length, 1.6, 1.8]]), yaw, views,
                      K.float(), IMAGE, 0.1)[0] for length in lengths])
    corners = box_corners(centre_of(4.6), torch.tensor([[4.6, 1.6, 1.8]]), yaw)
    in_views = points_in_views(corners.expand(5, *corners.shape), views).double()
    masks = torch.tensor(np.stack([reference_box(in_views[v, 0]) for v in range(5)]),
                         dtype=torch.float32)[:, None]
    return projected, masks


def test_side_border_cuts_flag_the_top_and_bottom_of_a_box_at_the_side_border():
    assert side_border_cuts((0, 230, 315, 375), IMAGE).tolist() == [False, True, False, True]
    assert side_border_cuts((900, 230, 1407, 375), IMAGE).tolist() == [False, True, False, True]
    assert not side_border_cuts((5, 230, 315, 375), IMAGE).any()


def test_side_border_bounds_stop_the_projection_loss_from_shortening_a_car_cut_by_the_border():
    lengths = [3.4, 4.0, 4.6]
    projected, masks = beside_the_camera(lengths)
    assert bool((masks[:, 0, 0] == 0).all())  # every view cuts the car's near end
    visible = torch.ones(masks.shape[:2], dtype=torch.bool)
    cuts = torch.from_numpy(np.stack([side_border_cuts(tuple(box.tolist()), IMAGE)
                                      for box in masks[:, 0]]))[:, None]
    plain = [float(projection_loss(p, masks, visible)) for p in projected]
    bounded = [float(projection_loss(p, bounded_mask_boxes(p, masks, cuts), visible)) for p in projected]
    assert plain[0] < plain[1] < plain[2]  # released code: the shorter, the better
    assert bounded[2] <= bounded[1] + 1e-6 and bounded[2] <= bounded[0] + 1e-6

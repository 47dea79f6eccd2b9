"""Cars seen only in part (issue 12): the 2D box of a projection's visible part
(``RobustConfig.visible_projection``), the top and bottom of a mask box at the image's side
border as bounds (``RobustConfig.border_cut_bounds``), cut edges by the strip rule
(``RobustConfig.cut_edge_anywhere``) and the pixels of cars outside the target unknown for the
cars they may hide (``RobustConfig.nearer_occluder_unknown``)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
import torch

from vsrd.autolabel.config import RobustConfig
from vsrd.autolabel.losses import projection_loss
from vsrd.autolabel.robust import (
    behind_other_cars,
    bounded_mask_boxes,
    clearance_projected_boxes,
    mask_edge_cuts,
)
from vsrd.autolabel.views import other_car_bottoms, side_border_cuts
from vsrd.conventions import BOX_EDGES
from vsrd.data.sequence import Instance
from vsrd.geometry import box_corners, project_boxes, project_points, projected_box_2d

K = torch.tensor([[552.0, 0.0, 682.0], [0.0, 552.0, 238.0], [0.0, 0.0, 1.0]], dtype=torch.float64)
IMAGE = (1408, 376)


def random_boxes(count: int, seed: int = 0) -> torch.Tensor:
    """(count, 8, 3) corners of car-sized boxes around and ahead of the camera (some cut by the
    image border, some reaching behind the camera)."""
    generator = torch.Generator().manual_seed(seed)
    uniform = lambda lo, hi: lo + (hi - lo) * torch.rand(count, generator=generator, dtype=torch.float64)  # noqa: E731
    centre = torch.stack([uniform(-12, 12), uniform(0.2, 1.6), uniform(0.0, 30.0)], dim=-1)
    size = torch.stack([uniform(3.5, 5.0), uniform(1.4, 1.8), uniform(1.6, 2.0)], dim=-1)
    return box_corners(centre, size, uniform(-3.1, 3.1))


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


def test_the_visible_box_is_the_clipped_box_for_boxes_inside_the_image():
    corners = random_boxes(300)
    plain, plain_valid = projected_box_2d(corners, K.expand(300, 3, 3), IMAGE)
    visible, valid = projected_box_2d(corners, K.expand(300, 3, 3), IMAGE, visible_only=True)
    pixels = project_points(corners, K.expand(300, 3, 3))
    inside = ((corners[..., 2] > 0.1).all(-1) & (pixels[..., 0] >= 0).all(-1)
              & (pixels[..., 0] <= IMAGE[0] - 1).all(-1) & (pixels[..., 1] >= 0).all(-1)
              & (pixels[..., 1] <= IMAGE[1] - 1).all(-1))
    assert inside.sum() > 30
    assert torch.equal(visible[inside], plain[inside]) and torch.equal(valid[inside], plain_valid[inside])


def test_the_visible_box_of_a_box_cut_by_the_border_is_the_clipped_polygons_box():
    corners = random_boxes(300, seed=1)
    plain, _ = projected_box_2d(corners, K.expand(300, 3, 3), IMAGE)
    visible, valid = projected_box_2d(corners, K.expand(300, 3, 3), IMAGE, visible_only=True)
    errors, tighter = [], 0
    for index in range(300):
        reference = reference_box(corners[index])
        if reference is None:
            continue
        assert bool(valid[index])
        errors.append(np.abs(visible[index].numpy() - reference).max())
        tighter += bool((plain[index] - visible[index]).abs().max() > 10)
    assert tighter > 5  # the clipped box of the whole projection is off by > 10 px for these
    assert max(errors) < 0.1


def test_a_car_whose_near_end_leaves_the_image_keeps_its_top_edge():
    # A parked car beside the camera, its roof 10 cm above the camera, its near end out of the
    # image on the left and behind the camera: the near-plane crossings of its roof edges project
    # far above the car's visible roof.
    corners = box_corners(torch.tensor([-5.0, 0.7, 2.0], dtype=torch.float64),
                          torch.tensor([4.6, 1.6, 1.8], dtype=torch.float64),
                          torch.tensor(1.5, dtype=torch.float64))
    plain, _ = projected_box_2d(corners, K, IMAGE)
    visible, _ = projected_box_2d(corners, K, IMAGE, visible_only=True)
    reference = reference_box(corners)
    assert plain[0] == 0 and visible[0] == 0
    assert reference[1] - plain[1] > 20  # the plain box's top is far above the visible roof
    assert abs(float(visible[1]) - reference[1]) < 0.1


def test_the_visible_box_is_differentiable_in_the_corners():
    corners = box_corners(torch.tensor([-5.0, 0.8, 4.5], dtype=torch.float64),
                          torch.tensor([4.6, 1.5, 1.8], dtype=torch.float64),
                          torch.tensor(1.5, dtype=torch.float64)).requires_grad_(True)
    box, _ = projected_box_2d(corners, K, IMAGE, visible_only=True)
    box[1].backward()  # the top edge: on the border crossing of a roof edge
    assert torch.isfinite(corners.grad).all() and corners.grad.abs().sum() > 0


def test_the_robust_projection_reads_the_option():
    centre = torch.tensor([[-5.0, 0.7, 2.0]])
    size, yaw = torch.tensor([[4.6, 1.6, 1.8]]), torch.tensor([1.5])
    eye = torch.eye(4)[None]
    args = (centre, size, yaw, eye, K.float(), IMAGE, 0.1)
    plain, _ = clearance_projected_boxes(*args, RobustConfig(ground_clearance=0.25))
    visible, _ = clearance_projected_boxes(*args, RobustConfig(ground_clearance=0.25,
                                                                visible_projection=True))
    assert float(visible[0, 0, 1] - plain[0, 0, 1]) > 20
    assert torch.allclose(visible[0, 0, [0, 3]], plain[0, 0, [0, 3]])


def roof_over_occluder() -> tuple[np.ndarray, np.ndarray]:
    """A far car (its roof a strip above a nearer car, its right part seen whole) and the
    nearer car covering its lower left: the far car's left end meets the nearer car only at
    the strip, away from the rows that make its box's left edge."""
    far = np.zeros((40, 60), bool)
    far[10:13, 10:40] = True  # the roof strip, above the nearer car
    far[10:30, 30:50] = True  # the part seen whole
    near = np.zeros((40, 60), bool)
    near[14:40, 0:30] = True
    return far, near


def test_the_strip_rule_finds_a_left_end_hidden_below_a_roof_strip():
    far, near = roof_over_occluder()
    box = (10, 10, 49, 29)
    assert mask_edge_cuts(far, box, near, 3).tolist() == [False, False, False, False]
    assert mask_edge_cuts(far, box, near, 3, anywhere=True).tolist() == [True, False, False, True]


def test_the_pixels_of_a_car_outside_the_target_hide_only_the_cars_behind_it():
    far, near = roof_over_occluder()
    instances = {1: Instance(1, "Car", far, (10, 10, 49, 29)), 9: Instance(9, "Car", near, (0, 14, 29, 39))}
    bottoms = torch.from_numpy(other_car_bottoms(instances, (1, 2), (60, 40)))[None]
    assert int(bottoms[0, 20, 5]) == 39 and int(bottoms[0, 5, 5]) == -1 and int(bottoms[0, 20, 40]) == -1
    # Instance 1 (bottom row 29) may hide behind car 9 (bottom 39); instance 2 is nearer still
    # (bottom 39.5); instance 3 has no mask in the view.
    mask_boxes = torch.tensor([[[10.0, 10, 49, 29], [0, 0, 59, 39.5], [0, 0, 0, 0]]])
    visible = torch.tensor([[True, True, False]])
    pixels = torch.tensor([[5.0, 20.0], [40.0, 20.0]])  # on car 9; on instance 1's own mask
    hidden = behind_other_cars(bottoms, mask_boxes, visible, torch.zeros(2, dtype=torch.long), pixels)
    assert hidden.tolist() == [[True, False, True], [False, False, False]]


@pytest.mark.parametrize("anywhere", [False, True])
def test_cut_edges_are_unchanged_without_an_occluder(anywhere):
    far, _ = roof_over_occluder()
    assert not mask_edge_cuts(far, (10, 10, 49, 29), np.zeros_like(far), 3, anywhere).any()


def beside_the_camera(lengths: list[float]) -> tuple[torch.Tensor, torch.Tensor]:
    """A parked car 5 m left of a camera driving past it (views 0.8 m apart), its far (rear)
    end fixed, for each of ``lengths``: the plain clipped projections (L, V, 1, 4) and the
    ideal mask boxes of the true 4.6 m car (its projection's visible part) (V, 1, 4)."""
    views = torch.eye(4).repeat(5, 1, 1)
    views[:, 2, 3] = -torch.arange(5, dtype=torch.float32) * 0.8
    rear, yaw = 8.0, torch.tensor([1.5708])
    def boxes(length: float, visible_only: bool = False) -> torch.Tensor:
        centre = torch.tensor([[-5.0, 0.7, rear - length / 2]])
        return project_boxes(centre, torch.tensor([[length, 1.6, 1.8]]), yaw, views, K.float(),
                             IMAGE, 0.1, visible_only=visible_only)[0]
    return torch.stack([boxes(length) for length in lengths]), boxes(4.6, visible_only=True)


def test_side_border_bounds_stop_the_projection_loss_from_shortening_a_car_cut_by_the_border():
    lengths = [3.4, 4.0, 4.6]
    projected, masks = beside_the_camera(lengths)
    assert bool((masks[:, 0, 0] == 0).all())  # every view cuts the car's near end
    visible = torch.ones(masks.shape[:2], dtype=torch.bool)
    cuts = torch.from_numpy(np.stack([side_border_cuts(tuple(box.tolist()), IMAGE) for box in masks[:, 0]]))[:, None]
    plain = [float(projection_loss(p, masks, visible)) for p in projected]
    bounded = [float(projection_loss(p, bounded_mask_boxes(p, masks, cuts), visible)) for p in projected]
    assert plain[0] < plain[1] < plain[2]  # released code: the shorter, the better
    assert bounded[2] <= bounded[1] + 1e-6 and bounded[2] <= bounded[0] + 1e-6

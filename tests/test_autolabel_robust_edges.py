"""Edge-level robust pieces of the projection loss: per-edge view weights
(``RobustConfig.edge_weights``) and mask box edges cut by a nearer car as bounds
(``RobustConfig.cut_edge_px``)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from vsrd.autolabel.config import RobustConfig
from vsrd.autolabel.losses import projection_loss
from vsrd.autolabel.robust import (
    bounded_mask_boxes,
    mask_edge_cuts,
    robust_projection_loss,
)
from vsrd.autolabel.views import nearer_car_cuts
from vsrd.data.sequence import Instance
from vsrd.geometry import project_boxes

from test_autolabel_robust import IMAGE, K, TRUE_BOX, driving_views, fit


def edge_gradients(config: RobustConfig, bad_view: int = 4) -> torch.Tensor:
    """d loss / d projected for nine views of the true box; in ``bad_view`` the mask box's right
    edge is 60 px out (a merged neighbour on that side), its other three edges right."""
    views = driving_views(9)
    truth, _ = project_boxes(*TRUE_BOX, views, K, IMAGE, 0.1)
    masks = truth.clone()
    masks[bad_view, 0, 2] += 60.0
    projected = (truth + 3.0).requires_grad_(True)  # every edge 3 px off, so all pull
    visible = torch.ones(9, 1, dtype=torch.bool)
    robust_projection_loss(projected, masks, visible, config).backward()
    return projected.grad[:, 0]


def test_per_edge_weights_keep_the_good_edges_of_a_view_with_one_bad_edge():
    per_view = edge_gradients(RobustConfig(view_weighting="cauchy"))
    per_edge = edge_gradients(RobustConfig(view_weighting="cauchy", edge_weights=True))
    good = [0, 1, 3]
    # One weight per view: the bad right edge takes the view's three good edges down with it.
    assert per_view[4, good].abs().max() < 0.2 * per_view[0, good].abs().min()
    # One weight per edge: the good edges of view 4 pull like those of the other views ...
    assert per_edge[4, good].abs().min() > 0.5 * per_edge[0, good].abs().min()
    # ... and the bad edge does not.
    assert abs(float(per_edge[4, 2])) < 0.1 * abs(float(per_edge[0, 2]))


def test_per_edge_weights_equal_the_plain_loss_with_every_residual_alike():
    views = driving_views(5)
    projected, _ = project_boxes(*TRUE_BOX, views, K, IMAGE, 0.1)
    masks = projected + 0.5  # every edge 0.5 px off: all weights alike
    visible = torch.ones(5, 1, dtype=torch.bool)
    edges = robust_projection_loss(projected, masks, visible,
                                   RobustConfig(view_weighting="none", edge_weights=True))
    assert float(edges) == pytest.approx(float(projection_loss(projected, masks, visible)), rel=1e-6)


def test_per_edge_weights_fit_through_a_merged_side():
    """Three of nine views with the right edge 60 px out: the per-edge fit stays within 0.15 m."""
    views = driving_views(9)
    truth, _ = project_boxes(*TRUE_BOX, views, K, IMAGE, 0.1)
    masks = truth.clone()
    masks[[2, 4, 6], 0, 2] += 60.0
    visible = torch.ones(9, 1, dtype=torch.bool)
    config = RobustConfig(view_weighting="cauchy", edge_weights=True)
    result = fit(lambda p, m, v: robust_projection_loss(p, m, v, config), views, masks, visible)
    assert float((result[0] - TRUE_BOX[0]).norm()) < 0.15


def car_masks():
    """A far car (rows 10-19, columns 40-79) whose left end is hidden by a nearer car (rows
    8-29, columns 20-44: box bottom lower in the image), on a 40 x 120 image."""
    far = np.zeros((40, 120), bool)
    far[10:20, 40:80] = True
    near = np.zeros((40, 120), bool)
    near[8:30, 20:45] = True
    far &= ~near
    return far, near


def instance(mask: np.ndarray) -> Instance:
    rows, cols = np.flatnonzero(mask.any(axis=1)), np.flatnonzero(mask.any(axis=0))
    box = (float(cols[0]), float(rows[0]), float(cols[-1]), float(rows[-1]))
    return Instance(id=0, class_name="Car", mask=mask, box2d=box)


def test_an_edge_ending_at_a_nearer_car_is_cut():
    far, near = car_masks()
    cars = {1: instance(far), 2: instance(near)}
    assert nearer_car_cuts(cars, 1, 3).tolist() == [True, False, False, False]
    # The nearer car is not cut by the farther one (its bottom is higher in the image).
    assert nearer_car_cuts(cars, 2, 3).tolist() == [False, False, False, False]
    # A gap wider than the reach: not cut.
    apart = np.zeros_like(far)
    apart[10:20, 50:80] = True
    assert mask_edge_cuts(apart, instance(apart).box2d, near, 3).tolist() == [False] * 4


def test_a_cut_edge_is_a_bound_for_the_projection_loss():
    mask = torch.tensor([[[45.0, 10.0, 79.0, 19.0]]])
    cut = torch.tensor([[[True, False, False, False]]])
    visible = torch.ones(1, 1, dtype=torch.bool)
    for x1, pulled in ((30.0, False), (50.0, True)):  # behind the occluder / short of the cut
        projected = torch.tensor([[[x1, 10.0, 79.0, 19.0]]], requires_grad=True)
        projection_loss(projected, bounded_mask_boxes(projected, mask, cut), visible).backward()
        assert (abs(float(projected.grad[0, 0, 0])) > 1e-3) == pulled
        assert projected.grad[0, 0, 1:].abs().max() < 1e-2  # the DIoU part only
    # Without cuts the mask box is the target as it is.
    assert torch.equal(bounded_mask_boxes(mask - 5, mask, None), mask)


def test_the_confidence_reads_a_cut_edge_as_a_bound():
    """A right box whose left end is hidden: the mask box ends 30 px short of its projection on
    the left, an edge cut by the occluder. Compared as a bound, the box is not marked down."""
    import dataclasses

    from vsrd.autolabel.config import fast_preset
    from vsrd.autolabel.view_confidence import score_view_consistency
    from vsrd.autolabel.views import TargetViews

    views = driving_views(3)
    projected, _ = project_boxes(*TRUE_BOX, views, K, IMAGE, 0.1)
    masks = projected.clone()
    masks[:, 0, 0] += 30.0
    cut = torch.zeros(3, 1, 4, dtype=torch.bool)
    cut[:, 0, 0] = True
    target_views = TargetViews(
        frames=(0, 1, 2), instance_ids=(7,), intrinsics=K, image_size=IMAGE,
        aligned_to_camera=torch.eye(3), aligned_to_view=views, mask_boxes=masks,
        mask_visible=torch.ones(3, 1, dtype=torch.bool), instance_sdfs=None, mask_edge_cuts=cut)
    config = dataclasses.replace(fast_preset(), robust=RobustConfig(cut_edge_px=3,
                                                                    confidence_cut_power=0.0))
    box = [value.double().numpy() for value in TRUE_BOX]
    bounded = score_view_consistency(*box, (7,), target_views, config)
    plain = score_view_consistency(*box, (7,), dataclasses.replace(target_views, mask_edge_cuts=None),
                                   config)
    assert bounded[0] == pytest.approx(1.0, abs=1e-4)
    assert plain[0] < 0.9
    # A car seen only in part is less certain: one edge of four cut in every view, power 0.25.
    partial = dataclasses.replace(config, robust=RobustConfig(cut_edge_px=3))
    scored = score_view_consistency(*box, (7,), target_views, partial)
    assert scored[0] == pytest.approx(0.75**0.25, abs=1e-4)

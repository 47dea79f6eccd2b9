"""Masks that swallowed a neighbour read as bounds (``RobustConfig.merge_overlap``,
:func:`vsrd.autolabel.robust.merged_mask_targets`)."""

from __future__ import annotations

import dataclasses

import torch

from vsrd.autolabel.config import RobustConfig
from vsrd.autolabel.robust import merged_mask_targets, robust_projection_loss

MERGE = RobustConfig(view_weighting="cauchy", merge_overlap=0.5)

# One view, two cars side by side: car 0 near (left), car 1 farther, to its right. Car 1's
# pixels carry car 0's id (a merge): car 0's mask box runs to car 1's right end, car 1 has none.
NEAR_BOX = [100.0, 50.0, 200.0, 120.0]
FAR_BOX = [170.0, 55.0, 240.0, 110.0]
MERGED_MASK = [100.0, 50.0, 240.0, 120.0]


def merged_view(near=NEAR_BOX, far=FAR_BOX):
    projected = torch.tensor([[near, far]])
    masks = torch.tensor([[MERGED_MASK, [0.0, 0.0, 0.0, 0.0]]])
    has_mask = torch.tensor([[True, False]])
    return projected, masks, has_mask


def test_the_swollen_edge_is_an_inward_bound_and_the_absorbed_car_gets_a_view():
    projected, masks, has_mask = merged_view()
    targets, visible = merged_mask_targets(projected, masks, masks, has_mask, has_mask, MERGE)
    # Car 0's right edge (where car 1 ends) is free to fall short; its other edges are values.
    assert targets[0, 0].tolist() == [100.0, 50.0, 200.0, 120.0]
    # Car 1 lies inside car 0's mask box: a view for it, at no cost while inside.
    assert visible[0].tolist() == [True, True]
    assert targets[0, 1].tolist() == FAR_BOX


def test_the_near_car_is_not_pulled_onto_its_neighbour_and_the_far_car_is_kept_inside():
    projected, masks, has_mask = merged_view(far=[170.0, 55.0, 250.0, 110.0])  # 10 px beyond
    projected.requires_grad_(True)
    targets, visible = merged_mask_targets(projected, masks, masks, has_mask, has_mask, MERGE)
    robust_projection_loss(projected, targets, visible, MERGE).backward()
    grad = projected.grad[0]
    assert float(grad[0, 2]) == 0.0  # no pull of car 0's right edge towards 240
    assert float(grad[1, 2]) > 0.0  # car 1's right edge pulled back inside (descent: -grad)
    # ... and its left edge, inside, is free (but for the DIoU part's coupling of the edges).
    assert abs(float(grad[1, 0])) < 0.01 * float(grad[1, 2])

    # Without the option: car 0's right edge is pulled 40 px out onto car 1, car 1 has no term.
    plain = dataclasses.replace(MERGE, merge_overlap=0.0)
    projected.grad = None
    robust_projection_loss(projected, masks, has_mask, plain).backward()
    assert float(projected.grad[0, 0, 2]) < 0.0
    assert projected.grad[0, 1].abs().sum() == 0.0


def test_a_missing_car_outside_every_mask_box_is_not_absorbed():
    projected, masks, has_mask = merged_view(far=[300.0, 55.0, 380.0, 110.0])
    targets, visible = merged_mask_targets(projected, masks, masks, has_mask, has_mask, MERGE)
    assert visible[0].tolist() == [True, False]
    assert torch.equal(targets, masks)  # car 0's edges all values: nothing reaches them


def test_a_car_with_its_own_mask_is_never_absorbed():
    projected, masks, _ = merged_view()
    masks[0, 1] = torch.tensor(FAR_BOX)
    both = torch.tensor([[True, True]])
    targets, visible = merged_mask_targets(projected, masks, masks, both, both, MERGE)
    assert torch.equal(targets, masks) and visible.all()


def test_a_cut_edge_that_is_also_swollen_is_free_both_ways():
    projected, masks, has_mask = merged_view(near=[100.0, 50.0, 250.0, 120.0])
    compared = masks.clone()
    compared[0, 0, 2] = 250.0  # cut: an outward bound, the projection reaches beyond at no cost
    targets, _ = merged_mask_targets(projected, masks, compared, has_mask, has_mask, MERGE)
    assert float(targets[0, 0, 2]) == 250.0



"""The loop's wheel-contact projection of moving boxes (``MotionConfig.moving_ground_clearance``,
``loop.project_for_masks``) projects only the boxes flagged moving, in one batched closed form
(no ``vmap``): it equals the earlier projection of every box (``torch.func.vmap`` of the static
projection over the views) kept on the moving boxes, bit for bit in values and validity, and in
gradients up to the last bit of a sum (the closed form alone: bit for bit)."""

from __future__ import annotations

import dataclasses

import pytest
import torch

from vsrd.autolabel.components import ViewBoxes, project_view_boxes
from vsrd.autolabel.config import MotionConfig, RobustConfig, fast_preset
from vsrd.autolabel.loop import project_for_masks
from vsrd.autolabel.robust import clearance_projected_boxes, project_mask_boxes
from vsrd.autolabel.views import TargetViews

IMAGE = (1408, 376)
CLEARANCE = 0.25


def _scene(dtype, views: int = 9, boxes: int = 6):
    generator = torch.Generator().manual_seed(5)
    centre = torch.randn(views, boxes, 3, generator=generator, dtype=dtype) * 3
    centre = centre + torch.tensor([0.0, 0.8, 14.0], dtype=dtype)
    centre[0, 0, 2] = 0.5  # straddles the near plane in view 0
    centre[1, 1, 0] = 60.0  # outside the image in view 1
    size = torch.rand(boxes, 3, generator=generator, dtype=dtype) + torch.tensor(
        [3.5, 1.3, 1.6], dtype=dtype)
    yaw = torch.randn(views, boxes, generator=generator, dtype=dtype)
    to_view = torch.eye(4, dtype=dtype).repeat(views, 1, 1)
    to_view[:, 2, 3] = -torch.linspace(0.0, 8.0, views, dtype=dtype)
    to_view[:, 0, 3] = torch.linspace(-1.0, 1.0, views, dtype=dtype)
    k = torch.tensor([[550.0, 0.0, 704.0], [0.0, 550.0, 188.0], [0.0, 0.0, 1.0]], dtype=dtype)
    return centre, size, yaw, to_view, k


def _vmapped(centre, size, yaw, to_view, k, config):
    """The earlier per-view projection (rounds 5-6): vmap of the static one over the views."""
    def one_view(view_centre, view_yaw, view):
        boxes, valid = clearance_projected_boxes(view_centre, size, view_yaw, view[None], k,
                                                 IMAGE, 0.1, config)
        return boxes[0], valid[0]

    return torch.func.vmap(one_view)(centre, yaw, to_view)


def _views(to_view, k):
    views, boxes = to_view.shape[0], 6
    return TargetViews(frames=tuple(range(views)), instance_ids=tuple(range(boxes)), intrinsics=k,
                       image_size=IMAGE, aligned_to_camera=torch.eye(3), aligned_to_view=to_view,
                       mask_boxes=torch.zeros(views, boxes, 4),
                       mask_visible=torch.ones(views, boxes, dtype=torch.bool),
                       instance_sdfs=None)


def _config():
    base = fast_preset()
    return dataclasses.replace(base, motion=dataclasses.replace(
        base.motion, moving_ground_clearance=CLEARANCE))


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_closed_form_per_view_projection_equals_the_vmapped_one_bitwise(dtype):
    config = RobustConfig(ground_clearance=CLEARANCE)
    centre, size, yaw, to_view, k = _scene(dtype)
    inputs = [t.clone().requires_grad_(True) for t in (centre, size, yaw)]
    mine, mine_valid = project_mask_boxes(*inputs, to_view, k, IMAGE, 0.1, config)
    mine_grads = torch.autograd.grad((mine * torch.arange(1.0, 5.0, dtype=dtype)).sum(), inputs)
    inputs = [t.clone().requires_grad_(True) for t in (centre, size, yaw)]
    theirs, theirs_valid = _vmapped(*inputs, to_view, k, config)
    their_grads = torch.autograd.grad((theirs * torch.arange(1.0, 5.0, dtype=dtype)).sum(), inputs)
    assert torch.equal(mine_valid, theirs_valid) and not mine_valid.all()
    assert torch.equal(mine, theirs)
    for a, b in zip(mine_grads, their_grads):
        assert torch.equal(a, b)


@pytest.mark.parametrize("per_view", [True, False])
@pytest.mark.parametrize("flags", [(True, False, True, False, False, True),
                                   (False, False, False, False, True, False),
                                   (True,) * 6])
def test_subset_projection_equals_the_all_box_projection(per_view, flags):
    """project_for_masks: the moving boxes get the all-box wheel-contact projection, the others
    the plain one, values, validity and gradients bitwise as the earlier all-box ``where``."""
    centre, size, yaw, to_view, k = _scene(torch.float32)
    if not per_view:
        centre, yaw = centre[2], yaw[2]
    moving = torch.tensor(flags)
    config = _config()
    views = _views(to_view, k)
    near = config.optim.projection_near
    robust = dataclasses.replace(config.robust, ground_clearance=CLEARANCE)
    weights = torch.arange(1.0, 5.0)

    inputs = [t.clone().requires_grad_(True) for t in (centre, size, yaw)]
    mine, mine_valid = project_for_masks(ViewBoxes(*inputs), views, config, moving)
    mine_grads = torch.autograd.grad((mine * weights).sum(), inputs)

    inputs = [t.clone().requires_grad_(True) for t in (centre, size, yaw)]
    plain = project_view_boxes(ViewBoxes(*inputs), views, near)
    wheels = (_vmapped(*inputs, to_view, k, robust) if per_view else
              clearance_projected_boxes(*inputs, to_view, k, IMAGE, near, robust))
    theirs = torch.where(moving[:, None], wheels[0], plain[0])
    theirs_valid = torch.where(moving, wheels[1], plain[1])
    their_grads = torch.autograd.grad((theirs * weights).sum(), inputs)

    assert torch.equal(mine, theirs) and torch.equal(mine_valid, theirs_valid)
    assert not torch.equal(mine[:, moving], plain[0][:, moving].detach())  # wheels do differ
    # Gradients: the same up to the float rounding of sums over fewer boxes (a size gradient
    # can differ in its last bit).
    for a, b in zip(mine_grads, their_grads):
        torch.testing.assert_close(a, b, rtol=1e-6, atol=0)


def test_no_moving_box_is_the_plain_projection():
    centre, size, yaw, to_view, k = _scene(torch.float32)
    boxes, views = ViewBoxes(centre, size, yaw), _views(to_view, k)
    config = _config()
    mine = project_for_masks(boxes, views, config, torch.zeros(6, dtype=torch.bool))
    plain = project_view_boxes(boxes, views, config.optim.projection_near)
    assert torch.equal(mine[0], plain[0]) and torch.equal(mine[1], plain[1])


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_points_in_views_equals_the_per_box_product_bitwise(dtype):
    """geometry.points_in_views (one product per view) gives the values and point gradients of
    the earlier per-box broadcast product, bit for bit; so do project_boxes and the per-view
    projection built on it."""
    from vsrd.geometry import points_in_views

    centre, size, yaw, to_view, k = _scene(dtype)
    points = torch.randn(to_view.shape[0], 6, 8, 3, dtype=dtype, generator=torch.Generator().manual_seed(1))
    mine_in = points.clone().requires_grad_(True)
    mine = points_in_views(mine_in, to_view)
    theirs_in = points.clone().requires_grad_(True)
    theirs = (theirs_in @ to_view[:, None, :3, :3].transpose(-1, -2)
              + to_view[:, None, :3, 3][:, :, None, :])
    weights = torch.randn(mine.shape, dtype=dtype, generator=torch.Generator().manual_seed(2))
    assert torch.equal(mine, theirs)
    assert torch.equal(torch.autograd.grad((mine * weights).sum(), mine_in)[0],
                       torch.autograd.grad((theirs * weights).sum(), theirs_in)[0])

"""robust.project_mask_boxes with per-view boxes (the motion model's): the batched projection
equals the per-view loop of clearance_projected_boxes, in values, validity and gradients."""

from __future__ import annotations

import pytest
import torch

from vsrd.autolabel.config import RobustConfig
from vsrd.autolabel.motion import project_boxes_per_view
from vsrd.autolabel.robust import clearance_projected_boxes, project_mask_boxes

IMAGE = (1408, 376)
K = torch.tensor([[550.0, 0.0, 704.0], [0.0, 550.0, 188.0], [0.0, 0.0, 1.0]], dtype=torch.float64)


def _scene(views: int = 7, boxes: int = 5):
    generator = torch.Generator().manual_seed(3)
    centre = torch.randn(views, boxes, 3, generator=generator, dtype=torch.float64) * 3
    centre = centre + torch.tensor([0.0, 0.8, 12.0], dtype=torch.float64)
    centre[0, 0, 2] = 0.5  # straddles the near plane in view 0
    centre[1, 1, 0] = 60.0  # outside the image in view 1
    size = torch.rand(boxes, 3, generator=generator, dtype=torch.float64) + torch.tensor(
        [3.5, 1.3, 1.6], dtype=torch.float64)
    yaw = torch.randn(views, boxes, generator=generator, dtype=torch.float64)
    to_view = torch.eye(4, dtype=torch.float64).repeat(views, 1, 1)
    to_view[:, 2, 3] = -torch.linspace(0.0, 8.0, views, dtype=torch.float64)
    to_view[:, 0, 3] = torch.linspace(-1.0, 1.0, views, dtype=torch.float64)
    return centre.requires_grad_(True), size.requires_grad_(True), yaw.requires_grad_(True), to_view


def _loop(centre, size, yaw, to_view, config):
    per_view = [clearance_projected_boxes(centre[v], size, yaw[v], to_view[v:v + 1], K, IMAGE,
                                          0.1, config) for v in range(to_view.shape[0])]
    return torch.cat([b for b, _ in per_view]), torch.cat([m for _, m in per_view])


@pytest.mark.parametrize("clearance", [0.0, 0.25])
def test_batched_per_view_projection_equals_the_view_loop(clearance):
    config = RobustConfig(ground_clearance=clearance)
    centre, size, yaw, to_view = _scene()
    batched, valid = project_mask_boxes(centre, size, yaw, to_view, K, IMAGE, 0.1, config)
    grads = torch.autograd.grad((batched * torch.arange(4.0, dtype=batched.dtype)).sum(),
                                (centre, size, yaw))
    looped, looped_valid = _loop(centre, size, yaw, to_view, config)
    loop_grads = torch.autograd.grad((looped * torch.arange(4.0, dtype=looped.dtype)).sum(),
                                     (centre, size, yaw))
    assert batched.shape == (7, 5, 4) and valid.shape == (7, 5)
    assert torch.equal(valid, looped_valid) and not valid.all() and valid.any()
    torch.testing.assert_close(batched, looped, rtol=0, atol=1e-9)
    for mine, theirs in zip(grads, loop_grads):
        torch.testing.assert_close(mine, theirs, rtol=0, atol=1e-9)


def test_without_clearance_it_is_the_plain_per_view_projection():
    centre, size, yaw, to_view = _scene()
    batched, valid = project_mask_boxes(centre, size, yaw, to_view, K, IMAGE, 0.1, RobustConfig())
    plain, plain_valid = project_boxes_per_view(centre, size, yaw, to_view, K, IMAGE, 0.1)
    torch.testing.assert_close(batched, plain, rtol=0, atol=1e-9)
    assert torch.equal(valid, plain_valid)


def test_clearance_raises_the_bottom_of_the_per_view_boxes():
    centre, size, yaw, to_view = _scene()
    plain, _ = project_mask_boxes(centre, size, yaw, to_view, K, IMAGE, 0.1, RobustConfig())
    raised, valid = project_mask_boxes(centre, size, yaw, to_view, K, IMAGE, 0.1,
                                       RobustConfig(ground_clearance=0.25))
    inside = valid & (plain[..., 3] < IMAGE[1] - 1)
    assert bool((raised[..., 3][inside] < plain[..., 3][inside]).all())


def test_clearance_boxes_are_the_union_of_the_body_and_the_wheel_contacts():
    """clearance_projected_boxes projects body and wheel contacts in one call; the result is the
    union of the two boxes projected one by one (reference written out here)."""
    from vsrd.geometry import project_boxes

    config = RobustConfig(ground_clearance=0.25)
    centre, size, yaw, to_view = _scene()
    centre, yaw, to_view = centre[3].detach(), yaw[3].detach(), to_view[3:4]
    size = size.detach()
    mine, mine_valid = clearance_projected_boxes(centre, size, yaw, to_view, K, IMAGE, 0.1, config)
    lift = torch.zeros_like(centre)
    lift[:, 1] = 0.25 / 2
    body_size = size.clone()
    body_size[:, 1] -= 0.25
    body, body_valid = project_boxes(centre - lift, body_size, yaw, to_view, K, IMAGE, 0.1)
    drop = torch.zeros_like(centre)
    drop[:, 1] = size[:, 1] / 2 - 0.005
    wheel_size = torch.stack([size[:, 0] * (1 - 2 * config.wheel_inset_length),
                              torch.full_like(size[:, 0], 0.01),
                              size[:, 2] - 2 * config.wheel_inset_width], dim=-1)
    wheels, wheels_valid = project_boxes(centre + drop, wheel_size, yaw, to_view, K, IMAGE, 0.1)
    both = body_valid & wheels_valid
    assert both.any()
    union = torch.stack([torch.minimum(body[..., 0], wheels[..., 0]), body[..., 1],
                         torch.maximum(body[..., 2], wheels[..., 2]),
                         torch.maximum(body[..., 3], wheels[..., 3])], dim=-1)
    torch.testing.assert_close(mine[both], union[both], rtol=0, atol=1e-9)
    assert torch.equal(mine_valid, body_valid | wheels_valid)

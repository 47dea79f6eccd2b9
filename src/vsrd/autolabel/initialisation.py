"""Box initialisation from 2D instance masks (the fast preset's start point).

The paper starts every box at one point 50 m ahead; most of its 3000 steps are spent walking
there. Here each box starts where its mask says it is:

1. :func:`boxes_from_mask_boxes`: a single-view pinhole estimate from the target view's mask
   box, a car-size prior and the ground plane. Depth comes from the bottom edge of the mask box
   meeting the ground (``camera_height`` below the camera along gravity, in the gravity-aligned
   frame) or, where that edge is cut by the image border or looks above the horizon, from the
   mask box height (``depth = f h_car / h_px``). The box centre lies behind the visible point by
   the footprint's support (half-extent) along the viewing direction.
2. :func:`refine_by_projection`: several yaw hypotheses per box, each fitted for a few cheap
   steps to the multi-view projection loss alone (no rendering); per instance the hypothesis
   with the lowest loss wins.

Reads only mask boxes, intrinsics and poses (never 3D ground truth). Frame: the target's
gravity-aligned frame (``p_camera = aligned_to_camera @ p_aligned``); metres, radians, pixels.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import torch
from jaxtyping import Bool, Float
from torch import Tensor

from vsrd.autolabel.config import InitialisationConfig
from vsrd.autolabel.fields import BoxParameters
from vsrd.autolabel.losses import projection_loss_per_instance
from vsrd.geometry import project_boxes


def _support(
    viewing: Float[Tensor, "N 2"], size: Float[Tensor, "N 3"], yaw: Float[Tensor, " N"]
) -> Float[Tensor, " N"]:
    """Half-extent of the box footprint along a horizontal unit direction ``(x, z)``:
    ``l/2 |v . heading| + w/2 |v . lateral|`` with heading ``(cos, -sin)`` and lateral
    ``(sin, cos)`` in (x, z)."""
    cos, sin = torch.cos(yaw), torch.sin(yaw)
    along = (viewing[:, 0] * cos - viewing[:, 1] * sin).abs()
    across = (viewing[:, 0] * sin + viewing[:, 1] * cos).abs()
    return size[:, 0] / 2 * along + size[:, 2] / 2 * across


def boxes_from_mask_boxes(
    mask_boxes: Float[Tensor, "N 4"],
    intrinsics: Float[Tensor, "3 3"],
    aligned_to_camera: Float[Tensor, "3 3"],
    image_size: tuple[int, int],
    config: InitialisationConfig = InitialisationConfig(),
    wheel_inset: tuple[float, float] = (0.0, 0.0),
) -> tuple[Float[Tensor, "N 3"], Float[Tensor, "N 3"], Float[Tensor, " N"]]:
    """Single-view estimate of each box from its mask box in the target view.

    Args:
        mask_boxes: tight mask boxes ``(x1, y1, x2, y2)`` of the target view, pixel centres.
        intrinsics: pinhole matrix of the target camera.
        aligned_to_camera: rotation from the gravity-aligned frame to the target camera.
        image_size: (W, H).
        wheel_inset: where the mask's bottom edge meets the ground is a wheel contact, set in
            from the box's ends by this fraction of the length and from its sides by this many
            metres (``RobustConfig.wheel_inset_length`` / ``wheel_inset_width``); the centre lies
            behind it by the support of that inset footprint. (0, 0): the box's own footprint
            (the mask bottom taken as the box's bottom edge).

    Returns:
        ``(centre, size (l, h, w), yaw)`` in the gravity-aligned frame.
    """
    dtype = mask_boxes.dtype
    num_boxes = mask_boxes.shape[0]
    _, height = image_size
    intrinsics = intrinsics.to(dtype)
    camera_to_aligned = aligned_to_camera.to(dtype).T
    car_height = config.car_size[1]
    size = torch.tensor(config.car_size, dtype=dtype).expand(num_boxes, 3)
    yaw = torch.full((num_boxes,), config.initial_yaw, dtype=dtype)
    x1, y1, x2, y2 = mask_boxes.unbind(dim=-1)
    u_centre = (x1 + x2) / 2
    inverse_k = torch.linalg.inv(intrinsics)

    def aligned_rays(u: Tensor, v: Tensor) -> Tensor:
        pixels = torch.stack([u, v, torch.ones_like(u)], dim=-1)
        return (pixels @ inverse_k.T) @ camera_to_aligned.T

    # Ground estimate: the bottom edge (pixel boundary, +0.5) meets the road plane y = h_cam.
    bottom_rays = aligned_rays(u_centre, y2 + 0.5)
    descends = bottom_rays[:, 1] > config.min_ground_slope * bottom_rays.norm(dim=-1)
    ground_t = config.camera_height / bottom_rays[:, 1].clamp(min=1e-6)
    ground_point = bottom_rays * ground_t[:, None]
    cut_at_bottom = y2 >= height - 1 - config.border_px
    use_ground = descends & ~cut_at_bottom

    # Height estimate: camera depth f h_car / h_px of the point seen at the box centre.
    pixel_height = (y2 - y1 + 1).clamp(min=1.0)
    depth = intrinsics[1, 1] * car_height / pixel_height
    centre_rays_camera = torch.stack(
        [u_centre, (y1 + y2) / 2, torch.ones_like(u_centre)], dim=-1
    ) @ inverse_k.T
    height_point = (centre_rays_camera * depth[:, None]) @ camera_to_aligned.T

    visible_point = torch.where(use_ground[:, None], ground_point, height_point)
    horizontal = torch.stack([visible_point[:, 0], visible_point[:, 2]], dim=-1)
    viewing = horizontal / horizontal.norm(dim=-1, keepdim=True).clamp(min=1e-6)
    inset_length, inset_width = wheel_inset
    contact_size = torch.stack([
        size[:, 0] * (1 - 2 * inset_length), size[:, 1], (size[:, 2] - 2 * inset_width).clamp(min=0.0)
    ], dim=-1)
    behind = _support(viewing, torch.where(use_ground[:, None], contact_size, size), yaw)
    centre_x = visible_point[:, 0] + behind * viewing[:, 0]
    centre_z = visible_point[:, 2] + behind * viewing[:, 1]
    centre_y = torch.where(
        use_ground, torch.full_like(centre_x, config.camera_height - car_height / 2),
        visible_point[:, 1],
    )
    return torch.stack([centre_x, centre_y, centre_z], dim=-1), size.clone(), yaw


def fit_hypotheses(
    per_box_loss: Callable[[], Float[Tensor, " K"]],
    optimizer: torch.optim.Optimizer,
    steps: int,
    hypotheses: int,
    num_boxes: int,
) -> tuple[Float[Tensor, " N"], Tensor]:
    """Minimise the sum of per-box losses of ``hypotheses`` stacked copies of ``num_boxes`` boxes
    (``K = hypotheses * num_boxes``, hypothesis-major) for ``steps`` optimiser steps, then pick
    each box's best hypothesis.

    Returns:
        the best hypothesis's final loss per box (N,), and its flat index into the K stacked
        boxes per box (N,) (the first of equal losses).
    """
    minimise(per_box_loss, optimizer, steps)
    with torch.no_grad():
        best_loss, best = per_box_loss().reshape(hypotheses, num_boxes).min(dim=0)
        return best_loss, best * num_boxes + torch.arange(num_boxes, device=best.device)


def minimise(
    per_box_loss: Callable[[], Float[Tensor, " K"]], optimizer: torch.optim.Optimizer, steps: int
) -> None:
    """``steps`` optimiser steps on the sum of the per-box losses."""
    for _ in range(steps):
        loss = per_box_loss()
        optimizer.zero_grad(set_to_none=True)
        loss.sum().backward()
        optimizer.step()


def fit_yaw_hypotheses(
    centre: Float[Tensor, "N 3"],
    size: Float[Tensor, "N 3"],
    yaw: Float[Tensor, " N"],
    mask_boxes: Float[Tensor, "V N 4"],
    mask_visible: Bool[Tensor, "V N"],
    aligned_to_view: Float[Tensor, "V 4 4"],
    intrinsics: Float[Tensor, "3 3"],
    image_size: tuple[int, int],
    location_range: tuple[tuple[float, float], ...],
    half_size_range: tuple[tuple[float, float], ...],
    *,
    config: InitialisationConfig = InitialisationConfig(),
    near: float = 0.1,
    huber_weight: float = 1.0,
    diou_weight: float = 0.1,
    project: Callable[..., tuple[Tensor, Tensor]] = project_boxes,
    size_penalty: Callable[[Tensor], Tensor] | None = None,
    instance_loss: Callable[[Tensor, Tensor, Tensor], Tensor] | None = None,
) -> tuple[Float[Tensor, "K N 3"], Float[Tensor, "K N 3"], Float[Tensor, "K N"], Float[Tensor, "K N"]]:
    """Every hypothesis of :func:`refine_by_projection` (``K = yaw_hypotheses`` yaws per box,
    ``yaw + k pi / K``), each fitted to the multi-view projection loss alone (plus, with
    ``size_penalty``, that per-box penalty of the sizes ``(K N, 3)`` -> ``(K N,)``, e.g. the
    size prior of ``LossConfig.size_prior_weight``). ``instance_loss`` maps ``(projected,
    mask boxes, visible)`` ``(V, K N, 4), (V, K N, 4), (V, K N)`` to the per-box projection
    loss ``(K N,)`` (default :func:`projection_loss_per_instance` with the weights given; e.g.
    the view-weighted :func:`vsrd.autolabel.robust.robust_projection_loss_per_instance`).

    Returns:
        ``(centre, size, yaw, loss)`` of all ``K`` hypotheses per box (hypothesis-major),
        gravity-aligned frame, detached; ``loss`` the final per-box loss.
    """
    num_boxes, hypotheses = centre.shape[0], max(config.yaw_hypotheses, 1)
    offsets = torch.arange(hypotheses, dtype=centre.dtype) * (math.pi / hypotheses)
    all_yaw = (yaw[None, :] + offsets[:, None]).reshape(-1)
    boxes = BoxParameters(
        num_boxes * hypotheses, location_range, half_size_range,
        centre.detach().repeat(hypotheses, 1), size.detach().repeat(hypotheses, 1), all_yaw,
    ).to(centre.device)
    optimizer = torch.optim.Adam(boxes.parameters(), lr=config.search_lr)
    targets = mask_boxes.repeat(1, hypotheses, 1)
    visible = mask_visible.repeat(1, hypotheses)

    def per_box_loss() -> Tensor:
        box_centre, box_size, box_yaw = boxes.decode()
        projected, _ = project(
            box_centre, box_size, box_yaw, aligned_to_view, intrinsics, image_size, near
        )
        loss = projection_loss_per_instance(
            projected, targets, visible, huber_weight=huber_weight, diou_weight=diou_weight
        ) if instance_loss is None else instance_loss(projected, targets, visible)
        return loss if size_penalty is None else loss + size_penalty(box_size)

    minimise(per_box_loss, optimizer, config.search_steps)
    with torch.no_grad():
        loss = per_box_loss().reshape(hypotheses, num_boxes)
        box_centre, box_size, box_yaw = boxes.decode()
        return (box_centre.reshape(hypotheses, num_boxes, 3), box_size.reshape(hypotheses, num_boxes, 3),
                box_yaw.reshape(hypotheses, num_boxes), loss)


def refine_by_projection(
    centre: Float[Tensor, "N 3"],
    size: Float[Tensor, "N 3"],
    yaw: Float[Tensor, " N"],
    mask_boxes: Float[Tensor, "V N 4"],
    mask_visible: Bool[Tensor, "V N"],
    aligned_to_view: Float[Tensor, "V 4 4"],
    intrinsics: Float[Tensor, "3 3"],
    image_size: tuple[int, int],
    location_range: tuple[tuple[float, float], ...],
    half_size_range: tuple[tuple[float, float], ...],
    *,
    config: InitialisationConfig = InitialisationConfig(),
    near: float = 0.1,
    huber_weight: float = 1.0,
    diou_weight: float = 0.1,
    project: Callable[..., tuple[Tensor, Tensor]] = project_boxes,
    size_penalty: Callable[[Tensor], Tensor] | None = None,
    instance_loss: Callable[[Tensor, Tensor, Tensor], Tensor] | None = None,
) -> tuple[Float[Tensor, "N 3"], Float[Tensor, "N 3"], Float[Tensor, " N"]]:
    """Per box, fit ``yaw_hypotheses`` yaws to the multi-view projection loss; keep the best.

    Every hypothesis of every box is one box of a single :class:`BoxParameters` (``N * K``
    boxes), so the search is one small batched Adam run; box ``n`` is compared with mask column
    ``n`` in every view where that instance is visible (columns already matched).

    ``project`` maps ``(centre, size, yaw, aligned_to_view, intrinsics, image_size, near)`` to
    the 2D boxes compared with the masks (default :func:`vsrd.geometry.project_boxes`; e.g.
    :func:`vsrd.autolabel.robust.clearance_projected_boxes` with its config bound);
    ``size_penalty`` and ``instance_loss`` as in :func:`fit_yaw_hypotheses`.

    Returns:
        ``(centre, size, yaw)`` of the winning hypotheses, gravity-aligned frame, detached.
    """
    num_boxes = centre.shape[0]
    if num_boxes == 0:
        return centre, size, yaw
    all_centre, all_size, all_yaw, loss = fit_yaw_hypotheses(
        centre, size, yaw, mask_boxes, mask_visible, aligned_to_view, intrinsics, image_size,
        location_range, half_size_range, config=config, near=near, huber_weight=huber_weight,
        diou_weight=diou_weight, project=project, size_penalty=size_penalty,
        instance_loss=instance_loss,
    )
    best = loss.min(dim=0).indices  # the first of equal losses
    column = torch.arange(num_boxes, device=best.device)
    return all_centre[best, column], all_size[best, column], all_yaw[best, column]

"""Analytic ray-box intervals: where each ray can meet each (inflated) box.

The paper's renderer samples 200 points over 0-100 m of every ray although a car occupies a few
metres of it. The fast renderer samples only where a ray passes within ``margin`` metres of a
box: the slab test against the box grown by ``margin`` on every side (a superset of the rounded
region ``cuboid_sdf < margin``), merged over the boxes a ray meets.

Frame: the target's gravity-aligned frame; boxes are yaw-only (``R_y`` of
:mod:`vsrd.conventions`); metres. Directions need not be unit length, but ray distances ``t``
are in units of ``|direction|`` (metres for unit directions).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from jaxtyping import Bool, Float
from torch import Tensor

from vsrd.geometry import to_box_local

PARALLEL_EPSILON = 1e-12
"""A local direction component below this (absolute) counts as parallel to that slab."""


@dataclass(frozen=True)
class RayBoxIntervals:
    """Entry and exit distances of ``R`` rays through ``N`` boxes.

    Attributes:
        enter: (R, N) distance where the ray enters the inflated box (clamped to ``near``).
        exit: (R, N) distance where it leaves (clamped to ``far``).
        hit: (R, N) whether the clamped interval is non-empty.
    """

    enter: Float[Tensor, "R N"]
    exit: Float[Tensor, "R N"]
    hit: Bool[Tensor, "R N"]


def ray_box_intervals(
    origins: Float[Tensor, "R 3"],
    directions: Float[Tensor, "R 3"],
    centre: Float[Tensor, "N 3"],
    half_size: Float[Tensor, "N 3"],
    yaw: Float[Tensor, " N"],
    *,
    margin: float = 0.0,
    near: float = 0.0,
    far: float = float("inf"),
) -> RayBoxIntervals:
    """Slab test of every ray against every yaw-only box grown by ``margin`` (no gradient).

    In box-local coordinates ``o' = R_y(yaw)^T (o - c)``, ``d' = R_y(yaw)^T d`` each axis ``i``
    gives the slab ``|o'_i + t d'_i| <= h_i + margin``, i.e. ``t`` between
    ``(-h_i - m - o'_i) / d'_i`` and ``(h_i + m - o'_i) / d'_i``; the box interval is the
    intersection of the three slabs and of ``[near, far]``. A ray parallel to a slab is inside it
    for all ``t`` or for none.

    Example (a ray along +z through a unit cube 5 m ahead):
        >>> out = ray_box_intervals(torch.zeros(1, 3), torch.tensor([[0.0, 0.0, 1.0]]),
        ...     torch.tensor([[0.0, 0.0, 5.0]]), torch.ones(1, 3) * 0.5, torch.zeros(1))
        >>> out.enter, out.exit, out.hit
        (tensor([[4.5000]]), tensor([[5.5000]]), tensor([[True]]))
    """
    with torch.no_grad():
        cos, sin = torch.cos(yaw), torch.sin(yaw)
        offset = origins[:, None, :] - centre[None, :, :]
        local_origin = to_box_local(offset, cos, sin)
        local_direction = to_box_local(directions[:, None, :].expand_as(offset), cos, sin)
        extent = (half_size + margin)[None, :, :]
        parallel = local_direction.abs() < PARALLEL_EPSILON
        safe_direction = torch.where(parallel, torch.ones_like(local_direction), local_direction)
        first = (-extent - local_origin) / safe_direction
        second = (extent - local_origin) / safe_direction
        inside_slab = local_origin.abs() <= extent
        infinity = torch.full_like(first, float("inf"))
        low = torch.where(parallel, torch.where(inside_slab, -infinity, infinity),
                          torch.minimum(first, second))
        high = torch.where(parallel, torch.where(inside_slab, infinity, -infinity),
                           torch.maximum(first, second))
        enter = low.amax(dim=-1).clamp(min=near)
        exit_ = high.amin(dim=-1).clamp(max=far)
        hit = exit_ > enter
        return RayBoxIntervals(enter=enter, exit=exit_, hit=hit)


def merged_interval(
    intervals: RayBoxIntervals,
) -> tuple[Float[Tensor, " R"], Float[Tensor, " R"], Bool[Tensor, " R"]]:
    """One interval per ray covering every box it meets: ``[min enter, max exit]`` over the hit
    boxes, and whether the ray meets any box (rays that meet none get ``[0, 0]``).

    Example:
        >>> hits = RayBoxIntervals(torch.tensor([[2.0, 6.0]]), torch.tensor([[3.0, 9.0]]),
        ...                        torch.tensor([[True, True]]))
        >>> merged_interval(hits)
        (tensor([2.]), tensor([9.]), tensor([True]))
    """
    infinity = torch.full_like(intervals.enter, float("inf"))
    start = torch.where(intervals.hit, intervals.enter, infinity).amin(dim=-1)
    stop = torch.where(intervals.hit, intervals.exit, -infinity).amax(dim=-1)
    any_hit = intervals.hit.any(dim=-1)
    zero = torch.zeros_like(start)
    return torch.where(any_hit, start, zero), torch.where(any_hit, stop, zero), any_hit

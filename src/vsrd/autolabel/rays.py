"""Mask-guided ray sampling (supplementary, "Ray sampling") and rays in the optimisation frame.

Per view and instance, the signed distance (pixels) to the instance's contour gives a soft mask
``M = sigmoid(-sdf / tau)``; the union over a view's instances (max, i.e. the soft mask of the
min-SDF union) normalised over all views is the distribution the rays are drawn from. Each drawn
ray carries its per-instance targets: the soft masks (or the binary masks) at its pixel.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
import torch
from jaxtyping import Bool, Float, Int64
from torch import Tensor

_FAR_AWAY = 1e4
"""Signed distance (pixels) given to every pixel of a view in which an instance is absent."""


def signed_distance(mask: np.ndarray) -> np.ndarray:
    """Pixel-level signed distance (pixels) to the contour of a binary mask; negative inside.

    ``cv2.distanceTransform`` of the mask gives each inside pixel centre its distance to the
    nearest outside pixel centre, and of the complement the reverse; the contour runs half a
    pixel from the boundary pixel centres, so each distance is reduced by 0.5. An empty mask is
    far away everywhere.

    The inside distances come from the mask's tight box grown by one pixel only (about half
    the work of a full-image transform): that ring holds outside pixels wherever it lies in the
    image, and for an inside pixel the ring pixel nearest to any farther outside pixel (its
    coordinates clamped to the ring) is at least as close, so the result equals the full-image
    transform's (to float32 round-off in OpenCV's precise mode).

    Args:
        mask: (H, W) bool.

    Returns:
        (H, W) float32: ``-d_in + 0.5`` inside, ``d_out - 0.5`` outside.

    >>> sdf = signed_distance(np.pad(np.ones((3, 3), bool), 2))
    >>> float(sdf[3, 3]), float(sdf[2, 2]), float(sdf[0, 3])
    (-1.5, -0.5, 1.5)
    """
    if not mask.any():
        return np.full(mask.shape, _FAR_AWAY, dtype=np.float32)
    inside = mask.astype(np.uint8)
    if inside.all():
        return np.full(mask.shape, -_FAR_AWAY, dtype=np.float32)
    rows, cols = np.flatnonzero(inside.any(axis=1)), np.flatnonzero(inside.any(axis=0))
    top, bottom = max(rows[0] - 1, 0), min(rows[-1] + 2, mask.shape[0])
    left, right = max(cols[0] - 1, 0), min(cols[-1] + 2, mask.shape[1])
    result = cv2.distanceTransform(1 - inside, cv2.DIST_L2, cv2.DIST_MASK_PRECISE) - 0.5
    window = inside[top:bottom, left:right]
    to_outside = cv2.distanceTransform(window, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    np.copyto(result[top:bottom, left:right], 0.5 - to_outside, where=window.astype(bool))
    return result.astype(np.float32, copy=False)


def soft_mask(sdf: Float[Tensor, "*b"], temperature: float) -> Float[Tensor, "*b"]:
    """Soft rasterisation ``sigmoid(-sdf / tau)``: 0.5 on the contour, -> 1 inside, -> 0 outside."""
    return torch.sigmoid(-sdf.float() / temperature)


def pixel_directions(
    pixels: Float[Tensor, "R 2"], intrinsics: Float[Tensor, "3 3"]
) -> Float[Tensor, "R 3"]:
    """Unit ray directions (camera frame) through pixel coordinates ``(u, v)``: ``K^-1 [u, v, 1]``."""
    homogeneous = torch.cat([pixels, torch.ones_like(pixels[:, :1])], dim=-1)
    directions = homogeneous @ torch.linalg.inv(intrinsics).T
    return directions / directions.norm(dim=-1, keepdim=True)


@dataclass(frozen=True)
class RayBatch:
    """Rays drawn for one step.

    Attributes:
        views: (R,) index of the view each ray comes from.
        pixels: (R, 2) pixel centres ``(u, v)`` (pixels).
        targets: (R, N) per-instance silhouette targets in [0, 1], instance order of the sampler.
    """

    views: Int64[Tensor, "R"]
    pixels: Float[Tensor, "R 2"]
    targets: Float[Tensor, "R N"]


class RaySampler:
    """Draws rays from the union soft masks of all views, normalised over all views.

    Args:
        instance_sdfs: (V, N, H, W) signed distance (pixels) of each instance's contour in each
            view; an instance absent from a view holds a large positive distance there.
        temperature: tau (pixels) of the soft masks.
        hard_targets: per-ray targets are the binary masks (``sdf < 0``) instead of the soft ones.
    """

    def __init__(
        self, instance_sdfs: Float[Tensor, "V N H W"], temperature: float, hard_targets: bool = False
    ) -> None:
        if temperature <= 0:
            raise ValueError(f"soft-mask temperature must be positive, got {temperature}")
        self.instance_sdfs = instance_sdfs
        self.temperature = temperature
        self.hard_targets = hard_targets
        num_views, _, height, width = instance_sdfs.shape
        self.shape = (num_views, height, width)
        union = soft_mask(instance_sdfs.amin(dim=1), temperature)
        cdf = torch.cumsum(union.flatten().double(), dim=0)
        self.cdf = cdf / cdf[-1]

    def probabilities(self) -> Float[Tensor, "V H W"]:
        """The normalised sampling distribution ``M_i(p) / sum_j sum_q M_j(q)``."""
        flat = torch.diff(self.cdf, prepend=self.cdf.new_zeros(1))
        return flat.reshape(self.shape).float()

    def sample(self, count: int, generator: torch.Generator | None = None) -> RayBatch:
        """Draw ``count`` rays (with replacement) by inverse-CDF sampling of the distribution."""
        uniform = torch.rand(count, generator=generator, dtype=torch.float64, device=self.cdf.device)
        flat = torch.searchsorted(self.cdf, uniform).clamp(max=self.cdf.numel() - 1)
        _, height, width = self.shape
        views = flat // (height * width)
        rows = (flat // width) % height
        cols = flat % width
        sdf = self.instance_sdfs[views, :, rows, cols].float()
        targets = (sdf < 0).float() if self.hard_targets else soft_mask(sdf, self.temperature)
        pixels = torch.stack([cols, rows], dim=-1).float()
        return RayBatch(views=views, pixels=pixels, targets=targets)


def rays_in_frame(
    view_to_frame: Float[Tensor, "V 4 4"],
    intrinsics: Float[Tensor, "3 3"],
    views: Int64[Tensor, "R"],
    pixels: Float[Tensor, "R 2"],
) -> tuple[Float[Tensor, "R 3"], Float[Tensor, "R 3"]]:
    """Origins and unit directions of pixel rays of several views, expressed in one frame.

    Args:
        view_to_frame: rigid transforms from each view's camera to the common frame (e.g. the
            target's gravity-aligned frame), metres.
        intrinsics: shared pinhole matrix, pixels.
        views: view of each ray.
        pixels: pixel ``(u, v)`` of each ray.
    """
    directions_camera = pixel_directions(pixels, intrinsics)
    transforms = view_to_frame[views]
    origins = transforms[:, :3, 3]
    directions = (transforms[:, :3, :3] @ directions_camera[:, :, None])[:, :, 0]
    return origins, directions / directions.norm(dim=-1, keepdim=True)


def stack_instance_sdfs(
    masks: list[dict[int, np.ndarray]], instance_ids: tuple[int, ...], image_size: tuple[int, int]
) -> Float[Tensor, "V N H W"]:
    """Per-view, per-instance signed distances from refined masks (absent instance = far away).

    Stored as float16 (half the memory of a 17-view, 10-car, 1408x376 target: about 180 MB):
    its spacing is below 0.07 px up to 128 px from a contour, where the soft masks are not flat.

    Args:
        masks: per view, the refined (H, W) bool mask of each visible instance, by id.
        instance_ids: instance order of the result.
        image_size: (W, H) pixels.
    """
    width, height = image_size
    stacked = np.full((len(masks), len(instance_ids), height, width), _FAR_AWAY, dtype=np.float16)
    for view, view_masks in enumerate(masks):
        for column, instance_id in enumerate(instance_ids):
            if instance_id in view_masks:
                stacked[view, column] = signed_distance(view_masks[instance_id])
    return torch.from_numpy(stacked)


def visibility(
    masks: list[dict[int, np.ndarray]], instance_ids: tuple[int, ...]
) -> Bool[Tensor, "V N"]:
    """Whether each instance is visible (has a refined mask) in each view."""
    return torch.tensor([[i in view for i in instance_ids] for view in masks], dtype=torch.bool)

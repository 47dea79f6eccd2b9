"""Rendered instance masks in the paper's figure style, beside the input masks.

One ray per (down-sampled) pixel is cast through a label renderer ``render_labels(origins,
directions) -> (R, N)`` soft instance labels, and each pixel is coloured by the weighted sum of
the per-instance colours under those labels (the paper's Fig. 5: "each pixel is colored as the
weighted summation based on the rendered soft instance label"). The renderer works in any frame
(for the auto-labeler: the target's gravity-aligned frame); ``camera_to_render`` carries the
camera there.

:func:`box_silhouette_renderer` is an exact, analytic renderer of cuboids (no residual field):
it draws what a target record's boxes alone cover, and stands in where the optimised scene is
not at hand.
"""

from __future__ import annotations

from dataclasses import dataclass
from collections.abc import Callable
from typing import Any

import numpy as np
import torch
from jaxtyping import Float
from torch import Tensor

from vsrd.geometry import rotation_y
from vsrd.report.palette import instance_colour

RenderLabels = Callable[[Tensor, Tensor], Tensor]
"""``render_labels(origins (R, 3), directions (R, 3)) -> labels (R, N)`` in [0, 1]."""


@dataclass(frozen=True)
class MaskRenderConfig:
    """How rendered instance masks are made.

    Attributes:
        downsample: one ray per ``downsample x downsample`` pixel block.
        chunk_rays: rays per call to the renderer (bounds memory).
        gap: rows of grey between the input-mask and rendered-mask panels, pixels (of the
            output).
        upsample: scale both panels back up by ``downsample`` (nearest neighbour), so they line
            up with the frame's other pictures.
    """

    downsample: int = 4
    chunk_rays: int = 8192
    gap: int = 4
    upsample: bool = True


def pixel_rays(
    intrinsics: Float[Tensor, "3 3"],
    camera_to_render: Float[Tensor, "4 4"],
    image_size: tuple[int, int],
    downsample: int,
) -> tuple[Float[Tensor, "R 3"], Float[Tensor, "R 3"], tuple[int, int]]:
    """One unit-length ray per block of ``downsample x downsample`` pixels, row-major.

    The ray of block (row i, column j) passes through the block's centre pixel coordinate
    ``u = downsample * j + (downsample - 1) / 2`` (pixel centres at integers), likewise ``v``.

    Args:
        intrinsics: pinhole matrix, pixels.
        camera_to_render: rigid transform from the camera to the renderer's frame (metres).
        image_size: (width, height) of the full image, pixels.
        downsample: block side, pixels (>= 1).

    Returns:
        Origins and unit directions in the render frame, and the grid (rows h, columns w) with
        ``R = h * w``, ``h = height // downsample``, ``w = width // downsample``.
    """
    if downsample < 1:
        raise ValueError(f"downsample must be >= 1, got {downsample}")
    width, height = image_size
    rows, cols = height // downsample, width // downsample
    dtype = intrinsics.dtype
    offset = (downsample - 1) / 2
    u = torch.arange(cols, dtype=dtype) * downsample + offset
    v = torch.arange(rows, dtype=dtype) * downsample + offset
    grid_v, grid_u = torch.meshgrid(v, u, indexing="ij")
    pixels = torch.stack([grid_u, grid_v, torch.ones_like(grid_u)], dim=-1).reshape(-1, 3)
    directions_camera = pixels @ torch.linalg.inv(intrinsics).T
    directions_camera = directions_camera / directions_camera.norm(dim=-1, keepdim=True)
    rotation = camera_to_render[:3, :3].to(dtype)
    directions = directions_camera @ rotation.T
    origins = camera_to_render[:3, 3].to(dtype).expand_as(directions).clone()
    return origins, directions, (rows, cols)


def render_label_map(
    render_labels: RenderLabels,
    origins: Float[Tensor, "R 3"],
    directions: Float[Tensor, "R 3"],
    grid: tuple[int, int],
    chunk_rays: int,
) -> Float[Tensor, "h w N"]:
    """Run the renderer over all rays in chunks (no gradients) and fold the labels into a grid."""
    chunks = []
    with torch.no_grad():
        for start in range(0, origins.shape[0], chunk_rays):
            stop = start + chunk_rays
            chunks.append(render_labels(origins[start:stop], directions[start:stop]).detach())
    labels = torch.cat(chunks, dim=0)
    return labels.reshape(grid[0], grid[1], labels.shape[-1])


def colour_label_map(
    labels: Float[Tensor, "h w N"], colours: Float[Tensor, "N 3"]
) -> np.ndarray:
    """Paper style: pixel colour = ``sum_k labels_k * colour_k``, background black.

    Args:
        labels: soft instance labels in [0, 1].
        colours: RGB 0..255 per instance.

    Returns:
        (h, w, 3) uint8 RGB.
    """
    mixed = labels.to(colours.dtype) @ colours
    return mixed.clamp(0, 255).round().to(torch.uint8).numpy()


def colour_instance_map(
    instance_ids: np.ndarray, shown_ids: list[int], downsample: int
) -> np.ndarray:
    """The input masks in the same colours: each shown instance's pixels in its colour.

    Args:
        instance_ids: (H, W) int instance ids (0 = none).
        shown_ids: ids to colour; others stay black.
        downsample: sample the centre pixel of each block, as :func:`pixel_rays` does.

    Returns:
        (H // downsample, W // downsample, 3) uint8 RGB.
    """
    height, width = instance_ids.shape
    rows, cols = height // downsample, width // downsample
    offset = (downsample - 1) // 2
    sampled = instance_ids[offset : offset + rows * downsample : downsample,
                           offset : offset + cols * downsample : downsample][:rows, :cols]
    picture = np.zeros((rows, cols, 3), dtype=np.uint8)
    for instance_id in shown_ids:
        picture[sampled == instance_id] = instance_colour(instance_id)
    return picture


def instance_colours(instance_ids: list[int]) -> Float[Tensor, "N 3"]:
    """(N, 3) float RGB 0..255 of instances, in the renderer's label order."""
    return torch.tensor([instance_colour(i) for i in instance_ids], dtype=torch.float64).reshape(-1, 3)


def mask_figure(input_masks: np.ndarray, rendered_masks: np.ndarray, gap: int) -> np.ndarray:
    """Input masks above rendered masks, separated by ``gap`` grey rows: (2h + gap, w, 3) uint8."""
    if input_masks.shape != rendered_masks.shape:
        raise ValueError(f"panel shapes differ: {input_masks.shape} vs {rendered_masks.shape}")
    separator = np.full((gap, input_masks.shape[1], 3), 128, dtype=np.uint8)
    return np.concatenate([input_masks, separator, rendered_masks], axis=0)


def rendered_mask_figure(
    render_labels: RenderLabels,
    instance_ids: list[int],
    instance_map: np.ndarray,
    intrinsics: np.ndarray,
    camera_to_render: np.ndarray,
    config: MaskRenderConfig = MaskRenderConfig(),
) -> np.ndarray:
    """The whole figure for one frame: input masks (top) and rendered masks (bottom).

    Args:
        render_labels: renderer in the render frame; label column k belongs to ``instance_ids[k]``.
        instance_ids: the renderer's instances, in label order.
        instance_map: (H, W) int instance ids of the frame (0 = none).
        intrinsics: (3, 3) pinhole matrix, pixels.
        camera_to_render: (4, 4) camera to render frame.

    Returns:
        (2 * h + gap, w, 3) uint8 RGB: ``h, w = (H // d) * d, (W // d) * d`` when
        ``config.upsample`` (nearest neighbour), else ``H // d, W // d``; ``d = config.downsample``.
    """
    height, width = instance_map.shape
    origins, directions, grid = pixel_rays(
        torch.as_tensor(intrinsics, dtype=torch.float64),
        torch.as_tensor(camera_to_render, dtype=torch.float64),
        (width, height),
        config.downsample,
    )
    labels = render_label_map(render_labels, origins, directions, grid, config.chunk_rays)
    rendered = colour_label_map(labels, instance_colours(instance_ids))
    inputs = colour_instance_map(instance_map, instance_ids, config.downsample)
    if config.upsample:
        rendered, inputs = (panel.repeat(config.downsample, 0).repeat(config.downsample, 1)
                            for panel in (rendered, inputs))
    return mask_figure(inputs, rendered, config.gap)


def box_silhouette_renderer(
    centres: Float[Tensor, "N 3"], sizes_lhw: Float[Tensor, "N 3"], yaws: Float[Tensor, "N"]
) -> RenderLabels:
    """An exact label renderer of yaw-only cuboids: each ray gets a one-hot label of the first
    box it hits (slab test in each box's local frame), zeros when it hits none.

    Boxes and rays share one frame (e.g. the target's gravity-aligned frame), metres. Computed
    in float64; labels come back in the rays' dtype.
    """
    dtype = torch.float64
    centres, sizes_lhw, yaws = centres.to(dtype), sizes_lhw.to(dtype), yaws.to(dtype)
    rotations = rotation_y(yaws)  # (N, 3, 3): local -> frame
    half_sizes = sizes_lhw / 2

    def render(origins: Tensor, directions: Tensor) -> Tensor:
        ray_dtype = origins.dtype
        origins, directions = origins.to(dtype), directions.to(dtype)
        local_origins = torch.einsum("nji,rnj->rni", rotations, origins[:, None, :] - centres)
        local_directions = torch.einsum("nji,rj->rni", rotations, directions)
        tiny = torch.finfo(dtype).tiny
        safe = torch.where(
            local_directions.abs() > tiny, local_directions, torch.full_like(local_directions, tiny)
        )
        t_low = (-half_sizes - local_origins) / safe
        t_high = (half_sizes - local_origins) / safe
        t_enter = torch.minimum(t_low, t_high).amax(dim=-1)
        t_exit = torch.maximum(t_low, t_high).amin(dim=-1)
        hit = t_exit >= t_enter.clamp(min=0)
        depth = torch.where(hit, t_enter.clamp(min=0), torch.full_like(t_enter, torch.inf))
        first = depth.argmin(dim=-1)
        labels = torch.nn.functional.one_hot(first, centres.shape[0]).to(ray_dtype)
        return labels * hit.any(dim=-1, keepdim=True).to(ray_dtype)

    return render


def scene_label_renderer(scene: Any, **render_options: Any) -> RenderLabels:
    """Adapt the auto-labeler's ``SilhouetteScene`` (``render(origins, directions, **options) ->
    SceneRender`` with ``.labels`` (R, N)) to :data:`RenderLabels`.

    ``render_options`` are the keyword arguments of ``SilhouetteScene.render`` (near, far,
    coarse_samples, fine_samples, std, temperature, use_residual, eikonal).
    """

    def render(origins: Tensor, directions: Tensor) -> Tensor:
        options = {"eikonal": False, **render_options}
        return scene.render(origins.float(), directions.float(), **options).labels.double()

    return render



"""Encoding 3D boxes into CenterNet targets on the stride-4 grid, and decoding head outputs back.

Conventions (see :mod:`vsrd.conventions`): camera frame (x right, y down, z forward), metres,
radians; boxes are (centre, size = (length, height, width), yaw). Pixel centres sit at integer
coordinates; heatmap cell ``i`` covers input pixels ``[4 i, 4 i + 4)``, so a pixel coordinate
``u`` has the cell coordinate ``(u + 0.5) / 4 - 0.5`` (:func:`pixel_to_cell`).

Heads (raw channels, see :mod:`vsrd.detector.model`):

- ``heatmap`` (1): logit of "a projected 3D box centre lies in this cell".
- ``offset`` (2): projected 3D centre minus the cell, in cells (sub-cell part, or more for
  truncated objects whose centre projects outside the image and is clamped to the border).
- ``depth`` (1): log of the depth at the reference focal length, ``z * f_ref / fx``.
- ``depth_log_sigma`` (1): log of the Laplacian scale of that depth.
- ``size`` (3): logits of the (length, height, width) lerp between ``size_min`` and ``size_max``.
- ``orientation`` (3 B): B bin logits of the observation angle alpha, then (sin, cos) of the
  residual to each bin centre.
- ``box2d`` (4): signed distances (left, top, right, bottom) from the cell centre to the 2D box
  edges, in cells.
- ``confidence`` (1): logit of the predicted quality exp(-L_box) of the 3D box.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from jaxtyping import Float, Int64
from torch import Tensor

from vsrd.detector.config import OUTPUT_STRIDE, DecodeConfig, ModelConfig, TargetConfig
from vsrd.detector.label_filter import ignore_map, select_targets
from vsrd.geometry import project_points

HEAD_CHANNELS_FIXED: dict[str, int] = {
    "heatmap": 1,
    "offset": 2,
    "depth": 1,
    "depth_log_sigma": 1,
    "size": 3,
    "box2d": 4,
    "confidence": 1,
}
"""Channels of every head except ``orientation`` (which has 3 x bins)."""


OBJECT_TARGETS: tuple[str, ...] = (
    "indices", "cell", "offset", "depth", "centre", "size", "yaw", "alpha",
    "orientation_bin", "orientation_residual", "box2d", "confidence",
)
"""Per-object keys of :func:`encode_targets` (each (K, ...) beside ``mask`` and ``heatmap``)."""


def head_channels(model: ModelConfig) -> dict[str, int]:
    """Raw output channels of each head."""
    return {**HEAD_CHANNELS_FIXED, "orientation": 3 * model.orientation_bins}


def pixel_to_cell(pixels: Float[Tensor, "*batch"]) -> Float[Tensor, "*batch"]:
    """Input-pixel coordinate -> heatmap-cell coordinate (pixel centres at integers)."""
    return (pixels + 0.5) / OUTPUT_STRIDE - 0.5


def cell_to_pixel(cells: Float[Tensor, "*batch"]) -> Float[Tensor, "*batch"]:
    """Heatmap-cell coordinate -> input-pixel coordinate (inverse of :func:`pixel_to_cell`)."""
    return (cells + 0.5) * OUTPUT_STRIDE - 0.5


def wrap(angle: Float[Tensor, "*batch"]) -> Float[Tensor, "*batch"]:
    """Wrap radians to (-pi, pi]."""
    return torch.atan2(torch.sin(angle), torch.cos(angle))


def ray_angle(centre: Float[Tensor, "*batch 3"]) -> Float[Tensor, "*batch"]:
    """``atan2(x, z)``: the viewing-ray angle of a point, so that ``yaw = alpha + ray_angle``."""
    return torch.atan2(centre[..., 0], centre[..., 2])


def bin_centres(bins: int, like: Tensor) -> Float[Tensor, "bins"]:
    """Centres of the orientation bins, ``k * 2 pi / bins`` wrapped to (-pi, pi]."""
    return wrap(torch.arange(bins, dtype=like.dtype, device=like.device) * (2 * math.pi / bins))


def encode_alpha(
    alpha: Float[Tensor, "*batch"], bins: int
) -> tuple[Int64[Tensor, "*batch"], Float[Tensor, "*batch"]]:
    """Nearest bin of an observation angle and the residual to its centre (radians)."""
    width = 2 * math.pi / bins
    index = torch.remainder(torch.round(alpha / width), bins).long()
    residual = wrap(alpha - bin_centres(bins, alpha)[index])
    return index, residual


def decode_alpha(
    bin_index: Int64[Tensor, "*batch"], residual_sin_cos: Float[Tensor, "*batch 2"], bins: int
) -> Float[Tensor, "*batch"]:
    """Observation angle from a bin and (sin, cos) of the residual (need not be normalised)."""
    residual = torch.atan2(residual_sin_cos[..., 0], residual_sin_cos[..., 1])
    return wrap(bin_centres(bins, residual_sin_cos)[bin_index] + residual)


def decode_size(raw: Float[Tensor, "*batch 3"], model: ModelConfig) -> Float[Tensor, "*batch 3"]:
    """(length, height, width) = size_min + (size_max - size_min) * sigmoid(raw), metres."""
    low = torch.tensor(model.size_min, dtype=raw.dtype, device=raw.device)
    high = torch.tensor(model.size_max, dtype=raw.dtype, device=raw.device)
    return low + (high - low) * torch.sigmoid(raw)


def encode_size(size: Float[Tensor, "*batch 3"], model: ModelConfig) -> Float[Tensor, "*batch 3"]:
    """Inverse of :func:`decode_size`; sizes are clamped just inside the range first."""
    low = torch.tensor(model.size_min, dtype=size.dtype, device=size.device)
    high = torch.tensor(model.size_max, dtype=size.dtype, device=size.device)
    fraction = ((size - low) / (high - low)).clamp(1e-4, 1 - 1e-4)
    return torch.logit(fraction)


def decode_depth(
    raw: Float[Tensor, "*batch"], focal_x: Float[Tensor, "*batch"], model: ModelConfig
) -> Float[Tensor, "*batch"]:
    """Depth z (metres) from the raw depth head: ``exp(raw) * fx / f_ref``."""
    return torch.exp(raw) * focal_x / model.reference_focal


def network_depth(
    depth: Float[Tensor, "*batch"], focal_x: Float[Tensor, "*batch"], model: ModelConfig
) -> Float[Tensor, "*batch"]:
    """Depth at the reference focal length, ``z * f_ref / fx`` (what ``exp(raw depth)`` predicts)."""
    return depth * model.reference_focal / focal_x


def unproject_centre(
    cell_xy: Float[Tensor, "*batch 2"],
    depth: Float[Tensor, "*batch"],
    intrinsics: Float[Tensor, "*batch 3 3"],
) -> Float[Tensor, "*batch 3"]:
    """3D centre (camera frame, metres) from its projection in cells and its depth."""
    pixels = cell_to_pixel(cell_xy)
    fx, fy = intrinsics[..., 0, 0], intrinsics[..., 1, 1]
    cx, cy = intrinsics[..., 0, 2], intrinsics[..., 1, 2]
    x = (pixels[..., 0] - cx) / fx * depth
    y = (pixels[..., 1] - cy) / fy * depth
    return torch.stack([x, y, depth], dim=-1)


def decode_box2d(
    cell_xy: Float[Tensor, "*batch 2"], ltrb: Float[Tensor, "*batch 4"]
) -> Float[Tensor, "*batch 4"]:
    """2D box (x1, y1, x2, y2) in input pixels from a cell and signed edge distances in cells.

    Edges are ordered (x1 <= x2, y1 <= y2) even where the distances cross (an untrained head).
    """
    left, top, right, bottom = ltrb.unbind(-1)
    x, y = cell_xy[..., 0], cell_xy[..., 1]
    xs = torch.stack([x - left, x + right], dim=-1)
    ys = torch.stack([y - top, y + bottom], dim=-1)
    corners = torch.stack(
        [xs.amin(dim=-1), ys.amin(dim=-1), xs.amax(dim=-1), ys.amax(dim=-1)], dim=-1
    )
    return cell_to_pixel(corners)


@dataclass(frozen=True)
class DecodedBoxes:
    """Boxes decoded from gathered head outputs (any leading shape ``*batch``)."""

    centre: Tensor
    """(*batch, 3) camera frame, metres."""
    size: Tensor
    """(*batch, 3) (length, height, width), metres."""
    yaw: Tensor
    """(*batch,) radians."""
    alpha: Tensor
    """(*batch,) observation angle, radians."""
    box2d: Tensor
    """(*batch, 4) input pixels."""
    depth_log_sigma: Tensor
    """(*batch,) log Laplacian scale of the network depth."""


def decode_boxes(
    gathered: dict[str, Tensor],
    cell_xy: Float[Tensor, "*batch 2"],
    intrinsics: Float[Tensor, "*batch 3 3"],
    model: ModelConfig,
) -> DecodedBoxes:
    """Decode heads gathered at cells (``gathered[name]``: (*batch, channels)) into boxes.

    The orientation bin is the arg-max bin; yaw = alpha + atan2(x, z) of the decoded centre.
    """
    bins = model.orientation_bins
    depth = decode_depth(gathered["depth"][..., 0], intrinsics[..., 0, 0], model)
    centre = unproject_centre(cell_xy + gathered["offset"], depth, intrinsics)
    orientation = gathered["orientation"]
    bin_index = orientation[..., :bins].argmax(dim=-1)
    alpha = decode_alpha(bin_index, bin_residuals(orientation, bin_index, bins), bins)
    return DecodedBoxes(
        centre=centre,
        size=decode_size(gathered["size"], model),
        yaw=wrap(alpha + ray_angle(centre)),
        alpha=alpha,
        box2d=decode_box2d(cell_xy, gathered["box2d"]),
        depth_log_sigma=gathered["depth_log_sigma"][..., 0],
    )


def bin_residuals(
    orientation: Float[Tensor, "*batch channels"], bin_index: Int64[Tensor, "*batch"], bins: int
) -> Float[Tensor, "*batch 2"]:
    """(sin, cos) residual channels of the chosen bin from the raw orientation head."""
    pairs = orientation[..., bins:].unflatten(-1, (bins, 2))
    index = bin_index[..., None, None].expand(*bin_index.shape, 1, 2)
    return pairs.gather(-2, index)[..., 0, :]


def gather_heads(
    outputs: dict[str, Float[Tensor, "B _ H W"]], indices: Int64[Tensor, "B K"]
) -> dict[str, Tensor]:
    """Head outputs at flat cell indices ``y * W + x``: each (B, K, channels)."""
    gathered = {}
    for name, maps in outputs.items():
        flat = maps.flatten(2)
        index = indices[:, None, :].expand(-1, flat.shape[1], -1)
        gathered[name] = flat.gather(2, index).transpose(1, 2)
    return gathered


def encode_targets(
    centre: Float[Tensor, "N 3"],
    size: Float[Tensor, "N 3"],
    yaw: Float[Tensor, "N"],
    box2d: Float[Tensor, "N 4"],
    confidence: Float[Tensor, "N"],
    intrinsics: Float[Tensor, "3 3"],
    input_size: tuple[int, int],
    model: ModelConfig,
    config: TargetConfig,
    ignore_boxes: Float[Tensor, "M 4"] | None = None,
) -> dict[str, Tensor]:
    """Targets of one image (all objects after augmentation, camera frame, input pixels).

    Targets are chosen by :func:`~vsrd.detector.label_filter.select_targets` (the rest are
    left out or become ignore regions); at most ``config.max_objects`` are kept, nearest first.
    ``ignore_boxes`` (input pixels, e.g. unlabelled instance masks) are ignore regions as well.
    A projected centre outside the image (allowed with ``centre_in_image`` off) is clamped to
    the border cell and the offset carries the rest.

    Returns (K = ``config.max_objects``, Hc, Wc = input size / 4):
        ``heatmap`` (1, Hc, Wc) Gaussian peaks (max-merged), ``ignore`` (1, Hc, Wc) 1 on cells
        the heatmap loss leaves out, ``mask`` (K,) bool,
        ``indices`` (K,) flat cell index, ``cell`` (K, 2) integer cell (x, y) as float,
        ``offset`` (K, 2) cells, ``depth`` (K,) network depth (``z f_ref / fx``),
        ``centre`` (K, 3), ``size`` (K, 3), ``yaw`` (K,), ``alpha`` (K,),
        ``orientation_bin`` (K,), ``orientation_residual`` (K,), ``box2d`` (K, 4) signed
        (l, t, r, b) in cells, ``confidence`` (K,).
    """
    width, height = input_size
    cells_w, cells_h = width // OUTPUT_STRIDE, height // OUTPUT_STRIDE
    capacity = config.max_objects
    dtype = torch.float32
    centre, size, yaw = centre.to(dtype), size.to(dtype), yaw.to(dtype)
    box2d, confidence, intrinsics = box2d.to(dtype), confidence.to(dtype), intrinsics.to(dtype)

    sides = torch.stack([box2d[:, 2] - box2d[:, 0], box2d[:, 3] - box2d[:, 1]], dim=-1)
    usable, ignored = select_targets(centre, size, yaw, box2d, intrinsics, input_size, config)
    ignored_boxes = box2d[ignored]
    if ignore_boxes is not None:
        ignored_boxes = torch.cat([ignored_boxes, ignore_boxes.to(dtype).reshape(-1, 4)])
    order = torch.argsort(centre[:, 2])
    order = order[usable[order]][:capacity]
    count = int(order.numel())

    targets = {
        "heatmap": torch.zeros(1, cells_h, cells_w, dtype=dtype),
        "ignore": ignore_map(ignored_boxes, (cells_h, cells_w))[None],
        "mask": torch.zeros(capacity, dtype=torch.bool),
        "indices": torch.zeros(capacity, dtype=torch.long),
        "cell": torch.zeros(capacity, 2, dtype=dtype),
        "offset": torch.zeros(capacity, 2, dtype=dtype),
        "depth": torch.ones(capacity, dtype=dtype),
        "centre": torch.zeros(capacity, 3, dtype=dtype),
        "size": torch.ones(capacity, 3, dtype=dtype),
        "yaw": torch.zeros(capacity, dtype=dtype),
        "alpha": torch.zeros(capacity, dtype=dtype),
        "orientation_bin": torch.zeros(capacity, dtype=torch.long),
        "orientation_residual": torch.zeros(capacity, dtype=dtype),
        "box2d": torch.zeros(capacity, 4, dtype=dtype),
        "confidence": torch.zeros(capacity, dtype=dtype),
    }
    if count == 0:
        return targets
    centre, size, yaw = centre[order], size[order], yaw[order]
    box2d, confidence = box2d[order], confidence[order]

    projected = pixel_to_cell(project_points(centre, intrinsics))
    limits = torch.tensor([cells_w - 1, cells_h - 1], dtype=dtype)
    cell = torch.minimum(torch.floor(projected).clamp(min=0), limits)
    box_cells = pixel_to_cell(box2d)
    ltrb = torch.stack(
        [
            cell[:, 0] - box_cells[:, 0],
            cell[:, 1] - box_cells[:, 1],
            box_cells[:, 2] - cell[:, 0],
            box_cells[:, 3] - cell[:, 1],
        ],
        dim=-1,
    )
    alpha = wrap(yaw - ray_angle(centre))
    orientation_bin, orientation_residual = encode_alpha(alpha, model.orientation_bins)
    cell_sides = sides[order] / OUTPUT_STRIDE
    sigma = (config.heatmap_sigma_scale * cell_sides.prod(dim=-1).sqrt()).clamp(
        min=config.heatmap_sigma_min
    )
    targets["heatmap"][0] = draw_gaussians(cell, sigma, (cells_h, cells_w))
    targets["ignore"][0][targets["heatmap"][0] > 0.5] = 0.0  # a target's peak is never ignored

    kept = slice(0, count)
    targets["mask"][kept] = True
    targets["indices"][kept] = (cell[:, 1] * cells_w + cell[:, 0]).long()
    targets["cell"][kept] = cell
    targets["offset"][kept] = projected - cell
    targets["depth"][kept] = network_depth(centre[:, 2], intrinsics[0, 0].expand(count), model)
    targets["centre"][kept] = centre
    targets["size"][kept] = size
    targets["yaw"][kept] = wrap(yaw)
    targets["alpha"][kept] = alpha
    targets["orientation_bin"][kept] = orientation_bin
    targets["orientation_residual"][kept] = orientation_residual
    targets["box2d"][kept] = ltrb
    targets["confidence"][kept] = confidence
    return targets


def draw_gaussians(
    cell: Float[Tensor, "N 2"], sigma: Float[Tensor, "N"], shape: tuple[int, int]
) -> Float[Tensor, "H W"]:
    """Max over objects of ``exp(-|p - cell|^2 / (2 sigma^2))``: exactly 1 at each object's cell."""
    cells_h, cells_w = shape
    ys = torch.arange(cells_h, dtype=cell.dtype)[None, :, None]
    xs = torch.arange(cells_w, dtype=cell.dtype)[None, None, :]
    squared = (xs - cell[:, 0, None, None]) ** 2 + (ys - cell[:, 1, None, None]) ** 2
    peaks = torch.exp(-squared / (2 * sigma[:, None, None] ** 2))
    return peaks.amax(dim=0)


@dataclass(frozen=True)
class Detections:
    """Detections of one image: ``N`` boxes in the camera frame of the network input."""

    centre: Tensor
    """(N, 3) metres."""
    size: Tensor
    """(N, 3) (length, height, width), metres."""
    yaw: Tensor
    """(N,) radians."""
    box2d: Tensor
    """(N, 4) input pixels."""
    score: Tensor
    """(N,) centre score x confidence (or the centre score alone)."""
    centre_score: Tensor
    """(N,) heatmap peak value."""
    confidence: Tensor
    """(N,) confidence-head output."""


def decode_detections(
    outputs: dict[str, Float[Tensor, "B _ H W"]],
    intrinsics: Float[Tensor, "B 3 3"],
    model: ModelConfig,
    config: DecodeConfig,
) -> list[Detections]:
    """Heatmap peaks (local maxima, top ``max_detections``) decoded into boxes, per image."""
    heat = torch.sigmoid(outputs["heatmap"].float())
    pooled = F.max_pool2d(heat, config.peak_kernel, stride=1, padding=config.peak_kernel // 2)
    heat = torch.where(pooled == heat, heat, torch.zeros_like(heat))
    batch, _, _, cells_w = heat.shape
    count = min(config.max_detections, heat[0, 0].numel())
    centre_score, indices = heat.flatten(1).topk(count, dim=1)
    cell_xy = torch.stack([indices % cells_w, indices // cells_w], dim=-1).float()
    gathered = gather_heads({k: v.float() for k, v in outputs.items()}, indices)
    per_peak_intrinsics = intrinsics.float()[:, None].expand(-1, count, -1, -1)
    boxes = decode_boxes(gathered, cell_xy, per_peak_intrinsics, model)
    confidence = torch.sigmoid(gathered["confidence"][..., 0])
    score = centre_score * confidence if config.use_confidence else centre_score
    results = []
    for image in range(batch):
        keep = score[image] >= config.score_threshold
        results.append(
            Detections(
                centre=boxes.centre[image][keep],
                size=boxes.size[image][keep],
                yaw=boxes.yaw[image][keep],
                box2d=boxes.box2d[image][keep],
                score=score[image][keep],
                centre_score=centre_score[image][keep],
                confidence=confidence[image][keep],
            )
        )
    return results

"""Training losses of the detector.

- Heatmap: CenterNet's penalty-reduced focal loss, never weighted by label confidence.
- Box: MonoDIS's disentangled corner loss (supplementary Eq. S3): the 8 corners of
  ``B(d_hat, l, theta)``, ``B(d, l_hat, theta)`` and ``B(d, l, theta_hat)`` against those of
  ``B(d, l, theta)``, Huber, averaged over the 24 coordinates of each group.
- Further regression terms: Laplacian log-depth with learned uncertainty, sub-cell centre offset,
  2D box edges, orientation bin (cross entropy) and residual.
- Confidence: BCE of the confidence head towards ``exp(-stop_gradient(L_box))``.

Every regression term of instance ``m`` is multiplied by its label confidence ``C_m`` and the sum
is divided by the number of positives ``M`` (the paper's Eq. 7, normalised):
``sum_m C_m L_m / M``; ``LossConfig.weight_normalisation="weights"`` divides by ``sum_m C_m``
instead (redistributes, does not shrink). The loss is weighted, the tensors are not.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from jaxtyping import Float
from torch import Tensor

from vsrd.detector.config import LossConfig, ModelConfig
from vsrd.detector.targets import (
    OBJECT_TARGETS,
    bin_residuals,
    decode_alpha,
    decode_depth,
    decode_size,
    gather_heads,
    ray_angle,
    unproject_centre,
    wrap,
)
from vsrd.geometry import box_corners


def focal_heatmap_loss(
    logits: Float[Tensor, "B 1 H W"],
    heatmap: Float[Tensor, "B 1 H W"],
    config: LossConfig,
    ignore: Float[Tensor, "B 1 H W"] | None = None,
) -> Float[Tensor, ""]:
    """Penalty-reduced pixel-wise focal loss (CenterNet), normalised by the number of peaks.

    Peaks are cells where the target heatmap equals 1; other cells are negatives whose penalty
    is reduced by ``(1 - heatmap) ** beta`` near a peak, except cells where ``ignore`` is 1
    (regions of labelled cars that are not targets), which add nothing.
    """
    logits, heatmap = logits.float(), heatmap.float()
    probability = torch.sigmoid(logits)
    log_p = F.logsigmoid(logits)
    log_not_p = F.logsigmoid(-logits)
    positive = heatmap.eq(1).float()
    positive_loss = -((1 - probability) ** config.focal_alpha) * log_p * positive
    negative_loss = (
        -((1 - heatmap) ** config.focal_beta) * probability**config.focal_alpha * log_not_p
    ) * (1 - positive)
    if ignore is not None:
        negative_loss = negative_loss * (1 - ignore.float())
    peaks = positive.sum().clamp(min=1)
    return (positive_loss.sum() + negative_loss.sum()) / peaks


def corner_huber(
    corners: Float[Tensor, "M 8 3"], reference: Float[Tensor, "M 8 3"], delta: float
) -> Float[Tensor, "M"]:
    """Huber distance between corresponding corners, averaged over the 24 coordinates."""
    return F.huber_loss(corners, reference, reduction="none", delta=delta).mean(dim=(-1, -2))


def disentangled_box_loss(
    centre_hat: Float[Tensor, "M 3"],
    size_hat: Float[Tensor, "M 3"],
    yaw_hat: Float[Tensor, "M"],
    centre: Float[Tensor, "M 3"],
    size: Float[Tensor, "M 3"],
    yaw: Float[Tensor, "M"],
    delta: float = 1.0,
) -> dict[str, Float[Tensor, "M"]]:
    """MonoDIS disentangled corner loss per instance: one term per parameter group.

    Returns ``size``, ``location`` and ``orientation`` terms (each (M,), metres under Huber) and
    their sum ``box``. Zero for a perfect prediction.
    """
    reference = box_corners(centre, size, yaw)
    terms = {
        "size": corner_huber(box_corners(centre, size_hat, yaw), reference, delta),
        "location": corner_huber(box_corners(centre_hat, size, yaw), reference, delta),
        "orientation": corner_huber(box_corners(centre, size, yaw_hat), reference, delta),
    }
    terms["box"] = terms["size"] + terms["location"] + terms["orientation"]
    return terms


def laplacian_depth_loss(
    log_depth_hat: Float[Tensor, "M"], log_sigma: Float[Tensor, "M"], depth: Float[Tensor, "M"]
) -> Float[Tensor, "M"]:
    """Aleatoric Laplacian negative log-likelihood of the log depth,
    ``sqrt(2) exp(-s) |log z_hat - log z| + s`` (relative error: scale-free across depths)."""
    return math.sqrt(2) * torch.exp(-log_sigma) * (log_depth_hat - torch.log(depth)).abs() + log_sigma


def weighted_mean(
    per_instance: Float[Tensor, "M"], weights: Float[Tensor, "M"], normalisation: str = "positives"
) -> Float[Tensor, ""]:
    """``sum_m w_m L_m / M`` (``positives``, the paper) or ``sum_m w_m L_m / sum_m w_m``
    (``weights``: the weights divided by their mean, so equal weights give the plain mean);
    0 when there is no instance or every weight is 0."""
    if normalisation == "weights":
        return (per_instance * weights).sum() / weights.sum().clamp(min=1e-6)
    if normalisation != "positives":
        raise ValueError(f"unknown weight normalisation {normalisation!r}")
    count = max(per_instance.shape[0], 1)
    return (per_instance * weights).sum() / count


def detector_loss(
    outputs: dict[str, Tensor],
    targets: dict[str, Tensor],
    intrinsics: Float[Tensor, "B 3 3"],
    model: ModelConfig,
    config: LossConfig,
    confidence_weighting: bool = True,
) -> dict[str, Tensor]:
    """All loss terms of a batch and their weighted total ``loss``.

    Args:
        outputs: raw head maps (B, C, H/4, W/4) from :class:`~vsrd.detector.model.MonocularDetector`.
        targets: batched :func:`~vsrd.detector.targets.encode_targets` (leading dimension B).
        intrinsics: of the network input (after augmentation), pixels.
        confidence_weighting: multiply each instance's regression terms by its label confidence.

    Returns scalars: ``loss`` and every unweighted-by-loss-config term (``heatmap``, ``box``,
    ``size``, ``location``, ``orientation``, ``depth``, ``offset``, ``box2d``,
    ``orientation_bin``, ``orientation_residual``, ``confidence``), each already multiplied by
    the label weights where that applies; ``positives`` = M.
    """
    outputs = {name: value.float() for name, value in outputs.items()}
    heatmap = focal_heatmap_loss(outputs["heatmap"], targets["heatmap"], config, targets.get("ignore"))

    mask = targets["mask"]
    gathered = {k: v[mask] for k, v in gather_heads(outputs, targets["indices"]).items()}
    picked = {name: targets[name][mask] for name in OBJECT_TARGETS}
    camera = intrinsics.float()[:, None].expand(-1, mask.shape[1], -1, -1)[mask]
    labels = picked["confidence"] if confidence_weighting else torch.ones_like(picked["confidence"])

    bins = model.orientation_bins
    size_hat = decode_size(gathered["size"], model)
    depth_hat = decode_depth(gathered["depth"][:, 0], camera[:, 0, 0], model)
    centre_hat = unproject_centre(picked["cell"] + gathered["offset"], depth_hat, camera)
    residual_hat = bin_residuals(gathered["orientation"], picked["orientation_bin"], bins)
    alpha_hat = decode_alpha(picked["orientation_bin"], residual_hat, bins)
    yaw_hat = wrap(alpha_hat + ray_angle(picked["centre"]))

    box_terms = disentangled_box_loss(
        centre_hat, size_hat, yaw_hat,
        picked["centre"], picked["size"], picked["yaw"],
        delta=config.huber_delta,
    )
    per_instance = {
        **box_terms,
        "depth": laplacian_depth_loss(
            gathered["depth"][:, 0], gathered["depth_log_sigma"][:, 0], picked["depth"]
        ),
        "offset": (gathered["offset"] - picked["offset"]).abs().sum(dim=-1),
        "box2d": (gathered["box2d"] - picked["box2d"]).abs().sum(dim=-1),
        "orientation_bin": F.cross_entropy(
            gathered["orientation"][:, :bins], picked["orientation_bin"], reduction="none"
        )
        if mask.any()
        else gathered["orientation"][:, 0],
        "orientation_residual": (
            residual_hat
            - torch.stack(
                [torch.sin(picked["orientation_residual"]), torch.cos(picked["orientation_residual"])],
                dim=-1,
            )
        ).abs().sum(dim=-1),
    }
    quality = torch.exp(-box_terms["box"].detach())
    confidence_bce = F.binary_cross_entropy_with_logits(
        gathered["confidence"][:, 0], quality, reduction="none"
    )
    confidence_weights = labels if config.weight_confidence_loss_by_label else torch.ones_like(labels)

    normalisation = config.weight_normalisation
    terms = {name: weighted_mean(value, labels, normalisation) for name, value in per_instance.items()}
    terms["confidence"] = weighted_mean(confidence_bce, confidence_weights, normalisation)
    terms["heatmap"] = heatmap
    total = (
        config.heatmap * heatmap
        + config.box * terms["box"]
        + config.depth * terms["depth"]
        + config.offset * terms["offset"]
        + config.box2d * terms["box2d"]
        + config.orientation_bin * terms["orientation_bin"]
        + config.orientation_residual * terms["orientation_residual"]
        + config.confidence * terms["confidence"]
    )
    terms["loss"] = total
    terms["positives"] = torch.tensor(float(mask.sum()))
    return terms

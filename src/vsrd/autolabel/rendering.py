"""Small pure functions of SDF-based volume rendering (NeuS), in the style of nerfacc.

Vocabulary: ``R`` rays, ``S`` samples (or sections) per ray, ``B`` bin edges per ray. Ray
distances ``t`` are metres along unit directions. A *section* is the interval between two
consecutive sample distances; alphas, transmittances and weights are per section.
"""

from __future__ import annotations

import torch
from jaxtyping import Float
from torch import Tensor

DEFAULT_PDF_PADDING = 1e-5
"""Added to every bin weight before normalising, so an all-zero ray samples uniformly."""

DEFAULT_ALPHA_EPSILON = 1e-6
"""Guards the division in the NeuS alpha."""


def stratified_samples(
    num_rays: int,
    num_samples: int,
    near: float,
    far: float,
    *,
    perturb: bool = True,
    generator: torch.Generator | None = None,
    dtype: torch.dtype = torch.float32,
    device: torch.device | str = "cpu",
) -> Float[Tensor, "R S"]:
    """Stratified distances: ``[near, far]`` cut into ``S`` equal bins, one sample per bin,
    uniformly jittered in it (``perturb``) or at its centre.

    ``t_i = near + (i + u_i) (far - near) / S`` with ``u_i ~ U[0, 1)`` (or 0.5); sorted.

    The generator, if given, must live on ``device``.

    Example:
        >>> stratified_samples(1, 4, 0.0, 4.0, perturb=False)
        tensor([[0.5000, 1.5000, 2.5000, 3.5000]])
    """
    if not far > near:
        raise ValueError(f"far ({far}) must exceed near ({near})")
    if num_samples < 1:
        raise ValueError(f"need at least one sample per ray, got {num_samples}")
    step = (far - near) / num_samples
    lower = near + step * torch.arange(num_samples, dtype=dtype, device=device)
    if perturb:
        jitter = torch.rand(num_rays, num_samples, generator=generator, dtype=dtype, device=device)
    else:
        jitter = torch.full((num_rays, num_samples), 0.5, dtype=dtype, device=device)
    return lower + step * jitter



def stratified_samples_between(
    near: Float[Tensor, " R"],
    far: Float[Tensor, " R"],
    num_samples: int,
    *,
    perturb: bool = True,
    generator: torch.Generator | None = None,
) -> Float[Tensor, "R S"]:
    """Stratified distances with a per-ray range: ``[near_r, far_r]`` cut into ``S`` equal bins,
    one sample per bin, jittered in it (``perturb``) or at its centre. Sorted; no gradient.

    ``t_ri = near_r + (i + u_ri) (far_r - near_r) / S`` with ``u ~ U[0, 1)`` (or 0.5). An empty
    range (``far_r <= near_r``) puts every sample at ``near_r``.

    Example:
        >>> stratified_samples_between(torch.tensor([0.0, 2.0]), torch.tensor([4.0, 3.0]), 2,
        ...                            perturb=False)
        tensor([[1.0000, 3.0000],
                [2.2500, 2.7500]])
    """
    if num_samples < 1:
        raise ValueError(f"need at least one sample per ray, got {num_samples}")
    near, far = near.detach(), far.detach()
    step = ((far - near).clamp(min=0.0) / num_samples)[:, None]
    index = torch.arange(num_samples, dtype=near.dtype, device=near.device)
    if perturb:
        jitter = torch.rand(near.shape[0], num_samples, generator=generator, dtype=near.dtype,
                            device=near.device)
    else:
        jitter = torch.full((near.shape[0], num_samples), 0.5, dtype=near.dtype, device=near.device)
    return near[:, None] + step * (index + jitter)

def sample_pdf(
    bins: Float[Tensor, "R B"],
    weights: Float[Tensor, "R Bm1"],
    num_samples: int,
    *,
    deterministic: bool = False,
    padding: float = DEFAULT_PDF_PADDING,
    generator: torch.Generator | None = None,
) -> Float[Tensor, "R F"]:
    """Inverse-CDF sampling of the piecewise-constant density with ``weights`` on the intervals
    between the sorted ``bins`` edges (NeRF's hierarchical sampling).

    ``pdf_j = (w_j + padding) / sum(w + padding)``, ``cdf_0 = 0``, ``cdf_{j+1} = cdf_j + pdf_j``;
    a uniform ``u`` (sorted quantiles ``(k + 0.5) / F`` if ``deterministic``) maps to
    ``t = bins_j + (u - cdf_j) / pdf_j (bins_{j+1} - bins_j)`` with ``cdf_j <= u < cdf_{j+1}``.
    No gradient flows (the samples are positions, not parameters). Result sorted per ray.

    Example:
        >>> sample_pdf(torch.tensor([[0.0, 1.0, 2.0]]), torch.tensor([[0.0, 1.0]]), 2,
        ...            deterministic=True, padding=0.0)
        tensor([[1.2500, 1.7500]])
    """
    bins, weights = bins.detach(), weights.detach()
    padded = weights + padding
    pdf = padded / padded.sum(dim=-1, keepdim=True)
    cdf = torch.cat([torch.zeros_like(pdf[:, :1]), pdf.cumsum(dim=-1)], dim=-1)
    cdf[:, -1] = 1.0
    num_rays = bins.shape[0]
    if deterministic:
        quantiles = (torch.arange(num_samples, dtype=bins.dtype, device=bins.device) + 0.5)
        uniform = (quantiles / num_samples).expand(num_rays, num_samples).contiguous()
    else:
        uniform = torch.rand(
            num_rays, num_samples, generator=generator, dtype=bins.dtype, device=bins.device
        ).sort(dim=-1).values
    upper = torch.searchsorted(cdf, uniform, right=True).clamp(1, cdf.shape[-1] - 1)
    lower = upper - 1
    cdf_low, cdf_high = cdf.gather(-1, lower), cdf.gather(-1, upper)
    bin_low, bin_high = bins.gather(-1, lower), bins.gather(-1, upper)
    span = cdf_high - cdf_low
    fraction = torch.where(span > 0, (uniform - cdf_low) / span.clamp(min=1e-12), 0.5)
    return bin_low + fraction.clamp(0.0, 1.0) * (bin_high - bin_low)


def section_sdf_estimates(
    midpoint_sdf: Float[Tensor, "R S"],
    cosine: Float[Tensor, "R S"],
    deltas: Float[Tensor, "R S"],
    cos_anneal_ratio: float = 1.0,
) -> tuple[Float[Tensor, "R S"], Float[Tensor, "R S"]]:
    """SDF at the two ends of each section, extrapolated from its midpoint (NeuS).

    ``c = -lerp(relu(0.5 - 0.5 cos), relu(-cos), r)`` with ``cos = d . grad f`` and the anneal
    ratio ``r`` (0 early: the slope never vanishes, 1: the true slope clipped to <= 0);
    ``f_start = f_mid - c delta / 2``, ``f_end = f_mid + c delta / 2``.

    Example (a ray hitting a surface head-on, r = 1):
        >>> section_sdf_estimates(torch.tensor([[0.5]]), torch.tensor([[-1.0]]),
        ...                       torch.tensor([[1.0]]))
        (tensor([[1.]]), tensor([[0.]]))
    """
    slow = torch.relu(0.5 - 0.5 * cosine)
    true = torch.relu(-cosine)
    slope = -torch.lerp(slow, true, cos_anneal_ratio)
    half_step = slope * deltas / 2
    return midpoint_sdf - half_step, midpoint_sdf + half_step


def neus_alpha(
    start_sdf: Float[Tensor, "R S"],
    end_sdf: Float[Tensor, "R S"],
    std: float,
    epsilon: float = DEFAULT_ALPHA_EPSILON,
) -> Float[Tensor, "R S"]:
    """Discrete opacity of each section from the SDF at its ends (NeuS Eq. 13):
    ``alpha = max(0, (Phi(f_start / s) - Phi(f_end / s)) / (Phi(f_start / s) + eps))`` with
    ``Phi`` the sigmoid and ``s = std`` (metres). Entering a surface (f falls through 0) gives
    alpha near 1; leaving it or staying far away gives 0.

    Example:
        >>> neus_alpha(torch.tensor([[5.0, -5.0]]), torch.tensor([[-5.0, 5.0]]), 0.1).round()
        tensor([[1., 0.]])
    """
    start_cdf = torch.sigmoid(start_sdf / std)
    end_cdf = torch.sigmoid(end_sdf / std)
    return torch.relu((start_cdf - end_cdf) / (start_cdf + epsilon)).clamp(max=1.0)


def transmittance_from_alpha(alpha: Float[Tensor, "R S"]) -> Float[Tensor, "R S"]:
    """Light reaching the start of each section: ``T_i = prod_{j < i} (1 - alpha_j)``, so
    ``T_0 = 1`` and ``T`` never rises along a ray.

    Example:
        >>> transmittance_from_alpha(torch.tensor([[0.5, 0.5, 1.0, 0.2]]))
        tensor([[1.0000, 0.5000, 0.2500, 0.0000]])
    """
    survival = torch.cumprod(1.0 - alpha, dim=-1)
    return torch.cat([torch.ones_like(survival[:, :1]), survival[:, :-1]], dim=-1)


def weights_from_alpha(alpha: Float[Tensor, "R S"]) -> Float[Tensor, "R S"]:
    """Rendering weights ``w_i = T_i alpha_i``; per ray ``sum w = 1 - prod (1 - alpha) <= 1``.

    Example:
        >>> weights_from_alpha(torch.tensor([[0.5, 0.5, 1.0, 0.2]]))
        tensor([[0.5000, 0.2500, 0.2500, 0.0000]])
    """
    return transmittance_from_alpha(alpha) * alpha


def composite(
    weights: Float[Tensor, "R S"], values: Float[Tensor, "R S C"]
) -> Float[Tensor, "R C"]:
    """Volume-rendered value per ray: ``sum_i w_i v_i``.

    Example:
        >>> composite(torch.tensor([[0.5, 0.25]]), torch.tensor([[[1.0, 0.0], [0.0, 1.0]]]))
        tensor([[0.5000, 0.2500]])
    """
    # A broadcast product: CPU einsum lowers this to R tiny batched matmuls, far slower.
    return (weights[..., None] * values).sum(dim=-2)

"""The instance-aware silhouette scene of one target: boxes + residual field -> rendered soft
instance labels (paper Sec. 3.1.5, NeuS rendering with hierarchical sampling).

Frame: the target's gravity-aligned frame; metres. Rays come in that frame with unit directions.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from jaxtyping import Bool, Float
from torch import Tensor, nn

from vsrd.autolabel import rendering
from vsrd.autolabel.chunk_threads import map_in_threads
from vsrd.autolabel.intervals import merged_interval, ray_box_intervals
from vsrd.autolabel.fields import BoxParameters, ResidualDistanceField, cuboid_sdf
from vsrd.geometry import to_box_local


UNREACHED_DISTANCE = 1e3
"""SDF (metres) given to a box a ray cannot reach in :meth:`SilhouetteScene.reachable_instance_sdf`."""


@dataclass(frozen=True)
class RayBoxPoses:
    """Where every box is as seen by every ray, for scenes whose boxes move: ray ``r`` (from
    view ``v``) meets box ``n`` at that view's time, at ``centre[r, n]`` with yaw
    ``atan2(cos_sin[r, n, 1], cos_sin[r, n, 0])`` (target aligned frame, metres). Sizes and the
    residual field are shared. Built by :func:`vsrd.autolabel.motion.ray_box_poses`."""

    centre: Float[Tensor, "R N 3"]
    cos_sin: Float[Tensor, "R N 2"]

    def rows(self, index: Tensor | slice) -> "RayBoxPoses":
        """The poses of a subset of the rays (boolean mask, indices or a slice)."""
        return RayBoxPoses(self.centre[index], self.cos_sin[index])


@dataclass
class SceneRender:
    """What one render call returns (``R`` rays, ``N`` instances)."""

    labels: Float[Tensor, "R N"]
    """Rendered soft instance labels ``sum_i w_i s_n(p_i)``; sum over N equals opacity <= 1."""
    opacity: Float[Tensor, " R"]
    """Sum of the rendering weights per ray, in [0, 1]."""
    eikonal: Float[Tensor, ""]
    """Mean ``(|grad f| - 1)^2`` of the scene SDF at the rendered samples (0 if disabled)."""


def soft_union(
    instance_sdf: Float[Tensor, "*b N"], temperature: float
) -> tuple[Float[Tensor, "*b"], Float[Tensor, "*b N"]]:
    """Soft union of instance SDFs: weights ``s = softmin(f / T)`` over instances (the per-point
    instance label of the paper's ``s(p)``) and the scene SDF ``sum_n s_n f_n`` (the released
    code's soft union; it tends to ``min_n f_n`` as ``T -> 0``).

    Example:
        >>> sdf, labels = soft_union(torch.tensor([0.0, 10.0]), 0.1)
        >>> round(float(sdf), 4), labels.argmax().item()
        (0.0, 0)
    """
    if instance_sdf.dim() < 2:
        labels = torch.softmax(-instance_sdf / temperature, dim=-1)
        return (labels * instance_sdf).sum(dim=-1), labels
    # The same sums over the instance axis, taken as the second-last axis of a transposed view:
    # torch's CPU softmax over a short last axis (N ~ 10) is several times slower than over an
    # outer one (same values to float rounding; bench/autolabel_speed.md, speed round).
    swapped = instance_sdf.transpose(-1, -2)
    labels = torch.softmax(-swapped / temperature, dim=-2)
    return (labels * swapped).sum(dim=-2), labels.transpose(-1, -2)


def hard_union(
    instance_sdf: Float[Tensor, "*b N"], temperature: float
) -> tuple[Float[Tensor, "*b"], Float[Tensor, "*b N"]]:
    """Union as the exact ``min_n f_n`` (the paper's equation), labels still ``softmin(f / T)``."""
    if instance_sdf.dim() < 2:
        return instance_sdf.min(dim=-1).values, torch.softmax(-instance_sdf / temperature, dim=-1)
    labels = torch.softmax(-instance_sdf.transpose(-1, -2) / temperature, dim=-2)  # see soft_union
    return instance_sdf.min(dim=-1).values, labels.transpose(-1, -2)


class SilhouetteScene(nn.Module):
    """The boxes of one target and (optionally) their residual distance field.

    Instance SDF ``f_n = cuboid_n + R_n`` (``R_n`` only when ``use_residual``: the paper switches
    the RDF on after a warm-up); scene SDF = union over instances (soft by default). ``motion``
    (optional): the boxes' speeds and yaw rates (:class:`vsrd.autolabel.motion.MotionParameters`);
    the renderer then takes per-ray box poses (:class:`RayBoxPoses`).
    """

    def __init__(
        self,
        boxes: BoxParameters,
        residual: ResidualDistanceField | None,
        motion: nn.Module | None = None,
    ) -> None:
        super().__init__()
        if residual is not None and residual.embeddings.shape[0] != boxes.num_boxes:
            raise ValueError(
                f"residual field has {residual.embeddings.shape[0]} instances, "
                f"boxes {boxes.num_boxes}"
            )
        self.boxes = boxes
        self.residual = residual
        self.motion = motion

    def instance_sdf(
        self,
        points: Float[Tensor, "*b 3"],
        use_residual: bool,
        residual_margin: float | None = None,
        poses: RayBoxPoses | None = None,
        residual_reach: float | None = None,
    ) -> Float[Tensor, "*b N"]:
        """Signed distance (metres) of every point to every instance; target aligned frame.

        ``residual_margin`` (metres): if given, the residual is evaluated only where the cuboid
        SDF is below it and taken as 0 farther out (an approximation: there ``f >= margin``, so
        the NeuS alpha is near 0 anyway). None = exact everywhere. ``poses``: per-ray box poses
        (moving boxes); then ``points`` is ``(R, S, 3)``, ray ``r``'s points against its poses.
        ``residual_reach`` (metres): if given, instance ``n``'s residual is evaluated at a point
        only where its cuboid SDF is below the smallest cuboid SDF there plus this, 0 farther
        (:func:`residual_reach`; an approximation whose soft-union weight is bounded). Both
        limits may be set; a point then needs both.
        """
        if use_residual and self.residual is None:
            raise ValueError("use_residual=True but the scene has no residual field")
        batch_shape = points.shape[:-1]
        if poses is None:
            local = self.boxes.to_local(points.reshape(-1, 3))
        else:
            local = _local_per_ray(points, poses).flatten(1, 2)
        half_size = self.boxes.decode_half_size()[:, None, :]
        distances = cuboid_sdf(local, half_size.expand_as(local))
        if use_residual and residual_margin is None and residual_reach is None:
            distances = distances + self.residual(local)
        elif use_residual:
            cuboid = distances.detach()
            near_box = torch.ones_like(cuboid, dtype=torch.bool)
            if residual_margin is not None:
                near_box = near_box & (cuboid < residual_margin)
            if residual_reach is not None:
                near_box = near_box & (cuboid < cuboid.min(dim=0).values + residual_reach)
            distances = distances + self.residual.forward_masked(local, near_box)
        return distances.transpose(0, 1).reshape(*batch_shape, self.boxes.num_boxes)

    def residual_reach(self, cutoff: float | None, temperature: float) -> float | None:
        """Metres above the smallest cuboid SDF at a point beyond which an instance's residual
        is skipped: ``R_max + cutoff * temperature`` (None: never skipped).

        Why the weight is bounded: with ``f_n = c_n + R_n`` and ``0 <= R_n < R_max``, the
        nearest cuboid ``m`` has ``f_m < c_m + R_max``; an instance with
        ``c_n >= c_m + R_max + k T`` has ``f_n - f_m > k T``, so its soft-union weight is below
        ``exp(-k)`` of instance ``m``'s, whatever either residual is. Taking its residual as 0
        there moves the scene SDF ``sum_n s_n f_n`` by about ``R_max s_n (1 + x)`` at most, with
        ``x = (f_n - f) / T >= k`` and ``s_n <= e^-x``, so by ``R_max (1 + k) e^-k`` (about
        4e-8 m at k = 20), and the rendered labels by less than ``e^-k``. An approximation, not exact: the default (None) evaluates everywhere.
        """
        if cutoff is None:
            return None
        if self.residual is None:
            raise ValueError("residual_cutoff needs a residual field")
        return self.residual.upper_bound + cutoff * temperature

    def reachable_instance_sdf(
        self,
        points: Float[Tensor, "R S 3"],
        reach: Bool[Tensor, "R N"],
        poses: RayBoxPoses | None = None,
    ) -> Float[Tensor, "R S N"]:
        """Cuboid SDF (no residual) of each ray's points to the boxes that ray can reach only;
        every other (ray, box) pair gets :data:`UNREACHED_DISTANCE`, so the soft union there
        is the soft-min over the reachable boxes (the fast renderer's shortcut: a ray's points
        are at least the slab margin from every box it cannot reach). ``poses``: per-ray box
        poses (moving boxes)."""
        rays, samples, _ = points.shape
        ray_index, box_index = reach.nonzero(as_tuple=True)
        if poses is None:
            cos_sin = self.boxes.decode_cos_sin()[box_index]
            centre = self.boxes.decode_centre()[box_index]
        else:
            cos_sin = poses.cos_sin[ray_index, box_index]
            centre = poses.centre[ray_index, box_index]
        cos, sin = cos_sin[:, 0, None], cos_sin[:, 1, None]
        offset = points[ray_index] - centre[:, None, :]
        local = to_box_local(offset, cos, sin)
        half_size = self.boxes.decode_half_size()[box_index][:, None, :].expand_as(local)
        values = cuboid_sdf(local, half_size)
        distances = points.new_full((rays, self.boxes.num_boxes, samples), UNREACHED_DISTANCE)
        distances = distances.index_put((ray_index, box_index), values)
        return distances.transpose(1, 2)

    def render(
        self,
        origins: Float[Tensor, "R 3"],
        directions: Float[Tensor, "R 3"],
        *,
        near: float,
        far: float,
        coarse_samples: int,
        fine_samples: int,
        std: float,
        temperature: float,
        use_residual: bool,
        eikonal: bool,
        cos_anneal_ratio: float = 1.0,
        soft: bool = True,
        residual_margin: float | None = None,
        perturb: bool = True,
        generator: torch.Generator | None = None,
        poses: RayBoxPoses | None = None,
        residual_cutoff: float | None = None,
    ) -> SceneRender:
        """Render soft instance labels along rays (NeuS with hierarchical sampling).

        1. ``coarse_samples`` stratified distances in ``[near, far]``; without gradients, the
           scene SDF there gives per-section alphas from the SDF at both ends, hence weights.
        2. ``fine_samples`` more distances by inverse-CDF sampling of those weights.
        3. On the sorted union of both, with gradients: the SDF and its gradient at every section
           midpoint; the section-end SDF estimates with the cos-anneal trick
           (``cos_anneal_ratio``); NeuS alpha with ``Phi = sigmoid(f / std)``; weights
           ``T alpha``; labels ``sum w s(p)`` with ``s = softmin(f / temperature)``.

        Args:
            origins: ray origins, target aligned frame, metres.
            directions: unit ray directions, same frame.
            near, far: ray distance range, metres.
            std: NeuS standard deviation ``s``, metres.
            temperature: soft-union temperature ``T``, metres.
            use_residual: add the residual distance field to the cuboid SDFs.
            eikonal: compute the eikonal term (else it is 0).
            cos_anneal_ratio: NeuS's ratio, 0 -> 1 over the optimisation in the released code.
            soft: soft union (released code) or exact min (paper) for the scene SDF.
            residual_margin: evaluate the residual only within this cuboid distance (metres);
                None = everywhere (exact, slow). See :meth:`instance_sdf`.
            perturb: jitter the coarse samples.
            generator: random source of the jitter and of the fine samples.
            poses: where each ray sees each box (moving boxes); None = the scene's boxes.
            residual_cutoff: skip an instance's residual where its soft-union weight is below
                ``exp(-residual_cutoff)`` of the nearest box's (:func:`residual_reach`);
                None = everywhere (exact, the released code).
        """
        distances = self.sample_distances(
            origins, directions, near=near, far=far, coarse_samples=coarse_samples,
            fine_samples=fine_samples, std=std, temperature=temperature, soft=soft,
            use_residual=use_residual, residual_margin=residual_margin, perturb=perturb,
            generator=generator, poses=poses, residual_cutoff=residual_cutoff,
        )
        return self.render_sections(
            origins, directions, distances,
            std=std, temperature=temperature, use_residual=use_residual, eikonal=eikonal,
            cos_anneal_ratio=cos_anneal_ratio, soft=soft, residual_margin=residual_margin,
            poses=poses, residual_cutoff=residual_cutoff,
        )

    def sample_distances(
        self,
        origins: Float[Tensor, "R 3"],
        directions: Float[Tensor, "R 3"],
        *,
        near: float,
        far: float,
        coarse_samples: int,
        fine_samples: int,
        std: float,
        temperature: float,
        soft: bool,
        use_residual: bool,
        residual_margin: float | None = None,
        perturb: bool = True,
        generator: torch.Generator | None = None,
        poses: RayBoxPoses | None = None,
        residual_cutoff: float | None = None,
        ray_chunk: int | None = None,
        chunk_threads: int = 1,
    ) -> Float[Tensor, "R S"]:
        """Steps 1 and 2 of :meth:`render` (no gradients): the sorted coarse + fine sample
        distances (metres) of every ray, ``S = coarse_samples + fine_samples``.

        ``ray_chunk``: evaluate the coarse SDF that many rays at a time (same values; smaller
        tensors), ``chunk_threads`` chunks at once (:mod:`vsrd.autolabel.chunk_threads`; the
        same values again). The random draws are made for all rays at once, so the distances do
        not depend on either.
        """
        if coarse_samples < 2:
            raise ValueError(f"need at least 2 coarse samples per ray, got {coarse_samples}")
        coarse = rendering.stratified_samples(
            origins.shape[0], coarse_samples, near, far,
            perturb=perturb, generator=generator, dtype=origins.dtype, device=origins.device,
        )
        return self.coarse_to_fine(
            origins, directions, coarse, fine_samples, std=std, temperature=temperature,
            soft=soft, use_residual=use_residual, residual_margin=residual_margin,
            perturb=perturb, generator=generator, poses=poses, residual_cutoff=residual_cutoff,
            ray_chunk=ray_chunk, chunk_threads=chunk_threads,
        )

    def render_in_boxes(
        self,
        origins: Float[Tensor, "R 3"],
        directions: Float[Tensor, "R 3"],
        *,
        margin: float,
        coarse_samples: int,
        fine_samples: int,
        std: float,
        temperature: float,
        use_residual: bool,
        eikonal: bool,
        near: float = 0.0,
        far: float = 100.0,
        cos_anneal_ratio: float = 1.0,
        soft: bool = True,
        residual_margin: float | None = None,
        reachable_only: bool = True,
        perturb: bool = True,
        generator: torch.Generator | None = None,
        poses: RayBoxPoses | None = None,
        residual_cutoff: float | None = None,
    ) -> SceneRender:
        """Like :meth:`render`, but samples each ray only where it passes within ``margin``
        metres of a box (the fast preset's renderer).

        1. Analytic slab intervals of every ray with every box grown by ``margin``
           (:func:`~vsrd.autolabel.intervals.ray_box_intervals`), merged per ray into
           ``[t_in, t_out]`` (clamped to ``[near, far]``); rays that meet no grown box render 0
           (there ``f >= margin`` everywhere, so NeuS's alpha is small) and carry no gradient.
        2. On the rays that meet one: ``coarse_samples`` stratified in ``[t_in, t_out]``, then
           ``fine_samples`` by inverse CDF, then :meth:`render_sections`.

        What is dropped: the NeuS density outside the grown boxes, where ``f >= margin``. A
        margin of about ``3 std`` keeps the labels within a few hundredths of a finely sampled
        render (bench/autolabel_render.md); restoring the light absorbed before ``t_in`` by
        NeuS's telescoping transmittance was measured and made it worse (that light also adds
        to the labels), so it is not done.

        With ``reachable_only`` (and no residual), a ray's points are compared only with the
        boxes whose grown slab it crosses (:meth:`reachable_instance_sdf`): the others are at
        least ``margin`` away, and their softmin weight is dropped.

        Args:
            margin: metres each box is grown by before the slab test.
            reachable_only: evaluate each ray's SDF only for the boxes it reaches.
            poses: where each ray sees each box (moving boxes; slab test included).
            Others (``residual_cutoff`` too) as in :meth:`render`.
        """
        if coarse_samples < 2:
            raise ValueError(f"need at least 2 coarse samples per ray, got {coarse_samples}")
        with torch.no_grad():
            centre = self.boxes.decode_centre() if poses is None else poses.centre
            half_size = self.boxes.decode_half_size()
            cos_sin = self.boxes.decode_cos_sin() if poses is None else poses.cos_sin
            yaw = torch.atan2(cos_sin[..., 1], cos_sin[..., 0])
            intervals = ray_box_intervals(
                origins, directions, centre, half_size, yaw, margin=margin, near=near, far=far
            )
            start, stop, hit = merged_interval(intervals)
        rendered = origins.new_zeros(origins.shape[0], self.boxes.num_boxes)
        opacity = origins.new_zeros(origins.shape[0])
        eikonal_term = origins.new_zeros(())
        if not bool(hit.any()):
            return SceneRender(labels=rendered, opacity=opacity, eikonal=eikonal_term)
        hit_origins, hit_directions = origins[hit], directions[hit]
        hit_poses = None if poses is None else poses.rows(hit)
        start, stop = start[hit], stop[hit]
        reach = intervals.hit[hit] if reachable_only and not use_residual else None
        coarse = rendering.stratified_samples_between(
            start, stop, coarse_samples, perturb=perturb, generator=generator
        )
        # Section ends: the interval's own end points bound the first and last sections.
        coarse = torch.cat([start[:, None], coarse, stop[:, None]], dim=-1)
        distances = self.coarse_to_fine(
            hit_origins, hit_directions, coarse, fine_samples, std=std, temperature=temperature,
            soft=soft, use_residual=use_residual, residual_margin=residual_margin,
            perturb=perturb, generator=generator, reach=reach, poses=hit_poses,
            residual_cutoff=residual_cutoff,
        )
        inner = self.render_sections(
            hit_origins, hit_directions, distances,
            std=std, temperature=temperature, use_residual=use_residual, eikonal=eikonal,
            cos_anneal_ratio=cos_anneal_ratio, soft=soft, residual_margin=residual_margin,
            reach=reach, poses=hit_poses, residual_cutoff=residual_cutoff,
        )
        rows = hit.nonzero(as_tuple=True)[0]
        rendered = rendered.index_put((rows,), inner.labels)
        opacity = opacity.index_put((rows,), inner.opacity)
        return SceneRender(labels=rendered, opacity=opacity, eikonal=inner.eikonal)

    def coarse_to_fine(
        self,
        origins: Float[Tensor, "R 3"],
        directions: Float[Tensor, "R 3"],
        coarse: Float[Tensor, "R C"],
        fine_samples: int,
        *,
        std: float,
        temperature: float,
        soft: bool,
        use_residual: bool,
        residual_margin: float | None,
        perturb: bool,
        generator: torch.Generator | None,
        reach: Bool[Tensor, "R N"] | None = None,
        poses: RayBoxPoses | None = None,
        residual_cutoff: float | None = None,
        ray_chunk: int | None = None,
        chunk_threads: int = 1,
    ) -> Float[Tensor, "R S"]:
        """The hierarchical sampling pass of both renderers, without gradients: the scene SDF at
        the sorted ``coarse`` distances gives NeuS weights, ``fine_samples`` more distances are
        drawn from them by inverse CDF; returns the sorted union (``S = C + fine_samples``,
        metres). ``reach`` as in :meth:`render_sections`; ``ray_chunk`` and ``chunk_threads`` as
        in :meth:`sample_distances`."""
        union = soft_union if soft else hard_union
        reach_m = self.residual_reach(residual_cutoff, temperature) if use_residual else None

        def coarse_sdf(rows: slice) -> Tensor:
            """The scene SDF at the coarse distances of the chunk's rays."""
            with torch.no_grad():  # grad mode is per thread
                points = (origins[rows, None, :]
                          + coarse[rows, :, None] * directions[rows, None, :])
                chunk_poses = None if poses is None else poses.rows(rows)
                if reach is None:
                    instance_sdf = self.instance_sdf(points, use_residual, residual_margin,
                                                     poses=chunk_poses, residual_reach=reach_m)
                else:
                    instance_sdf = self.reachable_instance_sdf(points, reach[rows], chunk_poses)
                return union(instance_sdf, temperature)[0]

        sdf_chunks = list(map_in_threads(coarse_sdf, ray_chunks(origins.shape[0], ray_chunk),
                                         chunk_threads))
        with torch.no_grad():
            sdf = torch.cat(sdf_chunks)
            alpha = rendering.neus_alpha(sdf[:, :-1], sdf[:, 1:], std)
            weights = rendering.weights_from_alpha(alpha)
            fine = rendering.sample_pdf(
                coarse, weights, fine_samples, deterministic=not perturb, generator=generator
            )
            return torch.cat([coarse, fine], dim=-1).sort(dim=-1).values

    def render_sections(
        self,
        origins: Float[Tensor, "R 3"],
        directions: Float[Tensor, "R 3"],
        distances: Float[Tensor, "R S"],
        *,
        std: float,
        temperature: float,
        use_residual: bool,
        eikonal: bool,
        cos_anneal_ratio: float = 1.0,
        soft: bool = True,
        residual_margin: float | None = None,
        reach: Bool[Tensor, "R N"] | None = None,
        poses: RayBoxPoses | None = None,
        residual_cutoff: float | None = None,
    ) -> SceneRender:
        """The differentiable part of :meth:`render`: render at given sorted sample distances
        (metres, no gradient through them), one section between each consecutive pair.

        The SDF is evaluated at section midpoints; its gradient there (autograd, with a graph
        when gradients are enabled) gives the normal whose cosine with the ray enters the
        cos-anneal trick, and the eikonal term. ``reach`` (no residual): evaluate each ray only
        against the boxes it can reach (:meth:`reachable_instance_sdf`); ``poses``: per-ray box
        poses (moving boxes).
        """
        union = soft_union if soft else hard_union
        distances = distances.detach()
        deltas = distances[:, 1:] - distances[:, :-1]
        midpoints = (distances[:, 1:] + distances[:, :-1]) / 2
        building_graph = torch.is_grad_enabled()
        reach_m = self.residual_reach(residual_cutoff, temperature) if use_residual else None
        with torch.enable_grad():
            points = origins[:, None, :] + midpoints[..., None] * directions[:, None, :]
            if not points.requires_grad:  # rays with a graph (pose corrections) keep it
                points = points.detach().requires_grad_(True)
            if reach is None or use_residual:
                instance_sdf = self.instance_sdf(points, use_residual, residual_margin, poses=poses,
                                                 residual_reach=reach_m)
            else:
                instance_sdf = self.reachable_instance_sdf(points, reach, poses)
            scene_sdf, labels = union(instance_sdf, temperature)
            (gradient,) = torch.autograd.grad(
                scene_sdf.sum(), points, create_graph=building_graph
            )
        # Cosine with the unit normal (as the released code; NeuS itself uses the raw gradient,
        # which differs where the soft union or the residual make |grad f| != 1).
        normals = nn.functional.normalize(gradient, dim=-1)
        cosine = (normals * directions[:, None, :]).sum(dim=-1)
        start_sdf, end_sdf = rendering.section_sdf_estimates(
            scene_sdf, cosine, deltas, cos_anneal_ratio
        )
        alpha = rendering.neus_alpha(start_sdf, end_sdf, std)
        weights = rendering.weights_from_alpha(alpha)
        rendered = rendering.composite(weights, labels)
        if eikonal:
            eikonal_term = ((gradient.norm(dim=-1) - 1.0) ** 2).mean()
        else:
            eikonal_term = torch.zeros((), dtype=origins.dtype, device=origins.device)
        return SceneRender(labels=rendered, opacity=weights.sum(dim=-1), eikonal=eikonal_term)


def ray_chunks(num_rays: int, chunk: int | None) -> list[slice]:
    """Consecutive slices of ``chunk`` rays covering ``num_rays`` (one slice when ``chunk`` is
    None or not smaller).

    Example:
        >>> ray_chunks(5, 2)
        [slice(0, 2, None), slice(2, 4, None), slice(4, 5, None)]
        >>> ray_chunks(5, None)
        [slice(0, 5, None)]
    """
    if chunk is not None and chunk < 1:
        raise ValueError(f"ray_chunk must be a positive number of rays, got {chunk}")
    step = max(1, num_rays if chunk is None else min(chunk, num_rays))
    return [slice(start, min(start + step, num_rays)) for start in range(0, max(num_rays, 1), step)]


def _local_per_ray(points: Float[Tensor, "R S 3"], poses: RayBoxPoses) -> Float[Tensor, "N R S 3"]:
    """Ray ``r``'s points in every box's local frame at that ray's time:
    ``R_y(yaw_rn)^T (p - c_rn)``."""
    offset = points[:, :, None, :] - poses.centre[:, None, :, :]
    cos, sin = poses.cos_sin[:, None, :, 0], poses.cos_sin[:, None, :, 1]
    return to_box_local(offset, cos, sin).permute(2, 0, 1, 3)

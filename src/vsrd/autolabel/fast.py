"""The fast auto-labeling loop: the paper's losses on a much cheaper optimisation.

Same objective as :func:`vsrd.autolabel.optimize.optimise_target` (multi-view projection loss,
silhouette BCE of mask-guided rays, optional residual field + eikonal after a warm-up, Adam with
three groups and exponential decay, cosine-annealed NeuS std and union temperature). What
changes, each measured in ``bench/autolabel_speed.md``:

- every box starts from its own mask (:mod:`vsrd.autolabel.initialisation`: ground plane / box
  height pinhole estimate, then a short projection-only refinement, optionally over several
  yaws), not all at one point 50 m ahead;
- rays are sampled only inside the boxes grown by a margin of a few NeuS std
  (:meth:`SilhouetteScene.render_in_boxes`), not over 0-100 m, and each ray's soft union runs
  over the boxes it reaches only;
- a shorter schedule, fewer rays and samples per step;
- the Hungarian matching is recomputed every ``rematch_every`` steps (boxes start matched to
  their own instance);
- the loop stops once at most ``stop_moving_fraction`` of the boxes moved more than
  ``stop_translation`` / ``stop_rotation`` over the last ``stop_window`` steps (after
  ``min_steps``).

Reads only the :class:`~vsrd.autolabel.optimize.TargetViews` (masks, poses, intrinsics), never
3D ground truth. Frame: the target's gravity-aligned frame; metres, radians, pixels.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable

import torch

from vsrd.autolabel.config import AutolabelConfig, FastConfig
from vsrd.autolabel.fields import BoxParameters, ResidualDistanceField
from vsrd.autolabel.initialisation import boxes_from_mask_boxes, refine_by_projection
from vsrd.autolabel.losses import projection_loss, silhouette_loss
from vsrd.autolabel.optimize import (
    OptimisedBoxes,
    TargetViews,
    build_optimizer,
    cosine_anneal,
    finite_gradients,
    match_instances,
    ray_sampler,
    scene_state_on_cpu,
)
from vsrd.autolabel.rays import rays_in_frame
from vsrd.autolabel.scene import SilhouetteScene
from vsrd.geometry import project_boxes

log = logging.getLogger(__name__)


def initial_boxes(
    views: TargetViews, config: AutolabelConfig, fast: FastConfig
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """``(centre, size, yaw)`` of one box per target instance (column order of ``views``),
    gravity-aligned frame: the single-view estimate, then the projection-only refinement."""
    init = fast.initialisation
    start = boxes_from_mask_boxes(
        views.mask_boxes[0].double(), views.intrinsics.double(), views.aligned_to_camera.double(),
        views.image_size, init,
    )
    start = tuple(value.to(views.mask_boxes.dtype).to(views.mask_boxes.device) for value in start)
    if init.yaw_hypotheses < 1 or init.search_steps < 1:
        return start
    return refine_by_projection(
        *start, views.mask_boxes, views.mask_visible, views.aligned_to_view, views.intrinsics,
        views.image_size, config.boxes.location_range, config.boxes.half_size_range,
        config=init, near=config.optim.projection_near, huber_weight=config.losses.huber_weight,
        diou_weight=config.losses.diou_weight,
    )


def build_initialised_scene(
    centre: torch.Tensor, size: torch.Tensor, yaw: torch.Tensor, config: AutolabelConfig
) -> SilhouetteScene:
    """Boxes at the given start (and the residual field when enabled), on the CPU."""
    boxes = BoxParameters(
        centre.shape[0], config.boxes.location_range, config.boxes.half_size_range,
        centre.detach().float().cpu(), size.detach().float().cpu(), yaw.detach().float().cpu(),
    )
    residual = None
    if config.losses.use_residual and config.losses.use_silhouette:
        r = config.residual
        residual = ResidualDistanceField(
            centre.shape[0], embedding_dim=r.embedding_dim, hidden_dim=r.hidden_dim,
            hidden_layers=r.hidden_layers, field_hidden_dim=r.field_hidden_dim,
            field_hidden_layers=r.field_hidden_layers, octaves=r.octaves,
            distance_scale=r.distance_scale, output_offset=r.output_offset,
            distinct_embeddings=r.distinct_embeddings,
        )
    return SilhouetteScene(boxes, residual)


def moving_fraction(
    before: tuple[torch.Tensor, torch.Tensor],
    after: tuple[torch.Tensor, torch.Tensor],
    translation: float,
    rotation: float,
) -> float:
    """Fraction of the boxes whose centre moved more than ``translation`` metres or whose yaw
    turned more than ``rotation`` radians (wrapped) between two ``(centre, yaw)`` snapshots.

    Example:
        >>> moving_fraction((torch.zeros(2, 3), torch.zeros(2)),
        ...                 (torch.tensor([[0.0, 0.0, 0.5], [0.0, 0.0, 0.0]]), torch.zeros(2)),
        ...                 0.1, 0.1)
        0.5
    """
    moved = (after[0] - before[0]).norm(dim=-1) > translation
    turn = torch.remainder(after[1] - before[1] + torch.pi, 2 * torch.pi) - torch.pi
    moving = moved | (turn.abs() > rotation)
    return float(moving.double().mean()) if moving.numel() else 0.0


def optimise_target_fast(
    views: TargetViews,
    config: AutolabelConfig,
    device: torch.device | str = "cpu",
    on_log: Callable[[dict[str, float]], None] | None = None,
) -> OptimisedBoxes:
    """Fit one box per target instance to the views' masks, fast (see the module docstring).
    Same arguments and result as :func:`~vsrd.autolabel.optimize.optimise_target`;
    ``seconds`` includes the initialisation.

    Args:
        views: from :func:`~vsrd.autolabel.optimize.load_views`, target first; needs
            ``instance_sdfs`` when the silhouette loss is on.
        config: the losses, schedule and sampling sizes; ``config.fast`` (default
            :class:`~vsrd.autolabel.config.FastConfig` if None) the initialisation, sample
            bounds, matching and stopping.
        on_log: called with each loss-history record.
    """
    if config.losses.use_silhouette and views.instance_sdfs is None:
        raise ValueError("the silhouette loss needs views loaded with with_sdfs=True")
    fast = config.fast if config.fast is not None else FastConfig()
    started = time.perf_counter()
    optim, render, losses = config.optim, config.render, config.losses
    num_boxes = len(views.instance_ids)
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(optim.seed)
        # The initialisation is a few small CPU problems; the loop runs on ``device``.
        centre, size, yaw = initial_boxes(views.to("cpu"), config, fast)
        scene = build_initialised_scene(centre, size, yaw, config).to(device)
    views = views.to(device)
    optimizer, scheduler = build_optimizer(scene, config)
    generator = torch.Generator(device=device).manual_seed(optim.seed)
    sampler = ray_sampler(views, config)
    view_to_aligned = torch.linalg.inv(views.aligned_to_view)
    history: list[dict[str, float]] = []
    instance_of_box = torch.arange(num_boxes, device=device)
    snapshots: list[tuple[int, tuple[torch.Tensor, torch.Tensor]]] = []
    nonfinite_steps, step = 0, -1
    for step in range(optim.steps):
        progress = step / max(optim.steps - 1, 1)
        std = cosine_anneal(render.std_start, render.std_end, progress)
        centre, size, yaw = scene.boxes.decode()
        projected, _ = project_boxes(
            centre, size, yaw, views.aligned_to_view, views.intrinsics, views.image_size,
            optim.projection_near,
        )
        if step % fast.rematch_every == 0:
            instance_of_box = match_instances(projected[0], views.mask_boxes[0])
        projection = projection_loss(
            projected, views.mask_boxes[:, instance_of_box], views.mask_visible[:, instance_of_box],
            huber_weight=losses.huber_weight, diou_weight=losses.diou_weight,
        )
        total = losses.projection_weight * projection
        silhouette = eikonal = torch.zeros((), device=device)
        if sampler is not None:
            residual_on = losses.use_residual and step >= optim.warmup_steps
            batch = sampler.sample(config.rays.rays_per_step, generator)
            origins, directions = rays_in_frame(
                view_to_aligned, views.intrinsics, batch.views, batch.pixels
            )
            rendered = scene.render_in_boxes(
                origins, directions, margin=max(fast.margin_min, fast.margin_std_factor * std),
                near=render.near, far=render.far,
                coarse_samples=render.coarse_samples, fine_samples=render.fine_samples,
                std=std,
                temperature=cosine_anneal(render.temperature_start, render.temperature_end,
                                          progress),
                use_residual=residual_on, eikonal=residual_on,
                cos_anneal_ratio=progress if render.cos_anneal else 1.0,
                soft=render.soft_union, residual_margin=std * fast.margin_std_factor,
                reachable_only=fast.reachable_only, perturb=render.perturb, generator=generator,
            )
            silhouette = silhouette_loss(rendered.labels, batch.targets[:, instance_of_box])
            total = total + losses.silhouette_weight * silhouette
            if residual_on:
                eikonal = rendered.eikonal
                total = total + losses.eikonal_weight * eikonal
        optimizer.zero_grad(set_to_none=True)
        total.backward()
        if finite_gradients(scene):
            optimizer.step()
        else:
            nonfinite_steps += 1
        scheduler.step()
        last = step == optim.steps - 1
        stopping = False
        if step % fast.stop_window == 0:
            with torch.no_grad():
                snapshot = (scene.boxes.decode_centre().clone(), scene.boxes.decode()[2].clone())
            if snapshots and step >= fast.min_steps:
                still_moving = moving_fraction(
                    snapshots[-1][1], snapshot, fast.stop_translation, fast.stop_rotation
                )
                stopping = still_moving <= fast.stop_moving_fraction
            snapshots.append((step, snapshot))
        if step % optim.log_every == 0 or last or stopping:
            record = {
                "step": step, "total": float(total.detach()),
                "projection": float(projection.detach()),
                "silhouette": float(silhouette.detach()), "eikonal": float(eikonal.detach()),
            }
            history.append(record)
            if on_log is not None:
                on_log(record)
        if stopping:
            break
    if nonfinite_steps:
        log.warning("%d of %d steps had non-finite gradients and were skipped",
                    nonfinite_steps, step + 1)
    with torch.no_grad():
        centre, size, yaw = scene.boxes.decode()
        projected, _ = project_boxes(
            centre, size, yaw, views.aligned_to_view, views.intrinsics, views.image_size,
            optim.projection_near,
        )
        instance_of_box = match_instances(projected[0], views.mask_boxes[0])
    ids = tuple(views.instance_ids[int(i)] for i in instance_of_box.cpu())
    result = OptimisedBoxes(
        instance_ids=ids,
        centre=centre.cpu().double().numpy(),
        size=size.cpu().double().numpy(),
        yaw=yaw.cpu().double().numpy(),
        loss_history=history,
        steps=step + 1,
        seconds=time.perf_counter() - started,
    )
    result.nonfinite_steps = nonfinite_steps
    result.scene_state = scene_state_on_cpu(scene)
    return result


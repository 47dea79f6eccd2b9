"""The one optimisation loop of a target's boxes (paper Sec. 3.1), for every preset.

:func:`optimise_target` runs Adam on the boxes (and, after the warm-up, the residual distance
field) against the multi-view projection loss and the silhouette loss. Its parts (where boxes
start, how boxes appear in each view, which renderer, how often the matching is redone, when to
stop) are named components picked by the configuration (:mod:`vsrd.autolabel.components`);
``paper``, ``fast`` and ``quick`` are presets of this one loop. The loss terms are assembled in
one place, :func:`loss_terms` and :func:`total_loss`.

Reads only the :class:`~vsrd.autolabel.views.TargetViews` (masks, poses, intrinsics), never 3D
ground truth. Frame: the target's gravity-aligned frame; metres, radians, pixels.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import torch
from jaxtyping import Float, Int
from torch import Tensor

from vsrd.autolabel.chunk_threads import add_gradients, chunk_workers, map_in_threads
from vsrd.autolabel.components import (
    INITIALISERS,
    MOTION_MODELS,
    MOTION_STARTS,
    RENDERERS,
    STOPPING_RULES,
    BoxStart,
    LoopComponents,
    StepSchedule,
    ViewBoxes,
    components_for,
    dense_distances,
    dense_sections,
    fast_settings,
    project_view_boxes,
    ray_poses,
    start_search_losses,
)
from vsrd.autolabel.config import AutolabelConfig
from vsrd.autolabel.fields import BoxParameters, ResidualDistanceField
from vsrd.autolabel.initialisation import fit_yaw_hypotheses
from vsrd.autolabel.losses import (
    projection_loss,
    silhouette_loss,
    silhouette_loss_part,
    size_prior_penalty,
)
from vsrd.autolabel.matching import match_instances
from vsrd.autolabel.motion import MotionParameters, final_motion
from vsrd.autolabel.pose_correction import pose_corrections, rigid_inverse
from vsrd.autolabel.rays import RayBatch, RaySampler, rays_in_frame
from vsrd.autolabel.robust import (
    bounded_mask_boxes,
    interpolated_mask_boxes,
    merged_mask_targets,
    project_mask_boxes,
    robust_projection_loss,
    silhouette_ray_weights,
    near_yaw_choice,
    track_outlier_views,
    weighted_silhouette_loss,
)
from vsrd.autolabel.scene import RayBoxPoses, SceneRender, SilhouetteScene, ray_chunks
from vsrd.autolabel.views import TargetViews

log = logging.getLogger(__name__)


@dataclass
class OptimisedBoxes:
    """Result of one target's optimisation, boxes in the target's aligned frame.

    Attributes:
        instance_ids: the instance each box is matched to by the matching after the last update
            (both presets), per box.
        centre: (N, 3) metres; size: (N, 3) (l, h, w) metres; yaw: (N,) radians.
        loss_history: ``{"step", "total", "projection", "silhouette", "eikonal"}`` every
            ``log_every`` steps, at the last step and at the step the loop stopped.
        steps: steps run; seconds: wall time of the initialisation and the loop.
        nonfinite_steps: steps whose gradients held NaN or inf; their update was skipped (the
            parameters stay finite), as mixed-precision loss scalers do.
        scene_state: the optimised scene's ``state_dict`` on the CPU (boxes and residual
            field), saved beside the target record for reports.
        moving, speed, yaw_rate: with a motion model, per box whether it moves, its speed
            along its heading (m/s, >= 0; ``yaw`` then faces the direction of travel) and yaw
            rate (rad/s); a moving box's ``centre`` rests on the ground. None: static world.
        view_times: the optimisation views' times relative to the target (s), for tracks.
        unknown_views: per instance id, the source frames whose mask was set aside as a track
            outlier (``RobustConfig.track_outlier_growth``); None when none was.
        pose_corrections: per source frame, its optimised pose correction
            (:meth:`~vsrd.autolabel.pose_correction.PoseCorrections.record`); None when off.
    """

    instance_ids: tuple[int, ...]
    centre: np.ndarray
    size: np.ndarray
    yaw: np.ndarray
    loss_history: list[dict[str, float]] = field(default_factory=list)
    steps: int = 0
    seconds: float = 0.0
    nonfinite_steps: int = 0
    scene_state: dict[str, Tensor] | None = None
    moving: np.ndarray | None = None
    speed: np.ndarray | None = None
    yaw_rate: np.ndarray | None = None
    view_times: np.ndarray | None = None
    unknown_views: dict[int, list[int]] | None = None
    pose_corrections: dict[str, dict[str, list[float]]] | None = None


def cosine_anneal(start: float, end: float, progress: float) -> float:
    """``end + (start - end) (1 + cos(pi t)) / 2`` for progress ``t`` in [0, 1]."""
    return end + (start - end) * 0.5 * (1.0 + math.cos(math.pi * min(max(progress, 0.0), 1.0)))


def step_schedule(step: int, config: AutolabelConfig) -> StepSchedule:
    """NeuS std and union temperature cosine-annealed over the steps, the cos-anneal ratio
    rising linearly, the residual field on after the warm-up."""
    optim, render = config.optim, config.render
    progress = step / max(optim.steps - 1, 1)
    return StepSchedule(
        step=step, progress=progress,
        std=cosine_anneal(render.std_start, render.std_end, progress),
        temperature=cosine_anneal(render.temperature_start, render.temperature_end, progress),
        cos_anneal_ratio=progress if render.cos_anneal else 1.0,
        residual_on=config.losses.use_residual and step >= optim.warmup_steps,
    )


def build_scene(
    start: BoxStart, config: AutolabelConfig, motion: MotionParameters | None = None
) -> SilhouetteScene:
    """Boxes at ``start`` (and the residual field when enabled, and the motion), on the CPU."""
    centre, size, yaw = (value.detach().float().cpu() for value in start)
    boxes = BoxParameters(centre.shape[0], config.boxes.location_range,
                          config.boxes.half_size_range, centre, size, yaw)
    residual = None
    if config.losses.use_residual and config.losses.use_silhouette:
        r = config.residual
        residual = ResidualDistanceField(
            centre.shape[0], embedding_dim=r.embedding_dim, hidden_dim=r.hidden_dim,
            hidden_layers=r.hidden_layers, field_hidden_dim=r.field_hidden_dim,
            field_hidden_layers=r.field_hidden_layers, octaves=r.octaves,
            distance_scale=r.distance_scale, output_offset=r.output_offset,
            distinct_embeddings=r.distinct_embeddings,
            compiled=config.render.compiled_residual,
        )
    return SilhouetteScene(boxes, residual, motion)


def build_optimizer(
    scene: SilhouetteScene, config: AutolabelConfig
) -> tuple[torch.optim.Adam, torch.optim.lr_scheduler.ExponentialLR]:
    """Adam with three groups (boxes, embeddings, hypernetwork), each decaying exponentially to
    ``final_lr_factor`` of its rate over the steps."""
    optim = config.optim
    box_parameters = list(scene.boxes.parameters())
    if scene.motion is not None:
        box_parameters += list(scene.motion.parameters())
    groups = [{"params": box_parameters, "lr": optim.box_lr}]
    if scene.residual is not None:
        groups.append({"params": [scene.residual.embeddings], "lr": optim.embedding_lr})
        groups.append({"params": list(scene.residual.hypernetwork.parameters()),
                       "lr": optim.hypernetwork_lr})
    corrections = getattr(scene, "pose_corrections", None)
    if corrections is not None:  # RobustConfig.pose_correction
        groups.append({"params": list(corrections.parameters()),
                       "lr": config.robust.pose_correction_lr})
    optimizer = torch.optim.Adam(groups)
    gamma = optim.final_lr_factor ** (1.0 / max(optim.steps, 1))
    return optimizer, torch.optim.lr_scheduler.ExponentialLR(optimizer, gamma=gamma)


def ray_sampler(views: TargetViews, config: AutolabelConfig) -> RaySampler | None:
    """The mask-guided ray sampler of a target's views, or None without the silhouette loss."""
    if not config.losses.use_silhouette:
        return None
    return RaySampler(
        views.instance_sdfs, config.rays.soft_mask_temperature,
        hard_targets=config.rays.silhouette_targets == "hard",
    )


def finite_gradients(module: torch.nn.Module) -> bool:
    """Whether every gradient of the module's parameters is finite."""
    return all(
        bool(torch.isfinite(p.grad).all()) for p in module.parameters() if p.grad is not None
    )


def scene_state_on_cpu(scene: SilhouetteScene) -> dict[str, Tensor]:
    """Detached CPU copy of a scene's ``state_dict``."""
    return {name: value.detach().cpu().clone() for name, value in scene.state_dict().items()}


def project_for_masks(
    boxes: ViewBoxes, views: TargetViews, config: AutolabelConfig,
    moving: Tensor | None = None,
) -> tuple[Float[Tensor, "V N 4"], Tensor]:
    """The 2D boxes the masks are compared with: the boxes' own (paper), or with
    ``config.robust.ground_clearance`` the mask-like box of body and wheel contacts
    (:func:`vsrd.autolabel.robust.project_mask_boxes`), or with
    ``config.motion.moving_ground_clearance`` that box for the ``moving`` boxes (``(N,)`` bool,
    the decision's flags) and the boxes' own for the others."""
    near = config.optim.projection_near
    if config.robust.ground_clearance > 0:
        return project_mask_boxes(boxes.centre, boxes.size, boxes.yaw, views.aligned_to_view,
                                  views.intrinsics, views.image_size, near, config.robust)
    plain = project_view_boxes(boxes, views, near)
    clearance = 0.0 if config.motion is None else config.motion.moving_ground_clearance
    if clearance <= 0 or moving is None or not bool(moving.any()):
        return plain
    robust = dataclasses.replace(config.robust, ground_clearance=clearance)
    # Only the moving boxes are projected with their wheel contacts (gathered, then scattered
    # into the plain boxes; each box's projection does not depend on the others).
    index = moving.nonzero()[:, 0]
    per_view = boxes.centre.dim() == 3
    centre = boxes.centre[:, index] if per_view else boxes.centre[index]
    yaw = boxes.yaw[:, index] if per_view else boxes.yaw[index]
    wheels = project_mask_boxes(centre, boxes.size[index], yaw, views.aligned_to_view,
                                views.intrinsics, views.image_size, near, robust)
    return plain[0].index_copy(1, index, wheels[0]), plain[1].index_copy(1, index, wheels[1])


def compared_mask_boxes(
    projected: Float[Tensor, "V N 4"], views: TargetViews, instance_of_box: Int[Tensor, " N"]
) -> Float[Tensor, "V N 4"]:
    """The matched instances' mask boxes as the projection loss compares them: with
    ``views.mask_edge_cuts`` (``RobustConfig.cut_edge_px``) a cut edge is a bound
    (:func:`~vsrd.autolabel.robust.bounded_mask_boxes`), else the mask boxes themselves."""
    cuts = None if views.mask_edge_cuts is None else views.mask_edge_cuts[:, instance_of_box]
    return bounded_mask_boxes(projected, views.mask_boxes[:, instance_of_box], cuts)


def silhouette_targets(
    projected: Float[Tensor, "V N 4"],
    views: TargetViews,
    instance_of_box: Int[Tensor, " N"],
    batch: RayBatch,
    config: AutolabelConfig,
) -> tuple[Float[Tensor, "R N"], Float[Tensor, "R N"] | None]:
    """The matched instances' soft target masks at the batch's rays, and the rays' weights of
    ``config.robust`` (:func:`~vsrd.autolabel.robust.silhouette_ray_weights`; None: unweighted)."""
    losses = config.losses
    weights = silhouette_ray_weights(
        projected.detach(), compared_mask_boxes(projected, views, instance_of_box),
        views.mask_visible[:, instance_of_box], batch.views, views.image_size, config.robust,
        huber_weight=losses.huber_weight, diou_weight=losses.diou_weight,
        unknown=None if views.unknown is None else views.unknown[:, instance_of_box],
    )
    return batch.targets[:, instance_of_box], weights


def loss_terms(
    projected: Float[Tensor, "V N 4"],
    views: TargetViews,
    instance_of_box: Int[Tensor, " N"],
    rendered: SceneRender | None,
    batch: RayBatch | None,
    schedule: StepSchedule,
    config: AutolabelConfig,
    size: Float[Tensor, "N 3"] | None = None,
) -> dict[str, Float[Tensor, ""]]:
    """The loss terms of one step, unweighted: ``projection`` (all views where the matched
    instance is visible), ``silhouette`` (BCE of the rendered rays, when rendered),
    ``eikonal`` (when the residual field is on) and ``size_prior`` (the boxes' mean
    :func:`~vsrd.autolabel.losses.size_prior_penalty` of their sizes ``size`` (N, 3), metres,
    only when ``config.losses.size_prior_weight`` is on and ``size`` given). Other absent
    terms are 0.
    ``config.robust`` may weigh the views of the projection loss and the rays of the
    silhouette loss (:mod:`vsrd.autolabel.robust`)."""
    losses, robust = config.losses, config.robust
    zero = projected.new_zeros(())
    mask_boxes = compared_mask_boxes(projected, views, instance_of_box)
    has_mask = mask_visible = views.mask_visible[:, instance_of_box]
    if views.unknown is not None:  # track outliers: no projection term there
        mask_visible = mask_visible & ~views.unknown[:, instance_of_box]
    if robust.merge_overlap > 0:  # merged masks: inward bounds, absorbed cars inside them
        mask_boxes, mask_visible = merged_mask_targets(
            projected, views.mask_boxes[:, instance_of_box], mask_boxes, has_mask, mask_visible,
            robust)
    project_loss = projection_loss if robust.view_weighting == "none" else (
        lambda *args, **kwargs: robust_projection_loss(*args, config=robust, **kwargs))
    terms = {
        "projection": project_loss(
            projected, mask_boxes, mask_visible,
            huber_weight=losses.huber_weight, diou_weight=losses.diou_weight,
        ),
        "silhouette": zero,
        "eikonal": zero,
    }
    if losses.size_prior_weight > 0 and size is not None and len(size):
        terms["size_prior"] = size_prior_penalty(size, losses.size_prior,
                                                 losses.size_prior_sigma).mean()
    if rendered is not None:
        targets, weights = silhouette_targets(projected, views, instance_of_box, batch, config)
        terms["silhouette"] = (silhouette_loss(rendered.labels, targets) if weights is None
                               else weighted_silhouette_loss(rendered.labels, targets, weights))
        if schedule.residual_on:
            terms["eikonal"] = rendered.eikonal
    return terms


def total_loss(
    terms: dict[str, Tensor], config: AutolabelConfig, schedule: StepSchedule, rendered: bool
) -> Float[Tensor, ""]:
    """``lambda_proj L_proj + lambda_slh L_slh + lambda_reg L_eik`` (terms that ran only)
    ``+ size_prior_weight L_size`` (where on)."""
    losses = config.losses
    total = losses.projection_weight * terms["projection"]
    if "size_prior" in terms:
        total = total + losses.size_prior_weight * terms["size_prior"]
    if rendered:
        total = total + losses.silhouette_weight * terms["silhouette"]
        if schedule.residual_on:
            total = total + losses.eikonal_weight * terms["eikonal"]
    return total


def backward_rendered_in_chunks(
    scene: SilhouetteScene,
    origins: Float[Tensor, "R 3"],
    directions: Float[Tensor, "R 3"],
    poses: RayBoxPoses | None,
    batch: RayBatch,
    projected: Float[Tensor, "V N 4"],
    views: TargetViews,
    instance_of_box: Int[Tensor, " N"],
    schedule: StepSchedule,
    config: AutolabelConfig,
    generator: torch.Generator,
    chunks: list[slice],
) -> dict[str, Float[Tensor, ""]]:
    """The dense renderer's silhouette and eikonal terms, ``render.ray_chunk`` rays at a time.

    The sample distances of all rays are drawn first (the random draws of one pass); then each
    chunk is rendered and its share of ``lambda_slh L_slh + lambda_reg L_eik`` back-propagated
    at once, so the scene's gradients accumulate and only one chunk's graph is alive. Shares:
    the (weighted) BCE sum of the chunk over the total weight of all rays; the chunk's rays over
    all rays for the eikonal mean. Returns the terms' values (detached; those of
    :func:`loss_terms` on all rays up to round-off). Each chunk's gradients are computed on their
    own and added to the parameters' ``.grad`` in chunk order, as ``backward()`` chunk after chunk
    would; with ``render.chunk_threads`` above 1 (by default the process's intra-op threads) the
    chunks run on that many CPU threads at once (:mod:`vsrd.autolabel.chunk_threads`).
    """
    losses = config.losses
    distances = dense_distances(scene, origins, directions, schedule, config, generator, poses)
    targets, weights = silhouette_targets(projected, views, instance_of_box, batch, config)
    if weights is None:
        weights = torch.ones_like(targets)
    total_weight = weights.sum().clamp(min=1e-9)

    def chunk_terms(rows: slice) -> tuple[Tensor, Tensor, Tensor]:
        """The chunk's share of the weighted loss, and of the silhouette and eikonal terms."""
        rendered = dense_sections(scene, origins[rows], directions[rows], distances[rows],
                                  schedule, config, None if poses is None else poses.rows(rows))
        chunk_silhouette = silhouette_loss_part(rendered.labels, targets[rows], weights[rows],
                                                total_weight)
        loss = losses.silhouette_weight * chunk_silhouette
        chunk_eikonal = projected.new_zeros(())
        if schedule.residual_on:
            chunk_eikonal = rendered.eikonal * ((rows.stop - rows.start) / origins.shape[0])
            loss = loss + losses.eikonal_weight * chunk_eikonal
        return loss, chunk_silhouette.detach(), chunk_eikonal.detach()

    parameters = [parameter for parameter in scene.parameters() if parameter.requires_grad]

    def render_chunk(rows: slice) -> tuple[tuple[Tensor | None, ...], Tensor, Tensor]:
        """One chunk's gradients of its share of the loss, and its terms. The projection loss
        and the motion poses share the boxes' graph: keep it."""
        loss, chunk_silhouette, chunk_eikonal = chunk_terms(rows)
        gradients = torch.autograd.grad(loss, parameters, retain_graph=True, allow_unused=True)
        return gradients, chunk_silhouette, chunk_eikonal

    workers = chunk_workers(config.render.chunk_threads, origins.device)
    silhouette = eikonal = projected.new_zeros(())
    for gradients, chunk_silhouette, chunk_eikonal in map_in_threads(render_chunk, chunks,
                                                                     workers):
        add_gradients(parameters, gradients)  # in chunk order, one chunk's at a time
        silhouette, eikonal = silhouette + chunk_silhouette, eikonal + chunk_eikonal
    return {"silhouette": silhouette, "eikonal": eikonal}


def optimise_target(
    views: TargetViews,
    config: AutolabelConfig,
    device: torch.device | str = "cpu",
    on_log: Callable[[dict[str, float]], None] | None = None,
    components: LoopComponents | None = None,
) -> OptimisedBoxes:
    """Fit one box per target instance to the views' masks.

    Per step: the boxes in every view (motion component); their projections; the Hungarian
    matching on ``-DIoU`` in the target view (view 0) every ``rematch_every`` steps (none with
    ``RobustConfig.hold_start_matching``: box ``n`` stays on column ``n``); with
    ``use_silhouette``, ``rays_per_step`` mask-guided rays rendered by the renderer component;
    the loss terms; an Adam update (skipped when a gradient is non-finite); the stopping rule.
    After the last update the matching is recomputed once more, so the returned instance ids
    belong to the returned boxes.

    Args:
        views: from :func:`~vsrd.autolabel.views.load_views` with the target first; needs
            ``instance_sdfs`` when the silhouette loss is on.
        components: the loop's parts; default :func:`components_for` of ``config``.
        on_log: called with each loss-history record (e.g. to update a progress bar).
    """
    if config.losses.use_silhouette and views.instance_sdfs is None:
        raise ValueError("the silhouette loss needs views loaded with with_sdfs=True")
    parts = components if components is not None else components_for(config)
    views = with_track_outliers(views, config)
    views, fixed = with_track_fill(views, config)
    if config.robust.hold_start_matching and parts.initialiser == "mask_start":
        fixed = torch.ones(len(views.instance_ids), dtype=torch.bool)  # box n <-> column n
    boxes_per_view, render = MOTION_MODELS[parts.motion], RENDERERS[parts.renderer]
    should_stop = STOPPING_RULES[parts.stopping](config)
    optim = config.optim
    started = time.perf_counter()
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(optim.seed)
        # The initialisation is a few small CPU problems; the loop runs on ``device``.
        cpu_views = views.to("cpu")
        start = INITIALISERS[parts.initialiser](cpu_views, config)
        if parts.initialiser == "mask_start":
            start = with_near_yaw_hypotheses(start, cpu_views, config)
        start, motion = MOTION_STARTS[parts.motion](start, cpu_views, config, parts.initialiser)
        scene = build_scene(start, config, motion).to(device)
    corrections = pose_corrections(views, config.robust)
    if corrections is not None:  # part of the scene: its parameters, gradients and state
        scene.pose_corrections = corrections.to(device)
    views = views.to(device)
    optimizer, scheduler = build_optimizer(scene, config)
    generator = torch.Generator(device=device).manual_seed(optim.seed)
    sampler = ray_sampler(views, config)
    view_to_aligned = torch.linalg.inv(views.aligned_to_view)
    history: list[dict[str, float]] = []
    instance_of_box = torch.arange(len(views.instance_ids), device=device)
    nonfinite_steps, step = 0, -1
    moving_flags = None if scene.motion is None else scene.motion.moving
    for step in range(optim.steps):
        schedule = step_schedule(step, config)
        step_views = views if corrections is None else corrections.corrected(views)
        view_boxes = boxes_per_view(scene, step_views)
        projected, _ = project_for_masks(view_boxes, step_views, config, moving_flags)
        if step % parts.rematch_every == 0:
            instance_of_box = match_target_view(projected[0], views.mask_boxes[0], fixed)
        optimizer.zero_grad(set_to_none=True)
        rendered = batch = chunked = None
        if sampler is not None:
            batch = sampler.sample(config.rays.rays_per_step, generator)
            origins, directions = rays_in_frame(
                view_to_aligned if corrections is None
                else rigid_inverse(step_views.aligned_to_view),
                views.intrinsics, batch.views, batch.pixels
            )
            poses = ray_poses(view_boxes, batch.views)
            chunks = (ray_chunks(len(origins), config.render.ray_chunk)
                      if parts.renderer == "dense" else [slice(None)])
            if len(chunks) > 1:
                chunked = backward_rendered_in_chunks(
                    scene, origins, directions, poses, batch, projected, views,
                    instance_of_box, schedule, config, generator, chunks)
            else:
                rendered = render(scene, origins, directions, schedule, config, generator,
                                  poses=poses)
        terms = loss_terms(projected, views, instance_of_box, rendered, batch, schedule, config,
                           size=view_boxes.size)
        if chunked is not None:
            terms.update(chunked)
        # With chunks, the rendered terms are constants here (already back-propagated).
        total = total_loss(terms, config, schedule, sampler is not None)
        if corrections is not None:
            terms["pose_penalty"] = corrections.penalty()
            total = total + config.robust.pose_correction_weight * terms["pose_penalty"]
        total.backward()
        if finite_gradients(scene):
            optimizer.step()
        else:
            nonfinite_steps += 1
        scheduler.step()
        stopping = should_stop(step, scene)
        if step % optim.log_every == 0 or step == optim.steps - 1 or stopping:
            record = {"step": step, "total": float(total.detach()),
                      **{name: float(value.detach()) for name, value in terms.items()}}
            history.append(record)
            if on_log is not None:
                on_log(record)
        if stopping:
            break
    if nonfinite_steps:
        log.warning("%d of %d steps had non-finite gradients and were skipped",
                    nonfinite_steps, step + 1)
    with torch.no_grad():
        final_views = views if corrections is None else corrections.corrected(views)
        projected, _ = project_for_masks(boxes_per_view(scene, final_views), final_views, config,
                                         moving_flags)
        instance_of_box = match_target_view(projected[0], views.mask_boxes[0], fixed)
        centre, size, yaw = scene.boxes.decode()
    motion_out = None if scene.motion is None else final_motion(scene.boxes, scene.motion)
    if motion_out is not None:
        centre, yaw = torch.from_numpy(motion_out.centre), torch.from_numpy(motion_out.yaw)
    return OptimisedBoxes(
        instance_ids=tuple(views.instance_ids[int(i)] for i in instance_of_box.cpu()),
        centre=centre.cpu().double().numpy(),
        size=size.cpu().double().numpy(),
        yaw=yaw.cpu().double().numpy(),
        loss_history=history,
        steps=step + 1,
        seconds=time.perf_counter() - started,
        nonfinite_steps=nonfinite_steps,
        scene_state=scene_state_on_cpu(scene),
        moving=None if motion_out is None else motion_out.moving,
        speed=None if motion_out is None else motion_out.speed,
        yaw_rate=None if motion_out is None else motion_out.yaw_rate,
        view_times=None if views.timestamps is None else views.timestamps.cpu().double().numpy(),
        unknown_views=unknown_view_frames(views),
        pose_corrections=None if corrections is None else corrections.record(views.frames),
    )


def with_track_outliers(views: TargetViews, config: AutolabelConfig) -> TargetViews:
    """``views`` with ``unknown`` set to the source views whose mask is an outlier of its
    instance's track (``config.robust.track_outlier_growth``;
    :func:`~vsrd.autolabel.robust.track_outlier_views`; the target view 0 is never set aside),
    logged at WARNING; ``views`` itself when that is off or nothing is flagged."""
    robust = config.robust
    if robust.track_outlier_growth <= 0:
        return views
    flagged = track_outlier_views(views.frames, views.mask_boxes.cpu(), views.mask_visible.cpu(),
                                  robust.track_outlier_growth, robust.track_outlier_window,
                                  robust.track_outlier_min_px, robust.track_outlier_spike)
    flagged[0] = False
    if not bool(flagged.any()):
        return views
    for column in flagged.any(dim=0).nonzero().flatten().tolist():
        frames = [views.frames[v] for v in flagged[:, column].nonzero().flatten().tolist()]
        log.warning(
            "target frame %d: instance %d's mask is a track outlier (box grown beyond its "
            "neighbouring views') in %d source view(s) (frames %s): unknown there",
            views.frames[0], views.instance_ids[column], len(frames), ", ".join(map(str, frames)))
    return dataclasses.replace(views, unknown=flagged.to(views.mask_visible.device))


def with_track_fill(
    views: TargetViews, config: AutolabelConfig
) -> tuple[TargetViews, Tensor | None]:
    """With ``config.robust.track_fill_window``: the instances without a mask in the target view
    (view 0; the target's track-filled ids, :func:`vsrd.autolabel.targets.track_fill_ids`) get
    the target view unknown (``views.unknown``: no projection term, no silhouette supervision
    there) and, as their target-view mask box for the start (the initialiser's and the motion
    decision's single-view estimate), their box interpolated between their nearest source views
    (:func:`~vsrd.autolabel.robust.interpolated_mask_boxes`; ``mask_visible`` stays False, so no
    loss reads it). Returns the views and the (N,) bool of those columns, which keep their boxes
    in the matching; ``(views, None)`` when off or none."""
    if config.robust.track_fill_window <= 0 or bool(views.mask_visible[0].all()):
        return views, None
    filled = ~views.mask_visible[0]
    start = interpolated_mask_boxes(views.frames, views.mask_boxes, views.mask_visible)
    mask_boxes = views.mask_boxes.clone()
    mask_boxes[0, filled] = start[filled]
    unknown = (torch.zeros_like(views.mask_visible) if views.unknown is None
               else views.unknown.clone())
    unknown[0] |= filled
    return dataclasses.replace(views, mask_boxes=mask_boxes, unknown=unknown), filled


def with_near_yaw_hypotheses(start: BoxStart, views: TargetViews, config: AutolabelConfig) -> BoxStart:
    """With ``config.robust.near_yaw_hypotheses`` (> 0): the mask start's boxes nearer than
    ``near_yaw_depth`` (metres, in the x-z plane of the target's aligned frame) are refitted
    from their yaw plus ``k pi / K`` (``K`` = ``near_yaw_hypotheses``; projection loss only,
    :func:`~vsrd.autolabel.initialisation.fit_yaw_hypotheses`) and take the hypothesis with the
    lowest loss where it beats their own yaw's by more than the relative ``near_yaw_margin``
    (:func:`~vsrd.autolabel.robust.near_yaw_choice`); with ``near_yaw_refit_turn`` the others
    take their own yaw's refit (hypothesis 0) where it turned by more than that many degrees
    (yaw about the aligned frame's y axis). A near car seen in a few views and cut by the border
    keeps a start turned by 45-90 degrees otherwise (the fast start fits one yaw,
    ``InitialisationConfig.yaw_hypotheses`` 1, and the silhouette fit does not turn it back).
    Logged at INFO. Unchanged start when off."""
    robust = config.robust
    if robust.near_yaw_hypotheses <= 1 or len(start[2]) == 0:
        return start
    near = torch.linalg.vector_norm(start[0][:, [0, 2]], dim=-1) < robust.near_yaw_depth
    if not bool(near.any()):
        return start
    init = dataclasses.replace(fast_settings(config).initialisation,
                               yaw_hypotheses=robust.near_yaw_hypotheses)
    all_centre, all_size, all_yaw, loss = fit_yaw_hypotheses(
        *start, views.mask_boxes, views.mask_visible, views.aligned_to_view, views.intrinsics,
        views.image_size, config.boxes.location_range, config.boxes.half_size_range,
        config=init, **start_search_losses(config, views.mask_edge_cuts),
    )
    choice = near_yaw_choice(loss, near, robust.near_yaw_margin)
    turned = torch.nonzero(choice > 0).flatten().tolist()
    pick = choice > 0
    if robust.near_yaw_refit_turn > 0:  # own-yaw refits that turned by more than the threshold
        turn = all_yaw[0] - start[2].to(all_yaw.dtype)
        turn = torch.rad2deg(torch.atan2(torch.sin(turn), torch.cos(turn)).abs())
        pick |= near & (choice == 0) & (turn > robust.near_yaw_refit_turn)
    if not bool(pick.any()):
        return start
    if turned:
        log.info("target frame %d: near instance(s) %s start turned by %s degrees (projection "
                 "loss %s -> %s)", views.frames[0], ", ".join(str(views.instance_ids[n]) for n in turned),
                 ", ".join(f"{float(torch.rad2deg(all_yaw[choice[n], n] - start[2][n])):.0f}" for n in turned),
                 ", ".join(f"{float(loss[0, n]):.2f}" for n in turned),
                 ", ".join(f"{float(loss[choice[n], n]):.2f}" for n in turned))
    column = torch.arange(len(choice))
    centre, size, yaw = (value.clone() for value in start)
    centre[pick] = all_centre[choice, column][pick].to(centre.dtype)
    size[pick] = all_size[choice, column][pick].to(size.dtype)
    yaw[pick] = all_yaw[choice, column][pick].to(yaw.dtype)
    return centre, size, yaw


def match_target_view(
    projected: Float[Tensor, "N 4"], mask_boxes: Float[Tensor, "N 4"], fixed: Tensor | None
) -> Int[Tensor, " N"]:
    """:func:`~vsrd.autolabel.matching.match_instances` in the target view, except that the
    ``fixed`` columns ((N,) bool; track-filled instances, with no mask there, or every column
    with ``RobustConfig.hold_start_matching``) keep their own box (box ``n`` belongs to column
    ``n`` from the start): the others are matched among themselves."""
    if fixed is None:
        return match_instances(projected, mask_boxes)
    instance_of_box = torch.arange(len(fixed), device=projected.device)
    free = (~fixed).nonzero().flatten()
    if len(free):
        instance_of_box[free] = free[match_instances(projected[free], mask_boxes[free])]
    return instance_of_box


def unknown_view_frames(views: TargetViews) -> dict[int, list[int]] | None:
    """Per instance id, the frames of the *source* views where its mask is unknown
    (``views.unknown``: track outliers; the target view, unknown for track-filled instances,
    is left out); None when none is."""
    if views.unknown is None or not bool(views.unknown[1:].any()):
        return None
    unknown = views.unknown[1:].cpu()
    return {views.instance_ids[n]: [views.frames[int(v) + 1] for v in unknown[:, n].nonzero().flatten()]
            for n in range(unknown.shape[1]) if bool(unknown[:, n].any())}

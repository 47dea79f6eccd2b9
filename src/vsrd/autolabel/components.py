"""The named parts of the one optimisation loop (:func:`vsrd.autolabel.loop.optimise_target`)
and how a configuration picks them (:func:`components_for`).

A part is a plain function (or a small class) in one of the registries below, chosen by name:

- **initialiser** ``(views, config) -> BoxStart``: where the boxes start. ``shared_start``
  (paper: every box at ``config.boxes.initial_*``), ``mask_start`` (fast: the mask / ground-plane
  estimate refined by projection, :mod:`vsrd.autolabel.initialisation`; with
  ``config.robust.ground_clearance`` the mask bottom is a wheel contact).
- **motion** ``(scene, views) -> ViewBoxes``: the boxes at each view's time, the one place
  where per-view boxes come from the box parameters. ``static`` (the same box in every view),
  ``ctrv`` (moving boxes by constant turn rate and velocity over ``views.timestamps``,
  :mod:`vsrd.autolabel.motion`; its start, :data:`MOTION_STARTS`, decides static or moving).
- **renderer** ``(scene, origins, directions, schedule, config, generator) -> SceneRender``:
  ``dense`` (NeuS over ``near..far``, :meth:`SilhouetteScene.render`) or ``in_boxes``
  (samples bounded to the grown boxes, :meth:`SilhouetteScene.render_in_boxes`).
- **stopping** ``(config) -> rule``; ``rule(step, scene) -> bool``: ``never`` (paper) or
  ``settled`` (fast: most boxes stopped moving).
- **rematch_every**: the Hungarian matching is recomputed every this many steps (1 = paper).

Frames: the target's gravity-aligned frame; metres, radians, pixels.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from dataclasses import dataclass

import torch
from jaxtyping import Bool, Float
from torch import Tensor

from vsrd.autolabel.chunk_threads import chunk_workers
from vsrd.autolabel.config import AutolabelConfig, FastConfig
from vsrd.autolabel.initialisation import boxes_from_mask_boxes, refine_by_projection
from vsrd.autolabel.losses import projection_loss_per_instance, size_prior_penalty
from vsrd.autolabel.motion import (
    MotionParameters,
    boxes_of_scene,
    project_boxes_per_view,
    ray_box_poses,
)
from vsrd.autolabel.motion_decision import motion_start
from vsrd.autolabel.robust import (
    clearance_projected_boxes,
    robust_projection_loss_per_instance,
    with_cut_bounds,
)
from vsrd.autolabel.scene import RayBoxPoses, SceneRender, SilhouetteScene
from vsrd.autolabel.views import TargetViews
from vsrd.geometry import project_boxes

BoxStart = tuple[Float[Tensor, "N 3"], Float[Tensor, "N 3"], Float[Tensor, " N"]]
"""``(centre, size (l, h, w), yaw)`` of the boxes' start, aligned frame, on the CPU."""


@dataclass(frozen=True)
class LoopComponents:
    """Names of the loop's parts (keys of the registries below) and the matching cadence."""

    initialiser: str
    renderer: str
    motion: str
    stopping: str
    rematch_every: int


@dataclass(frozen=True)
class StepSchedule:
    """The annealed values of one step (cosine anneals over ``progress`` in [0, 1])."""

    step: int
    progress: float
    std: float
    """NeuS standard deviation, metres."""
    temperature: float
    """Soft-union temperature, metres."""
    cos_anneal_ratio: float
    residual_on: bool
    """Residual field and eikonal term active (after the warm-up, when enabled)."""


@dataclass(frozen=True)
class ViewBoxes:
    """The boxes as seen at each view's time, aligned frame.

    ``centre`` is (N, 3) and ``yaw`` (N,) when the boxes are the same in every view (static
    world), or (V, N, 3) and (V, N) when they move; ``size`` (N, 3) in both cases.
    """

    centre: Float[Tensor, "*v N 3"]
    size: Float[Tensor, "N 3"]
    yaw: Float[Tensor, "*v N"]


def components_for(config: AutolabelConfig) -> LoopComponents:
    """The parts a configuration selects: ``config.fast`` None gives the paper's loop, else the
    fast parts with ``config.fast.rematch_every``. Nothing else of the config picks a part."""
    motion = "static" if config.motion is None else "ctrv"
    if config.fast is None:
        return LoopComponents("shared_start", "dense", motion, "never", rematch_every=1)
    return LoopComponents("mask_start", "in_boxes", motion, "settled",
                          rematch_every=config.fast.rematch_every)


def fast_settings(config: AutolabelConfig) -> FastConfig:
    """``config.fast``, or the default :class:`FastConfig` where a fast part runs without it."""
    return config.fast if config.fast is not None else FastConfig()


# Initialisers ---------------------------------------------------------------------------------


def shared_start(views: TargetViews, config: AutolabelConfig) -> BoxStart:
    """Every box at the preset's one initial pose (paper)."""
    count, boxes = len(views.instance_ids), config.boxes
    return (
        torch.tensor(boxes.initial_location).repeat(count, 1),
        torch.tensor(boxes.initial_size).repeat(count, 1),
        torch.full((count,), boxes.initial_yaw),
    )


def size_penalty_of(config: AutolabelConfig) -> Callable[[Tensor], Tensor] | None:
    """The weighted per-box size prior of ``config.losses`` (sizes ``(N, 3)`` m -> ``(N,)``;
    :func:`vsrd.autolabel.losses.size_prior_penalty`), or None where its weight is 0."""
    losses = config.losses
    if losses.size_prior_weight <= 0:
        return None
    return lambda size: losses.size_prior_weight * size_prior_penalty(
        size, losses.size_prior, losses.size_prior_sigma)


def start_search_losses(config: AutolabelConfig, cuts: Tensor | None = None) -> dict:
    """The keyword arguments of the projection-only start search
    (:func:`~vsrd.autolabel.initialisation.fit_yaw_hypotheses`) that ``config`` sets: the
    projection weights, the body-and-wheel-contact projection, the size prior
    (:func:`size_penalty_of`), with ``config.robust.weighted_start_search`` the loop's
    view weighting (:func:`~vsrd.autolabel.robust.robust_projection_loss_per_instance`) and,
    with ``config.robust.start_cut_bounds`` and the views' ``cuts`` ((V, N, 4) or None), the
    cut mask edges as bounds (:func:`~vsrd.autolabel.robust.with_cut_bounds`)."""
    robust, losses = config.robust, config.losses
    weighted = robust.weighted_start_search and robust.view_weighting != "none"
    instance_loss = functools.partial(
        robust_projection_loss_per_instance, config=robust, huber_weight=losses.huber_weight,
        diou_weight=losses.diou_weight) if weighted else None
    if robust.start_cut_bounds and cuts is not None:
        instance_loss = with_cut_bounds(instance_loss or functools.partial(
            projection_loss_per_instance, huber_weight=losses.huber_weight,
            diou_weight=losses.diou_weight), cuts)
    return dict(
        near=config.optim.projection_near, huber_weight=losses.huber_weight,
        diou_weight=losses.diou_weight,
        project=functools.partial(clearance_projected_boxes, config=robust),
        size_penalty=size_penalty_of(config), instance_loss=instance_loss,
    )


def mask_start(views: TargetViews, config: AutolabelConfig) -> BoxStart:
    """One box per target instance (column order of ``views``) from its target-view mask box:
    the single-view estimate, then the projection-only refinement (fast; its losses from
    :func:`start_search_losses`)."""
    init, robust = fast_settings(config).initialisation, config.robust
    clearance = robust.ground_clearance > 0
    start = boxes_from_mask_boxes(
        views.mask_boxes[0].double(), views.intrinsics.double(), views.aligned_to_camera.double(),
        views.image_size, init,
        wheel_inset=(robust.wheel_inset_length, robust.wheel_inset_width) if clearance else (0.0, 0.0),
    )
    start = tuple(value.to(views.mask_boxes.dtype).to(views.mask_boxes.device) for value in start)
    if init.yaw_hypotheses < 1 or init.search_steps < 1:
        return start
    return refine_by_projection(
        *start, views.mask_boxes, views.mask_visible, views.aligned_to_view, views.intrinsics,
        views.image_size, config.boxes.location_range, config.boxes.half_size_range,
        config=init, **start_search_losses(config, views.mask_edge_cuts),
    )


INITIALISERS: dict[str, Callable[[TargetViews, AutolabelConfig], BoxStart]] = {
    "shared_start": shared_start,
    "mask_start": mask_start,
}


# Motion models ------------------------------------------------------------------------------


def static_boxes(scene: SilhouetteScene, views: TargetViews) -> ViewBoxes:
    """The same box in every view (static world)."""
    centre, size, yaw = scene.boxes.decode()
    return ViewBoxes(centre, size, yaw)


def ctrv_boxes(scene: SilhouetteScene, views: TargetViews) -> ViewBoxes:
    """Moving boxes at each view's time (constant turn rate and velocity, on the ground);
    static ones where they are (:func:`vsrd.autolabel.motion.boxes_of_scene`)."""
    if views.timestamps is None:
        raise ValueError("the ctrv motion model needs the views' timestamps")
    return ViewBoxes(*boxes_of_scene(scene.boxes, scene.motion, views.timestamps))


MOTION_MODELS: dict[str, Callable[[SilhouetteScene, TargetViews], ViewBoxes]] = {
    "static": static_boxes,
    "ctrv": ctrv_boxes,
}


def no_motion(
    start: BoxStart, views: TargetViews, config: AutolabelConfig, initialiser: str
) -> tuple[BoxStart, MotionParameters | None]:
    """Static world: the start as it is, no motion parameters."""
    return start, None


def ctrv_start(
    start: BoxStart, views: TargetViews, config: AutolabelConfig, initialiser: str
) -> tuple[BoxStart, MotionParameters | None]:
    """Static or moving per box from projection-only hypotheses; moving boxes start at their
    moving fit (:func:`vsrd.autolabel.motion_decision.motion_start`)."""
    return motion_start(start, views, config, start_is_static_fit=initialiser == "mask_start")


MOTION_STARTS: dict[str, Callable[..., tuple[BoxStart, MotionParameters | None]]] = {
    "static": no_motion,
    "ctrv": ctrv_start,
}
"""``(start, views, config, initialiser name) -> (start, motion parameters)``, by motion model."""


def ray_poses(boxes: ViewBoxes, ray_views: Tensor) -> RayBoxPoses | None:
    """Per-ray box poses for the renderer where the boxes move (None in a static world)."""
    if boxes.centre.dim() == 2:
        return None
    return ray_box_poses(boxes.centre, boxes.yaw, ray_views)


def project_view_boxes(
    boxes: ViewBoxes, views: TargetViews, near: float
) -> tuple[Float[Tensor, "V N 4"], Bool[Tensor, "V N"]]:
    """2D boxes (pixels) of the boxes in every view, edges clipped at ``near`` metres."""
    if boxes.centre.dim() == 2:
        return project_boxes(boxes.centre, boxes.size, boxes.yaw, views.aligned_to_view,
                             views.intrinsics, views.image_size, near)
    return project_boxes_per_view(boxes.centre, boxes.size, boxes.yaw, views.aligned_to_view,
                                  views.intrinsics, views.image_size, near)


# Renderers ----------------------------------------------------------------------------------


def render_dense(
    scene: SilhouetteScene, origins: Tensor, directions: Tensor, schedule: StepSchedule,
    config: AutolabelConfig, generator: torch.Generator, poses: RayBoxPoses | None = None,
) -> SceneRender:
    """NeuS over ``render.near .. render.far`` (paper); the residual is evaluated within
    ``render.residual_margin`` of the cuboids (None: everywhere). ``poses``: moving boxes.
    :func:`dense_distances` then :func:`dense_sections`."""
    distances = dense_distances(scene, origins, directions, schedule, config, generator, poses)
    return dense_sections(scene, origins, directions, distances, schedule, config, poses)


def dense_distances(
    scene: SilhouetteScene, origins: Tensor, directions: Tensor, schedule: StepSchedule,
    config: AutolabelConfig, generator: torch.Generator, poses: RayBoxPoses | None = None,
) -> Float[Tensor, "R S"]:
    """The dense renderer's sample distances (metres, no gradient; the random part), the coarse
    pass ``render.ray_chunk`` rays at a time, ``render.chunk_threads`` chunks at once."""
    render = config.render
    return scene.sample_distances(
        origins, directions, near=render.near, far=render.far,
        coarse_samples=render.coarse_samples, fine_samples=render.fine_samples,
        std=schedule.std, temperature=schedule.temperature, soft=render.soft_union,
        use_residual=schedule.residual_on, residual_margin=render.residual_margin,
        perturb=render.perturb, generator=generator, poses=poses,
        residual_cutoff=render.residual_softmin_cutoff, ray_chunk=render.ray_chunk,
        chunk_threads=chunk_workers(render.chunk_threads, origins.device),
    )


def dense_sections(
    scene: SilhouetteScene, origins: Tensor, directions: Tensor, distances: Tensor,
    schedule: StepSchedule, config: AutolabelConfig, poses: RayBoxPoses | None = None,
) -> SceneRender:
    """The dense renderer's differentiable part on given sample distances (deterministic)."""
    render = config.render
    return scene.render_sections(
        origins, directions, distances,
        std=schedule.std, temperature=schedule.temperature,
        use_residual=schedule.residual_on, eikonal=schedule.residual_on,
        cos_anneal_ratio=schedule.cos_anneal_ratio, soft=render.soft_union,
        residual_margin=render.residual_margin, poses=poses,
        residual_cutoff=render.residual_softmin_cutoff,
    )


def box_margin(std: float, fast: FastConfig) -> float:
    """Growth (metres) of the boxes for the in-box renderer's slab test:
    ``max(margin_min, margin_std_factor * std)``."""
    return max(fast.margin_min, fast.margin_std_factor * std)


def render_in_boxes(
    scene: SilhouetteScene, origins: Tensor, directions: Tensor, schedule: StepSchedule,
    config: AutolabelConfig, generator: torch.Generator, poses: RayBoxPoses | None = None,
) -> SceneRender:
    """NeuS on the part of each ray within :func:`box_margin` of a box (fast); ``poses``: moving
    boxes. The residual is
    evaluated within ``render.residual_margin`` of the cuboids when that is set, else within
    the same box margin (no sample lies farther from every box)."""
    render, fast = config.render, fast_settings(config)
    margin = box_margin(schedule.std, fast)
    residual_margin = margin if render.residual_margin is None else render.residual_margin
    return scene.render_in_boxes(
        origins, directions, margin=margin, near=render.near, far=render.far,
        coarse_samples=render.coarse_samples, fine_samples=render.fine_samples,
        std=schedule.std, temperature=schedule.temperature,
        use_residual=schedule.residual_on, eikonal=schedule.residual_on,
        cos_anneal_ratio=schedule.cos_anneal_ratio, soft=render.soft_union,
        residual_margin=residual_margin, reachable_only=fast.reachable_only,
        perturb=render.perturb, generator=generator, poses=poses,
        residual_cutoff=render.residual_softmin_cutoff,
    )


Renderer = Callable[..., SceneRender]
"""``(scene, origins, directions, schedule, config, generator, poses=None) -> SceneRender``."""
RENDERERS: dict[str, Renderer] = {"dense": render_dense, "in_boxes": render_in_boxes}


# Stopping rules -----------------------------------------------------------------------------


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


class NeverStop:
    """Run every step (paper)."""

    def __init__(self, config: AutolabelConfig) -> None:
        del config

    def __call__(self, step: int, scene: SilhouetteScene) -> bool:
        return False


class SettledBoxes:
    """Stop (after ``min_steps``) once at most ``stop_moving_fraction`` of the boxes moved more
    than ``stop_translation`` / ``stop_rotation`` over the last ``stop_window`` steps (fast).
    Called after each update; holds the last snapshot."""

    def __init__(self, config: AutolabelConfig) -> None:
        self.fast = fast_settings(config)
        self.previous: tuple[Tensor, Tensor] | None = None

    def __call__(self, step: int, scene: SilhouetteScene) -> bool:
        fast = self.fast
        if step % fast.stop_window != 0:
            return False
        with torch.no_grad():
            snapshot = (scene.boxes.decode_centre().clone(), scene.boxes.decode()[2].clone())
        stopping = False
        if self.previous is not None and step >= fast.min_steps:
            still_moving = moving_fraction(
                self.previous, snapshot, fast.stop_translation, fast.stop_rotation
            )
            stopping = still_moving <= fast.stop_moving_fraction
        self.previous = snapshot
        return stopping


STOPPING_RULES: dict[str, Callable[[AutolabelConfig], Callable[[int, SilhouetteScene], bool]]] = {
    "never": NeverStop,
    "settled": SettledBoxes,
}

"""Static or moving, per box, from the masks alone: the motion model's start.

Per box two hypotheses are fitted to the multi-view projection loss only (cheap: no
rendering): static (the initialiser's fit, or a projection-only fit made here) and moving (from
the single-view estimate on the ground plane, speed and yaw rate free, several yaws), and, with
``MotionConfig.grounded_static``, the same fit with speed and yaw rate held at zero (a parked car
on the ground; the static loss is the lower of the two static ones). The moving one is kept only
where it explains the mask boxes clearly better (:func:`select_moving`: loss ratio, absolute
gain) and its speed exceeds a threshold; parked cars stay at exactly zero speed.
Never reads ground truth. Frame: the target's gravity-aligned frame; metres, seconds, radians.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import torch
from jaxtyping import Bool, Float
from torch import Tensor

from vsrd.autolabel.config import InitialisationConfig, MotionConfig
from vsrd.autolabel.fields import BoxParameters
from vsrd.autolabel.initialisation import (
    boxes_from_mask_boxes,
    fit_hypotheses,
    refine_by_projection,
)
from vsrd.autolabel.losses import projection_loss_per_instance
from vsrd.autolabel.motion import (
    MotionParameters,
    boxes_at_views,
    on_ground,
    project_boxes_per_view,
)
from vsrd.autolabel.robust import clearance_projected_boxes, project_mask_boxes
from vsrd.geometry import project_boxes


@dataclass
class MotionStart:
    """Per box: the chosen start of the main optimisation and the evidence for the choice.

    Attributes:
        centre, size, yaw: the chosen hypothesis's box at the target time (aligned frame).
        speed, yaw_rate: its motion (0 for static boxes), m/s and rad/s.
        moving: whether the moving hypothesis was chosen.
        static_loss, moving_loss: per-box projection loss of each hypothesis (pixels-ish).
        grounded: static boxes whose static hypothesis is the grounded static fit
            (``MotionConfig.grounded_static_start``), not the initialiser's.
        turning: boxes whose yaw rate is free in the loop (None: all); a moving box not
            turning drives straight from the decision's straight fit
            (``MotionConfig.turn_min_gain``).
    """

    centre: Tensor
    size: Tensor
    yaw: Tensor
    speed: Tensor
    yaw_rate: Tensor
    moving: Tensor
    static_loss: Tensor
    moving_loss: Tensor
    grounded: Tensor | None = None
    turning: Tensor | None = None


def per_box_where(flags: Bool[Tensor, " N"], chosen: Tensor, other: Tensor) -> Tensor:
    """Per box (the first axis), ``chosen`` where ``flags`` holds, else ``other``.

    >>> per_box_where(torch.tensor([True, False]), torch.ones(2, 3), torch.zeros(2, 3)).tolist()
    [[1.0, 1.0, 1.0], [0.0, 0.0, 0.0]]
    """
    return torch.where(flags.reshape(-1, *[1] * (chosen.dim() - 1)), chosen, other)


def select_moving(
    static_loss: Float[Tensor, " N"],
    moving_loss: Float[Tensor, " N"],
    speed: Float[Tensor, " N"],
    config: MotionConfig,
    yaw_rate: Float[Tensor, " N"] | None = None,
) -> Bool[Tensor, " N"]:
    """The decision rule: moving where the moving hypothesis explains the mask boxes clearly
    better (``moving_loss < loss_ratio * static_loss`` and ``static_loss - moving_loss >
    min_loss_gain``) and its speed exceeds ``min_speed``; with ``yaw_rate`` (rad/s) and
    ``config.saturated_yaw_rate`` > 0, not where ``|yaw_rate|`` reaches that share of
    ``max_yaw_rate`` (the fit turns the box as fast as the model lets it: see
    :class:`~vsrd.autolabel.config.MotionConfig`), or with ``config.max_curvature`` > 0, where
    the curvature ``|yaw_rate| / |speed|`` reaches that share of ``max_curvature`` (the
    tightest turn the model lets a car make).

    Example:
        >>> select_moving(torch.tensor([4.0, 4.0, 4.0, 1.0]), torch.tensor([1.0, 3.9, 1.0, 0.2]),
        ...               torch.tensor([8.0, 8.0, 0.2, 8.0]), MotionConfig()).tolist()
        [True, False, False, False]
    """
    clearly_better = (moving_loss < config.loss_ratio * static_loss) & (
        static_loss - moving_loss > config.min_loss_gain
    )
    flags = clearly_better & (speed.abs() > config.min_speed)
    if yaw_rate is not None and config.saturated_yaw_rate > 0:
        if config.max_curvature > 0:
            curvature = yaw_rate.abs() / speed.abs().clamp(min=1e-6)
            flags = flags & (curvature < config.saturated_yaw_rate * config.max_curvature)
        else:
            flags = flags & (yaw_rate.abs() < config.saturated_yaw_rate * config.max_yaw_rate)
    return flags


def fit_moving_hypothesis(
    centre: Float[Tensor, "N 3"],
    size: Float[Tensor, "N 3"],
    yaw: Float[Tensor, " N"],
    mask_boxes: Float[Tensor, "V N 4"],
    mask_visible: Bool[Tensor, "V N"],
    aligned_to_view: Float[Tensor, "V 4 4"],
    intrinsics: Float[Tensor, "3 3"],
    image_size: tuple[int, int],
    dt: Float[Tensor, " V"],
    location_range: tuple[tuple[float, float], ...],
    half_size_range: tuple[tuple[float, float], ...],
    *,
    config: MotionConfig = MotionConfig(),
    near: float = 0.1,
    huber_weight: float = 1.0,
    diou_weight: float = 0.1,
    project=project_boxes_per_view,
) -> tuple[Tensor, Tensor, Tensor, Tensor, Tensor, Float[Tensor, " N"]]:
    """Fit every box as a moving car on the ground to the multi-view projection loss alone.

    ``yaw_hypotheses`` yaws per box (spread over [0, pi) from ``yaw``), all boxes of all
    hypotheses one batched Adam run of ``search_steps`` (box ``n`` against mask column ``n``,
    already matched), speed and yaw rate from 0; per box the hypothesis with the lowest loss wins.

    ``project``: per-view boxes -> 2D boxes (:func:`~vsrd.autolabel.motion.project_boxes_per_view`,
    or the wheel-contact boxes of :func:`vsrd.autolabel.robust.project_mask_boxes`).

    Returns:
        ``(centre, size, yaw, speed, yaw_rate, loss)`` of the winners at the target time, the
        centre on the ground, detached; ``loss`` per box.
    """
    return fit_ground_hypotheses(
        centre, size, yaw, mask_boxes, mask_visible, aligned_to_view, intrinsics, image_size, dt,
        location_range, half_size_range, (False,), config=config, near=near,
        huber_weight=huber_weight, diou_weight=diou_weight, project=project,
    )[0]


def fit_ground_hypotheses(
    centre: Float[Tensor, "N 3"],
    size: Float[Tensor, "N 3"],
    yaw: Float[Tensor, " N"],
    mask_boxes: Float[Tensor, "V N 4"],
    mask_visible: Bool[Tensor, "V N"],
    aligned_to_view: Float[Tensor, "V 4 4"],
    intrinsics: Float[Tensor, "3 3"],
    image_size: tuple[int, int],
    dt: Float[Tensor, " V"],
    location_range: tuple[tuple[float, float], ...],
    half_size_range: tuple[tuple[float, float], ...],
    held: tuple[bool, ...],
    *,
    config: MotionConfig = MotionConfig(),
    near: float = 0.1,
    huber_weight: float = 1.0,
    diou_weight: float = 0.1,
    project=project_boxes_per_view,
    straight: tuple[bool, ...] | None = None,
) -> list[tuple[Tensor, Tensor, Tensor, Tensor, Tensor, Float[Tensor, " N"]]]:
    """:func:`fit_moving_hypothesis` of several copies of the boxes in one batched Adam run:
    copy ``g`` moves freely, or, where ``held[g]``, has its speed and yaw rate held at zero: a
    parked car on the ground (``MotionConfig.grounded_static``). The moving hypothesis differs
    from the initialiser's static fit in two ways, it moves and it rests on the ground plane;
    against the held copy it gains only by moving, so a parked car whose free static fit is poor
    (truncated, far, occluded) is not called moving for the ground plane's sake. The per-box
    losses are summed, so
    every copy's fit is the one a run of its own gives; one run costs about what one copy costs.
    ``straight[g]`` (default all False): copy ``g`` moves with its yaw rate held at zero (a car
    driving straight; ``MotionConfig.turn_min_gain``).

    Returns:
        per copy, ``(centre, size, yaw, speed, yaw_rate, loss)`` as :func:`fit_moving_hypothesis`.
    """
    num_boxes, hypotheses, copies = centre.shape[0], max(config.yaw_hypotheses, 1), len(held)
    if num_boxes == 0:
        empty = centre.new_zeros(0)
        return [(centre, size, yaw, empty, empty, empty) for _ in held]
    # Stacked hypothesis-major, then copy-major: index = (h * copies + g) * N + n.
    width = copies * num_boxes
    offsets = torch.arange(hypotheses, dtype=centre.dtype) * (torch.pi / hypotheses)
    all_yaw = (yaw.repeat(copies)[None, :] + offsets[:, None]).reshape(-1)
    count = width * hypotheses
    boxes = BoxParameters(
        count, location_range, half_size_range, centre.detach().repeat(copies * hypotheses, 1),
        size.detach().repeat(copies * hypotheses, 1), all_yaw.detach(),
    ).to(centre.device)
    motion = MotionParameters(
        torch.ones(count, dtype=torch.bool), config.max_speed, config.max_yaw_rate,
        use_yaw_rate=config.use_yaw_rate, max_curvature=config.max_curvature,
    ).to(centre.device)
    free = ~torch.tensor(held, dtype=torch.bool, device=centre.device)
    allowed = free.repeat_interleave(num_boxes).repeat(hypotheses).to(centre.dtype)
    turns = free & ~torch.tensor(straight or (False,) * copies, dtype=torch.bool,
                                 device=centre.device)
    allowed_turn = turns.repeat_interleave(num_boxes).repeat(hypotheses).to(centre.dtype)
    optimizer = torch.optim.Adam([*boxes.parameters(), *motion.parameters()], lr=config.search_lr)
    targets = mask_boxes.repeat(1, copies * hypotheses, 1)
    visible = mask_visible.repeat(1, copies * hypotheses)
    moving = torch.ones(count, dtype=torch.bool, device=centre.device)

    def decoded() -> tuple[Tensor, ...]:
        box_centre, box_size, box_yaw = boxes.decode()
        speed, yaw_rate = motion.decode()
        speed, yaw_rate = speed * allowed, yaw_rate * allowed_turn
        view_centre, view_yaw = boxes_at_views(
            box_centre, box_size, box_yaw, speed, yaw_rate, moving, dt, config.camera_height
        )
        return box_centre, box_size, box_yaw, speed, yaw_rate, view_centre, view_yaw

    def per_box_loss() -> Tensor:
        _, box_size, _, _, _, view_centre, view_yaw = decoded()
        projected, _ = project(
            view_centre, box_size, view_yaw, aligned_to_view, intrinsics, image_size, near
        )
        return projection_loss_per_instance(
            projected, targets, visible, huber_weight=huber_weight, diou_weight=diou_weight
        )

    best_loss, index = fit_hypotheses(per_box_loss, optimizer, config.search_steps, hypotheses,
                                      width)
    with torch.no_grad():
        box_centre, box_size, box_yaw, speed, yaw_rate, *_ = decoded()
        grounded = on_ground(box_centre, box_size, moving, config.camera_height)
        results = []
        for g in range(copies):
            pick = index[g * num_boxes:(g + 1) * num_boxes]
            results.append((grounded[pick], box_size[pick], box_yaw[pick], speed[pick],
                            yaw_rate[pick], best_loss[g * num_boxes:(g + 1) * num_boxes]))
        return results


def static_projection_loss(
    centre: Float[Tensor, "N 3"],
    size: Float[Tensor, "N 3"],
    yaw: Float[Tensor, " N"],
    mask_boxes: Float[Tensor, "V N 4"],
    mask_visible: Bool[Tensor, "V N"],
    aligned_to_view: Float[Tensor, "V 4 4"],
    intrinsics: Float[Tensor, "3 3"],
    image_size: tuple[int, int],
    *,
    near: float = 0.1,
    huber_weight: float = 1.0,
    diou_weight: float = 0.1,
    project=project_boxes,
) -> Float[Tensor, " N"]:
    """Per-box projection loss of static boxes (box ``n`` against mask column ``n``); ``project``
    as in :func:`fit_moving_hypothesis`, for static boxes."""
    with torch.no_grad():
        projected, _ = project(
            centre, size, yaw, aligned_to_view, intrinsics, image_size, near
        )
        return projection_loss_per_instance(
            projected, mask_boxes, mask_visible, huber_weight=huber_weight,
            diou_weight=diou_weight,
        )


def choose_motion(
    static: tuple[Tensor, Tensor, Tensor],
    static_loss: Float[Tensor, " N"],
    moving: tuple[Tensor, Tensor, Tensor, Tensor, Tensor],
    moving_loss: Float[Tensor, " N"],
    config: MotionConfig,
    eligible: Bool[Tensor, " N"] | None = None,
) -> MotionStart:
    """Per box, the static ``(centre, size, yaw)`` or the moving ``(centre, size, yaw, speed,
    yaw_rate)`` hypothesis by :func:`select_moving`; boxes not ``eligible`` stay static."""
    centre_m, size_m, yaw_m, speed, yaw_rate = moving
    flags = select_moving(static_loss, moving_loss, speed, config, yaw_rate)
    if eligible is not None:
        flags = flags & eligible
    zero = torch.zeros_like(speed)
    return MotionStart(
        centre=per_box_where(flags, centre_m, static[0]),
        size=per_box_where(flags, size_m, static[1]), yaw=per_box_where(flags, yaw_m, static[2]),
        speed=torch.where(flags, speed, zero), yaw_rate=torch.where(flags, yaw_rate, zero),
        moving=flags, static_loss=static_loss, moving_loss=moving_loss,
    )


def decide_motion(
    start: tuple[Tensor, Tensor, Tensor],
    views,
    config,
    start_is_static_fit: bool,
) -> MotionStart:
    """The static-or-moving decision of one target (CPU), with its evidence per box: the
    chosen hypotheses of :func:`motion_start` before they become its start.

    The static hypothesis is ``start`` where the initialiser already fitted it to the projection
    loss (``start_is_static_fit``, the fast ``mask_start``), else a projection-only fit from the
    single-view estimate made here for the decision only (static boxes keep ``start``, e.g. the
    paper's shared start). The moving hypothesis starts from the single-view estimate
    (:func:`vsrd.autolabel.initialisation.boxes_from_mask_boxes`: the target view's mask box on
    the ground plane) and is fitted by :func:`fit_moving_hypothesis`; :func:`select_moving`
    decides.

    Args:
        start: ``(centre, size, yaw)`` of the initialiser, aligned frame.
        views: the target's :class:`~vsrd.autolabel.views.TargetViews` (``timestamps`` needed).
        config: the :class:`~vsrd.autolabel.config.AutolabelConfig` (``motion`` set).
    """
    motion = config.motion
    if views.timestamps is None:
        raise ValueError("the motion model needs the views' timestamps")
    init = config.fast.initialisation if config.fast is not None else InitialisationConfig()
    dtype = views.mask_boxes.dtype
    robust = config.robust
    clearance = robust.ground_clearance > 0
    single = tuple(value.to(dtype) for value in boxes_from_mask_boxes(
        views.mask_boxes[0].double(), views.intrinsics.double(), views.aligned_to_camera.double(),
        views.image_size, init,
        wheel_inset=(robust.wheel_inset_length, robust.wheel_inset_width) if clearance else (0.0, 0.0),
    ))
    projection = dict(near=config.optim.projection_near, huber_weight=config.losses.huber_weight,
                      diou_weight=config.losses.diou_weight)
    # With a ground clearance the masks are compared with the body-and-wheels box, as in the loop.
    moving_projection = dict(projection, project=functools.partial(project_mask_boxes, config=robust)
                             if clearance else project_boxes_per_view)
    static_projection = dict(projection, project=functools.partial(
        clearance_projected_boxes, config=robust) if clearance else project_boxes)
    geometry = (views.mask_boxes, views.mask_visible, views.aligned_to_view, views.intrinsics,
                views.image_size)
    static = tuple(start)
    if not start_is_static_fit:
        static = refine_by_projection(
            *single, *geometry, config.boxes.location_range, config.boxes.half_size_range,
            config=init, **static_projection,
        )
    static_loss = static_projection_loss(*static, *geometry, **static_projection)
    # The moving fit and, with grounded_static, the same fit held parked, and with
    # turn_min_gain, driving straight: one batched run.
    held = (False, True) if motion.grounded_static else (False,)
    straight = (False,) * len(held) + ((True,) if motion.turn_min_gain > 0 else ())
    held = held + (False,) * (len(straight) - len(held))
    fits = fit_ground_hypotheses(
        *single, *geometry, views.timestamps.to(dtype), config.boxes.location_range,
        config.boxes.half_size_range, held, config=motion, straight=straight,
        **moving_projection,
    )
    *moving, moving_loss = fits[0]
    grounded = torch.zeros_like(moving_loss, dtype=torch.bool)
    # How far the free static fit's bottom floats above the ground plane (metres, > 0: above).
    free_above = motion.camera_height - (static[0][:, 1] + static[1][:, 1] / 2)
    if motion.grounded_static:
        held_loss = fits[1][-1]
        if motion.grounded_static_start > 0:
            bottom = static[0][:, 1] + static[1][:, 1] / 2
            floats = (bottom - motion.camera_height).abs() > motion.grounded_static_start_float
            grounded = (held_loss <= motion.grounded_static_start * static_loss) & floats
            static = tuple(per_box_where(grounded, g, s.to(g.dtype))
                           for g, s in zip(fits[1][:3], static))
        best = torch.minimum(static_loss, held_loss)
        if motion.decision_static == "grounded":
            against_held = (free_above.to(held_loss.dtype) > motion.grounded_decision_float
                            if motion.grounded_decision_float > 0
                            else torch.ones_like(held_loss, dtype=torch.bool))
            static_loss = torch.where(against_held, held_loss, best)
        else:
            static_loss = best
    eligible = (~cut_by_image_border(views.mask_boxes[0], views.image_size)
                if motion.static_when_cut else None)
    chosen = choose_motion(static, static_loss, tuple(moving), moving_loss, motion, eligible)
    chosen.grounded = grounded & ~chosen.moving
    if motion.turn_min_gain > 0:
        # The decision is the turning fit's; a moving box whose turn does not pay drives
        # straight from the straight fit.
        *straight_fit, straight_loss = fits[-1]
        turning = straight_loss - moving_loss > motion.turn_min_gain
        swap = chosen.moving & ~turning
        chosen.centre = per_box_where(swap, straight_fit[0], chosen.centre)
        chosen.size = per_box_where(swap, straight_fit[1], chosen.size)
        chosen.yaw = per_box_where(swap, straight_fit[2], chosen.yaw)
        chosen.speed = torch.where(swap, straight_fit[3], chosen.speed)
        chosen.yaw_rate = torch.where(swap, torch.zeros_like(chosen.yaw_rate), chosen.yaw_rate)
        chosen.turning = ~swap
    return chosen


def cut_by_image_border(
    mask_boxes: Float[Tensor, "N 4"], image_size: tuple[int, int], margin: float = 1.0
) -> Bool[Tensor, " N"]:
    """Whether each mask box ``(x1, y1, x2, y2)`` (pixels) reaches within ``margin`` pixels of an
    image border (``image_size`` = (width, height)): the car is cut off there.

    Example:
        >>> cut_by_image_border(torch.tensor([[0.0, 50, 80, 90], [100, 50, 180, 90]]), (200, 100)).tolist()
        [True, False]
    """
    width, height = image_size
    return ((mask_boxes[:, 0] <= margin) | (mask_boxes[:, 1] <= margin)
            | (mask_boxes[:, 2] >= width - 1 - margin) | (mask_boxes[:, 3] >= height - 1 - margin))


def motion_start(
    start: tuple[Tensor, Tensor, Tensor],
    views,
    config,
    start_is_static_fit: bool,
) -> tuple[tuple[Tensor, Tensor, Tensor], MotionParameters]:
    """The motion model's start of one target (CPU): decide static or moving per box
    (:func:`decide_motion`) and give the moving boxes their fitted start."""
    motion = config.motion
    chosen = decide_motion(start, views, config, start_is_static_fit)
    flags = chosen.moving
    replaced = flags if chosen.grounded is None else flags | chosen.grounded
    new_start = tuple(per_box_where(replaced, new, old.to(new.dtype))
                      for new, old in zip((chosen.centre, chosen.size, chosen.yaw), start))
    parameters = MotionParameters(
        flags, motion.max_speed, motion.max_yaw_rate, initial_speed=chosen.speed,
        initial_yaw_rate=chosen.yaw_rate, use_yaw_rate=motion.use_yaw_rate,
        camera_height=motion.camera_height, max_curvature=motion.max_curvature,
        turning=chosen.turning,
    )
    return tuple(value.detach() for value in new_start), parameters

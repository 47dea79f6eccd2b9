"""Moving cars: a constant turn rate and velocity (CTRV) motion model per box.

A box is described in its target's gravity-aligned frame (x right, y down along gravity, z
forward; metres, radians, seconds) at the target's time: centre ``c``, size ``(l, h, w)``, yaw
``psi`` (heading = local +x = ``(cos psi, 0, -sin psi)``), a signed speed ``v`` along its heading
(m/s) and a yaw rate ``omega`` (rad/s, about +y). At ``dt = t_view - t_target`` seconds

    psi(dt) = psi + omega dt
    c(dt)   = c + v dt sinc(omega dt / 2) (cos(psi + omega dt / 2), 0, -sin(psi + omega dt / 2))

(the exact integral of the heading over the turn; ``sinc(x) = sin x / x`` keeps ``omega -> 0``
finite: a straight line). A moving box rests on the ground plane: its centre sits
``camera_height - h / 2`` below the camera (y grows downwards), which fixes a moving car's depth
from one camera (the bottom edge of its mask meets the road). Static boxes have ``v = omega = 0``
and keep their free centre.

Static or moving is decided from the masks alone (:func:`select_moving`): per box, a static and
a moving hypothesis are fitted to the multi-view projection loss; the moving one is kept only
where it explains the mask boxes clearly better (loss ratio) and its speed exceeds a threshold.

Every function here is pure (or a small ``nn.Module`` of raw parameters); nothing reads ground
truth.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from jaxtyping import Bool, Float, Int64
from torch import Tensor, nn

from vsrd.autolabel.config import MotionConfig
from vsrd.autolabel.fields import BoxParameters
from vsrd.autolabel.initialisation import boxes_from_mask_boxes, refine_by_projection
from vsrd.autolabel.losses import projection_loss_per_instance
from vsrd.autolabel.scene import RayBoxPoses
from vsrd.geometry import box_corners, project_boxes, projected_box_2d


def ctrv_poses(
    centre: Float[Tensor, "N 3"],
    yaw: Float[Tensor, " N"],
    speed: Float[Tensor, " N"],
    yaw_rate: Float[Tensor, " N"],
    dt: Float[Tensor, " V"],
) -> tuple[Float[Tensor, "V N 3"], Float[Tensor, "V N"]]:
    """Box centres and yaws after ``dt`` seconds of constant turn rate and velocity.

    ``psi(dt) = psi + omega dt``; the centre moves by ``v dt sinc(omega dt / 2)`` along the
    heading at the middle of the turn, ``psi + omega dt / 2`` (y unchanged: motion on the
    ground). Gravity-aligned frame, metres, seconds, radians.

    Example (1 m/s along +x, yaw 0, no turn, after 2 s):
        >>> c, y = ctrv_poses(torch.zeros(1, 3), torch.zeros(1), torch.ones(1), torch.zeros(1),
        ...                   torch.tensor([2.0]))
        >>> c.tolist(), y.tolist()
        ([[[2.0, 0.0, 0.0]]], [[0.0]])
    """
    dt = dt[:, None]
    turn = yaw_rate[None, :] * dt
    middle = yaw[None, :] + turn / 2
    distance = speed[None, :] * dt * torch.sinc(turn / (2 * torch.pi))
    zero = torch.zeros_like(distance)
    offset = torch.stack([distance * torch.cos(middle), zero, -distance * torch.sin(middle)], -1)
    return centre[None, :, :] + offset, yaw[None, :] + turn


def on_ground(
    centre: Float[Tensor, "N 3"],
    size: Float[Tensor, "N 3"],
    moving: Bool[Tensor, " N"],
    camera_height: float,
) -> Float[Tensor, "N 3"]:
    """Centres with the moving boxes' bottoms on the ground plane ``y = camera_height``
    (gravity-aligned frame, y down): their y becomes ``camera_height - h / 2``; static boxes
    keep theirs.

    Example:
        >>> on_ground(torch.zeros(2, 3), torch.full((2, 3), 2.0), torch.tensor([True, False]),
        ...           1.5)[:, 1].tolist()
        [0.5, 0.0]
    """
    grounded_y = camera_height - size[:, 1] / 2
    y = torch.where(moving, grounded_y, centre[:, 1])
    return torch.stack([centre[:, 0], y, centre[:, 2]], dim=-1)


def project_boxes_per_view(
    centre: Float[Tensor, "V N 3"],
    size: Float[Tensor, "N 3"],
    yaw: Float[Tensor, "V N"],
    aligned_to_view: Float[Tensor, "V 4 4"],
    intrinsics: Float[Tensor, "3 3"],
    image_size: tuple[int, int],
    near: float,
) -> tuple[Float[Tensor, "V N 4"], Bool[Tensor, "V N"]]:
    """2D boxes of boxes whose pose differs per view (view ``v`` sees box ``n`` at
    ``centre[v, n]``, ``yaw[v, n]``, in the target's aligned frame); edges clipped at ``near``
    metres, boxes clipped to the image (:func:`vsrd.geometry.projected_box_2d`)."""
    corners = box_corners(centre, size[None].expand_as(centre), yaw)
    rotation, translation = aligned_to_view[:, None, :3, :3], aligned_to_view[:, None, :3, 3]
    in_view = corners @ rotation.transpose(-1, -2) + translation[:, :, None, :]
    per_box_intrinsics = intrinsics.expand(*in_view.shape[:2], 3, 3)
    return projected_box_2d(in_view, per_box_intrinsics, image_size, near=near)


class MotionParameters(nn.Module):
    """Speed and yaw rate of ``N`` boxes as raw learnable parameters, and which boxes move.

    Decoding: ``v = max_speed tanh(raw_speed)``, ``omega = max_yaw_rate tanh(raw_yaw_rate)``,
    both multiplied by the ``moving`` flags (a buffer): static boxes never move, whatever the
    optimiser does. Parameters: ``speed``, ``yaw_rate``.
    """

    moving: Tensor

    def __init__(
        self,
        moving: Bool[Tensor, " N"],
        max_speed: float,
        max_yaw_rate: float,
        initial_speed: Float[Tensor, " N"] | None = None,
        initial_yaw_rate: Float[Tensor, " N"] | None = None,
        use_yaw_rate: bool = True,
        camera_height: float = 1.55,
    ) -> None:
        super().__init__()
        count = moving.shape[0]
        self.max_speed, self.max_yaw_rate, self.use_yaw_rate = max_speed, max_yaw_rate, use_yaw_rate
        self.camera_height = camera_height
        """Moving boxes rest on the ground this far below the camera (metres)."""
        self.register_buffer("moving", moving.clone())

        def raw(value: Tensor | None, bound: float) -> Tensor:
            if value is None:
                return torch.zeros(count)
            return torch.atanh((value.detach().float() / bound).clamp(-0.999, 0.999))

        self.speed = nn.Parameter(raw(initial_speed, max_speed))
        self.yaw_rate = nn.Parameter(raw(initial_yaw_rate, max_yaw_rate))

    def decode(self) -> tuple[Float[Tensor, " N"], Float[Tensor, " N"]]:
        """``(speed m/s, yaw rate rad/s)``; zero for static boxes."""
        flags = self.moving.to(self.speed.dtype)
        speed = self.max_speed * torch.tanh(self.speed) * flags
        yaw_rate = self.max_yaw_rate * torch.tanh(self.yaw_rate) * flags
        if not self.use_yaw_rate:
            yaw_rate = yaw_rate * 0.0
        return speed, yaw_rate


def boxes_at_views(
    centre: Float[Tensor, "N 3"],
    size: Float[Tensor, "N 3"],
    yaw: Float[Tensor, " N"],
    speed: Float[Tensor, " N"],
    yaw_rate: Float[Tensor, " N"],
    moving: Bool[Tensor, " N"],
    dt: Float[Tensor, " V"],
    camera_height: float,
) -> tuple[Float[Tensor, "V N 3"], Float[Tensor, "V N"]]:
    """The one place where per-view boxes come from the box parameters: moving boxes put on the
    ground (:func:`on_ground`) and moved by CTRV over each view's ``dt`` (:func:`ctrv_poses`);
    static boxes are the same in every view. Returns per-view centres and yaws (size is shared).
    """
    grounded = on_ground(centre, size, moving, camera_height)
    return ctrv_poses(grounded, yaw, speed, yaw_rate, dt)


def ray_box_poses(
    view_centre: Float[Tensor, "V N 3"],
    view_yaw: Float[Tensor, "V N"],
    ray_views: Int64[Tensor, " R"],
) -> RayBoxPoses:
    """Per-ray box poses for the renderer: ray ``r`` of view ``ray_views[r]`` sees the boxes
    where they are at that view's time."""
    yaw = view_yaw[ray_views]
    return RayBoxPoses(view_centre[ray_views], torch.stack([torch.cos(yaw), torch.sin(yaw)], -1))


def view_offsets(times: list[float] | np.ndarray, target_time: float) -> Float[Tensor, " V"]:
    """``t_view - t_target`` in seconds (float32), from a sequence's timestamps."""
    return torch.tensor(np.asarray(times, dtype=np.float64) - target_time, dtype=torch.float32)


def travel_forward(
    yaw: Float[Tensor, " N"], speed: Float[Tensor, " N"]
) -> tuple[Float[Tensor, " N"], Float[Tensor, " N"]]:
    """The same motion with the heading along the direction of travel: a negative speed turns
    the box by pi (a box is symmetric under a half turn) and becomes positive.

    Example:
        >>> yaw, speed = travel_forward(torch.tensor([0.0]), torch.tensor([-3.0]))
        >>> round(abs(float(yaw)), 4), float(speed)
        (3.1416, 3.0)
    """
    backwards = speed < 0
    turned = torch.where(backwards, yaw + torch.pi, yaw)
    turned = torch.atan2(torch.sin(turned), torch.cos(turned))
    return turned, speed.abs()


@dataclass
class MotionStart:
    """Per box: the chosen start of the main optimisation and the evidence for the choice.

    Attributes:
        centre, size, yaw: the chosen hypothesis's box at the target time (aligned frame).
        speed, yaw_rate: its motion (0 for static boxes), m/s and rad/s.
        moving: whether the moving hypothesis was chosen.
        static_loss, moving_loss: per-box projection loss of each hypothesis (pixels-ish).
    """

    centre: Tensor
    size: Tensor
    yaw: Tensor
    speed: Tensor
    yaw_rate: Tensor
    moving: Tensor
    static_loss: Tensor
    moving_loss: Tensor


def select_moving(
    static_loss: Float[Tensor, " N"],
    moving_loss: Float[Tensor, " N"],
    speed: Float[Tensor, " N"],
    config: MotionConfig,
) -> Bool[Tensor, " N"]:
    """The decision rule: moving where the moving hypothesis explains the mask boxes clearly
    better (``moving_loss < loss_ratio * static_loss`` and ``static_loss - moving_loss >
    min_loss_gain``) and its speed exceeds ``min_speed``.

    Example:
        >>> select_moving(torch.tensor([4.0, 4.0, 4.0, 1.0]), torch.tensor([1.0, 3.9, 1.0, 0.2]),
        ...               torch.tensor([8.0, 8.0, 0.2, 8.0]), MotionConfig()).tolist()
        [True, False, False, False]
    """
    clearly_better = (moving_loss < config.loss_ratio * static_loss) & (
        static_loss - moving_loss > config.min_loss_gain
    )
    return clearly_better & (speed.abs() > config.min_speed)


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
) -> tuple[Tensor, Tensor, Tensor, Tensor, Tensor, Float[Tensor, " N"]]:
    """Fit every box as a moving car on the ground to the multi-view projection loss alone.

    ``yaw_hypotheses`` yaws per box (spread over [0, pi) from ``yaw``), all boxes of all
    hypotheses one batched Adam run of ``search_steps`` (box ``n`` against mask column ``n``,
    already matched), speed and yaw rate from 0; per box the hypothesis with the lowest loss wins.

    Returns:
        ``(centre, size, yaw, speed, yaw_rate, loss)`` of the winners at the target time, the
        centre on the ground, detached; ``loss`` per box.
    """
    num_boxes, hypotheses = centre.shape[0], max(config.yaw_hypotheses, 1)
    if num_boxes == 0:
        empty = centre.new_zeros(0)
        return centre, size, yaw, empty, empty, empty
    offsets = torch.arange(hypotheses, dtype=centre.dtype) * (torch.pi / hypotheses)
    all_yaw = (yaw[None, :] + offsets[:, None]).reshape(-1)
    count = num_boxes * hypotheses
    boxes = BoxParameters(
        count, location_range, half_size_range, centre.detach().repeat(hypotheses, 1),
        size.detach().repeat(hypotheses, 1), all_yaw.detach(),
    ).to(centre.device)
    motion = MotionParameters(
        torch.ones(count, dtype=torch.bool), config.max_speed, config.max_yaw_rate,
        use_yaw_rate=config.use_yaw_rate,
    ).to(centre.device)
    optimizer = torch.optim.Adam([*boxes.parameters(), *motion.parameters()], lr=config.search_lr)
    targets = mask_boxes.repeat(1, hypotheses, 1)
    visible = mask_visible.repeat(1, hypotheses)
    moving = torch.ones(count, dtype=torch.bool, device=centre.device)

    def decoded() -> tuple[Tensor, ...]:
        box_centre, box_size, box_yaw = boxes.decode()
        speed, yaw_rate = motion.decode()
        view_centre, view_yaw = boxes_at_views(
            box_centre, box_size, box_yaw, speed, yaw_rate, moving, dt, config.camera_height
        )
        return box_centre, box_size, box_yaw, speed, yaw_rate, view_centre, view_yaw

    def per_box_loss() -> Tensor:
        _, box_size, _, _, _, view_centre, view_yaw = decoded()
        projected, _ = project_boxes_per_view(
            view_centre, box_size, view_yaw, aligned_to_view, intrinsics, image_size, near
        )
        return projection_loss_per_instance(
            projected, targets, visible, huber_weight=huber_weight, diou_weight=diou_weight
        )

    for _ in range(config.search_steps):
        loss = per_box_loss()
        optimizer.zero_grad(set_to_none=True)
        loss.sum().backward()
        optimizer.step()
    with torch.no_grad():
        final = per_box_loss().reshape(hypotheses, num_boxes)
        best_loss, best = final.min(dim=0)
        index = best * num_boxes + torch.arange(num_boxes, device=best.device)
        box_centre, box_size, box_yaw, speed, yaw_rate, *_ = decoded()
        grounded = on_ground(box_centre, box_size, moving, config.camera_height)
        return (grounded[index], box_size[index], box_yaw[index], speed[index],
                yaw_rate[index], best_loss)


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
) -> Float[Tensor, " N"]:
    """Per-box projection loss of static boxes (box ``n`` against mask column ``n``)."""
    with torch.no_grad():
        projected, _ = project_boxes(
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
) -> MotionStart:
    """Per box, the static ``(centre, size, yaw)`` or the moving ``(centre, size, yaw, speed,
    yaw_rate)`` hypothesis by :func:`select_moving`."""
    centre_m, size_m, yaw_m, speed, yaw_rate = moving
    flags = select_moving(static_loss, moving_loss, speed, config)
    pick = lambda m, s: torch.where(flags.reshape(-1, *[1] * (m.dim() - 1)), m, s)  # noqa: E731
    zero = torch.zeros_like(speed)
    return MotionStart(
        centre=pick(centre_m, static[0]), size=pick(size_m, static[1]), yaw=pick(yaw_m, static[2]),
        speed=torch.where(flags, speed, zero), yaw_rate=torch.where(flags, yaw_rate, zero),
        moving=flags, static_loss=static_loss, moving_loss=moving_loss,
    )


def motion_start(
    start: tuple[Tensor, Tensor, Tensor],
    views,
    config,
    start_is_static_fit: bool,
) -> tuple[tuple[Tensor, Tensor, Tensor], MotionParameters]:
    """The motion model's start of one target (CPU): decide static or moving per box and give
    the moving boxes their fitted start.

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
    init = config.fast.initialisation if config.fast is not None else _default_initialisation()
    dtype = views.mask_boxes.dtype
    single = tuple(value.to(dtype) for value in boxes_from_mask_boxes(
        views.mask_boxes[0].double(), views.intrinsics.double(), views.aligned_to_camera.double(),
        views.image_size, init,
    ))
    projection = dict(near=config.optim.projection_near, huber_weight=config.losses.huber_weight,
                      diou_weight=config.losses.diou_weight)
    geometry = (views.mask_boxes, views.mask_visible, views.aligned_to_view, views.intrinsics,
                views.image_size)
    static = tuple(start)
    if not start_is_static_fit:
        static = refine_by_projection(
            *single, *geometry, config.boxes.location_range, config.boxes.half_size_range,
            config=init, **projection,
        )
    static_loss = static_projection_loss(*static, *geometry, **projection)
    *moving, moving_loss = fit_moving_hypothesis(
        *single, *geometry, views.timestamps.to(dtype), config.boxes.location_range,
        config.boxes.half_size_range, config=motion, **projection,
    )
    chosen = choose_motion(static, static_loss, tuple(moving), moving_loss, motion)
    flags = chosen.moving
    keep = lambda new, old: torch.where(  # noqa: E731
        flags.reshape(-1, *[1] * (new.dim() - 1)), new, old.to(new.dtype))
    new_start = (keep(chosen.centre, start[0]), keep(chosen.size, start[1]),
                 keep(chosen.yaw, start[2]))
    parameters = MotionParameters(
        flags, motion.max_speed, motion.max_yaw_rate, initial_speed=chosen.speed,
        initial_yaw_rate=chosen.yaw_rate, use_yaw_rate=motion.use_yaw_rate,
        camera_height=motion.camera_height,
    )
    return tuple(value.detach() for value in new_start), parameters


def _default_initialisation():
    from vsrd.autolabel.config import InitialisationConfig

    return InitialisationConfig()


def boxes_of_scene(
    boxes: BoxParameters, motion: MotionParameters, dt: Float[Tensor, " V"]
) -> tuple[Float[Tensor, "V N 3"], Float[Tensor, "N 3"], Float[Tensor, "V N"]]:
    """The motion component of the loop: ``(centre, size, yaw)`` of a scene's boxes at each
    view's time (:func:`boxes_at_views`), differentiable in boxes and motion."""
    centre, size, yaw = boxes.decode()
    speed, yaw_rate = motion.decode()
    view_centre, view_yaw = boxes_at_views(centre, size, yaw, speed, yaw_rate, motion.moving,
                                           dt.to(centre.dtype), motion.camera_height)
    return view_centre, size, view_yaw


@dataclass
class FinalMotion:
    """The optimised motion of a target's boxes, as the outputs report it (numpy, CPU).

    ``centre`` (N, 3) at the target time, moving boxes on the ground; ``yaw`` (N,) with a moving
    box's heading along its direction of travel; ``speed`` (N,) >= 0 m/s; ``yaw_rate`` (N,)
    rad/s; ``moving`` (N,) bool. Aligned frame.
    """

    centre: np.ndarray
    yaw: np.ndarray
    speed: np.ndarray
    yaw_rate: np.ndarray
    moving: np.ndarray


def final_motion(boxes: BoxParameters, motion: MotionParameters) -> FinalMotion:
    """Read the optimised boxes and motion out of a scene (no gradient)."""
    with torch.no_grad():
        centre, size, yaw = boxes.decode()
        speed, yaw_rate = motion.decode()
        grounded = on_ground(centre, size, motion.moving, motion.camera_height)
        forward_yaw, forward_speed = travel_forward(yaw, speed)
        as_numpy = lambda t: t.detach().cpu().double().numpy()  # noqa: E731
        return FinalMotion(as_numpy(grounded), as_numpy(forward_yaw), as_numpy(forward_speed),
                           as_numpy(yaw_rate), motion.moving.cpu().numpy().astype(bool))


def poses_at_times(
    centre: np.ndarray, yaw: np.ndarray, speed: np.ndarray, yaw_rate: np.ndarray,
    dt: Float[Tensor, " V"] | np.ndarray,
) -> tuple[Float[Tensor, "V N 3"], Float[Tensor, "V N"]]:
    """Per-view centres and yaws (float64) of optimised boxes (numpy, aligned frame) after
    ``dt`` seconds each: the outputs' side of :func:`ctrv_poses` (labels, scores, tracks)."""
    as_tensor = lambda a: torch.as_tensor(np.asarray(a), dtype=torch.float64)  # noqa: E731
    return ctrv_poses(as_tensor(centre), as_tensor(yaw), as_tensor(speed), as_tensor(yaw_rate),
                      as_tensor(dt))

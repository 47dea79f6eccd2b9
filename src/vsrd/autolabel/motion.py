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

Static or moving is decided from the masks alone (:mod:`vsrd.autolabel.motion_decision`).

Every function here is pure (or a small ``nn.Module`` of raw parameters); nothing reads ground
truth.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from jaxtyping import Bool, Float, Int64
from torch import Tensor, nn

from vsrd.autolabel.fields import BoxParameters
from vsrd.autolabel.scene import RayBoxPoses
from vsrd.geometry import box_corners, points_in_views, projected_box_2d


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
    in_view = points_in_views(corners, aligned_to_view)
    per_box_intrinsics = intrinsics.expand(*in_view.shape[:2], 3, 3)
    return projected_box_2d(in_view, per_box_intrinsics, image_size, near=near)


class MotionParameters(nn.Module):
    """Speed and yaw rate of ``N`` boxes as raw learnable parameters, and which boxes move.

    Decoding: ``v = max_speed tanh(raw_speed)``, ``omega = max_yaw_rate tanh(raw_yaw_rate)``,
    both multiplied by the ``moving`` flags (a buffer): static boxes never move, whatever the
    optimiser does; the yaw rate is also multiplied by the ``turning`` flags (a buffer, all
    True unless given): a box not turning drives straight. With ``max_curvature`` > 0 (1/m) the
    turn is a curvature instead, ``omega = v max_curvature tanh(raw_yaw_rate)``: a car cannot
    turn in place, its yaw rate is bounded by its speed over its smallest turning radius
    (``1 / max_curvature``) and ``max_yaw_rate`` is not used. Parameters: ``speed``,
    ``yaw_rate`` (raw; the raw curvature with ``max_curvature``).
    """

    moving: Tensor
    turning: Tensor

    def __init__(
        self,
        moving: Bool[Tensor, " N"],
        max_speed: float,
        max_yaw_rate: float,
        initial_speed: Float[Tensor, " N"] | None = None,
        initial_yaw_rate: Float[Tensor, " N"] | None = None,
        use_yaw_rate: bool = True,
        camera_height: float = 1.55,
        max_curvature: float = 0.0,
        turning: Bool[Tensor, " N"] | None = None,
    ) -> None:
        super().__init__()
        count = moving.shape[0]
        self.max_speed, self.max_yaw_rate, self.use_yaw_rate = max_speed, max_yaw_rate, use_yaw_rate
        self.max_curvature = max_curvature
        """Smallest turning radius's inverse (1/m); 0: the yaw rate is bounded by itself."""
        self.camera_height = camera_height
        """Moving boxes rest on the ground this far below the camera (metres)."""
        self.register_buffer("moving", moving.clone())
        self.register_buffer("turning", torch.ones_like(moving) if turning is None
                             else turning.to(moving.device, torch.bool).clone())

        def raw(value: Tensor | None, bound: float) -> Tensor:
            if value is None:
                return torch.zeros(count)
            return torch.atanh((value.detach().float() / bound).clamp(-0.999, 0.999))

        self.speed = nn.Parameter(raw(initial_speed, max_speed))
        if max_curvature > 0:
            curvature = None
            if initial_yaw_rate is not None:
                speed = initial_speed if initial_speed is not None else torch.zeros(count)
                speed = speed.detach().float()
                safe = torch.where(speed.abs() > 1e-6, speed, torch.ones_like(speed))
                curvature = torch.where(speed.abs() > 1e-6,
                                        initial_yaw_rate.detach().float() / safe,
                                        torch.zeros_like(speed))
            self.yaw_rate = nn.Parameter(raw(curvature, max_curvature))
        else:
            self.yaw_rate = nn.Parameter(raw(initial_yaw_rate, max_yaw_rate))

    def decode(self) -> tuple[Float[Tensor, " N"], Float[Tensor, " N"]]:
        """``(speed m/s, yaw rate rad/s)``; zero for static boxes."""
        flags = self.moving.to(self.speed.dtype)
        speed = self.max_speed * torch.tanh(self.speed) * flags
        if self.max_curvature > 0:
            yaw_rate = speed * (self.max_curvature * torch.tanh(self.yaw_rate))
        else:
            yaw_rate = self.max_yaw_rate * torch.tanh(self.yaw_rate) * flags
        yaw_rate = yaw_rate * self.turning.to(yaw_rate.dtype)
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

"""Small per-view pose corrections optimised with the boxes (``RobustConfig.pose_correction``).

Odometry or SfM poses are off by a few centimetres and a fraction of a degree per frame; a
box fitted to 16 views through those poses is pulled by each view's error. Each *source* view
``v`` gets a rigid correction ``C_v`` (axis-angle ``w_v``, translation ``t_v``, both zero at
the start) applied in that view's camera frame::

    aligned_to_view'[v] = C_v @ aligned_to_view[v],   C_v = [exp([w_v]x) | t_v]

so every projection of a box into the view and every ray cast from it sees the corrected pose.
The target view (view 0) never moves: it fixes the gauge, and the labels live in its camera.
The parameters are kept in units of the expected noise (``w = sigma_r p_r``, ``t = sigma_t p_t``)
and the penalty is ``weight sum_v (|p_r,v|^2 + |p_t,v|^2) / V``: a Gaussian prior with those
sigmas, each view's share as large as its share of the mean data terms, so clean poses stay put.

Frames: the view's camera frame (x right, y down, z forward); metres, radians.
"""

from __future__ import annotations

import dataclasses
import math

import torch
from jaxtyping import Float
from torch import Tensor, nn

from vsrd.autolabel.config import RobustConfig
from vsrd.autolabel.views import TargetViews


def axis_angle_matrix(rotation: Float[Tensor, "V 3"]) -> Float[Tensor, "V 3 3"]:
    """Rodrigues' formula ``I + a K + b K^2`` (``K = [w]x``, ``a = sin t / t``,
    ``b = (1 - cos t) / t^2``, ``t = |w|``), with the Taylor series of ``a`` and ``b`` below
    ``t = 1e-2`` so the value and gradient are exact and finite at zero.

    >>> axis_angle_matrix(torch.tensor([[0.0, 0.0, math.pi / 2]])).round(decimals=6)[0, 0]
    tensor([ 0., -1.,  0.])
    """
    x, y, z = rotation.unbind(-1)
    zero = torch.zeros_like(x)
    skew = torch.stack([zero, -z, y, z, zero, -x, -y, x, zero], dim=-1).reshape(-1, 3, 3)
    squared = (rotation * rotation).sum(-1)
    small = squared < 1e-4
    theta = torch.sqrt(torch.where(small, torch.ones_like(squared), squared))
    a = torch.where(small, 1 - squared / 6 + squared**2 / 120, torch.sin(theta) / theta)
    b = torch.where(small, 0.5 - squared / 24 + squared**2 / 720,
                    (1 - torch.cos(theta)) / torch.where(small, torch.ones_like(squared), squared))
    eye = torch.eye(3, dtype=rotation.dtype, device=rotation.device)
    return eye + a[:, None, None] * skew + b[:, None, None] * (skew @ skew)


def rigid_inverse(transform: Float[Tensor, "V 4 4"]) -> Float[Tensor, "V 4 4"]:
    """``[R | t]^-1 = [R^T | -R^T t]`` (differentiable, exact for rigid transforms)."""
    rotation = transform[:, :3, :3].transpose(1, 2)
    translation = -(rotation @ transform[:, :3, 3:])
    bottom = transform[:, 3:, :]
    return torch.cat([torch.cat([rotation, translation], dim=2), bottom], dim=1)


class PoseCorrections(nn.Module):
    """One rigid correction per view, view 0 (the target) held at the identity.

    Args:
        num_views: ``V``, the optimisation views (target first).
        sigma_translation: metres per unit of the translation parameters (the expected noise).
        sigma_rotation_deg: degrees per unit of the rotation parameters.
    """

    def __init__(self, num_views: int, sigma_translation: float, sigma_rotation_deg: float) -> None:
        super().__init__()
        if sigma_translation <= 0 or sigma_rotation_deg <= 0:
            raise ValueError("the pose correction sigmas must be positive")
        self.rotation = nn.Parameter(torch.zeros(num_views, 3))
        self.translation = nn.Parameter(torch.zeros(num_views, 3))
        free = torch.ones(num_views, 1)
        free[0] = 0.0
        self.register_buffer("free", free, persistent=False)
        self.sigma_translation = sigma_translation
        self.sigma_rotation = math.radians(sigma_rotation_deg)

    def axis_angle(self) -> Float[Tensor, "V 3"]:
        """The views' rotation corrections (radians, axis-angle; zero for view 0)."""
        return self.rotation * self.free * self.sigma_rotation

    def shift(self) -> Float[Tensor, "V 3"]:
        """The views' translation corrections (metres, view camera frame; zero for view 0)."""
        return self.translation * self.free * self.sigma_translation

    def matrices(self) -> Float[Tensor, "V 4 4"]:
        """``C_v`` as (V, 4, 4) rigid transforms of each view's camera frame."""
        top = torch.cat([axis_angle_matrix(self.axis_angle()), self.shift()[:, :, None]], dim=2)
        bottom = top.new_tensor([0.0, 0.0, 0.0, 1.0]).expand(top.shape[0], 1, 4)
        return torch.cat([top, bottom], dim=1)

    def corrected(self, views: TargetViews) -> TargetViews:
        """``views`` with ``aligned_to_view`` replaced by ``C_v @ aligned_to_view`` (with the
        graph to the corrections)."""
        return dataclasses.replace(views, aligned_to_view=self.matrices() @ views.aligned_to_view)

    def penalty(self) -> Float[Tensor, ""]:
        """``sum_v (|p_r,v|^2 + |p_t,v|^2) / V`` of the parameters in sigma units."""
        free = self.free
        squares = ((self.rotation * free) ** 2).sum() + ((self.translation * free) ** 2).sum()
        return squares / self.rotation.shape[0]

    def record(self, frames: tuple[int, ...]) -> dict[str, dict[str, list[float]]]:
        """Per source frame: ``translation_m`` (3,) and ``rotation_deg`` (3, axis-angle), view
        camera frame, for the target record."""
        with torch.no_grad():
            shift = self.shift().cpu().double()
            turn = torch.rad2deg(self.axis_angle().cpu().double())
        return {str(frame): {"translation_m": shift[v].tolist(), "rotation_deg": turn[v].tolist()}
                for v, frame in enumerate(frames) if v > 0}


def pose_corrections(views: TargetViews, robust: RobustConfig) -> PoseCorrections | None:
    """The corrections of a target's optimisation views, or None with the option off."""
    if not robust.pose_correction:
        return None
    return PoseCorrections(len(views.frames), robust.pose_correction_sigma_translation,
                           robust.pose_correction_sigma_rotation_deg)


def correction_matrix(entry: dict[str, list[float]]) -> Float[Tensor, "4 4"]:
    """A record entry of :meth:`PoseCorrections.record` as a (4, 4) float64 transform."""
    rotation = torch.deg2rad(torch.tensor([entry["rotation_deg"]], dtype=torch.float64))
    matrix = torch.eye(4, dtype=torch.float64)
    matrix[:3, :3] = axis_angle_matrix(rotation)[0]
    matrix[:3, 3] = torch.tensor(entry["translation_m"], dtype=torch.float64)
    return matrix


def with_corrections(
    views: TargetViews, corrections: dict[str, dict[str, list[float]]] | None
) -> TargetViews:
    """``views`` (e.g. a group's frames) with the corrected pose of every frame that was an
    optimisation view (``corrections`` from the record, by frame); the others as they are."""
    if not corrections or not any(str(frame) in corrections for frame in views.frames):
        return views
    transforms = views.aligned_to_view.clone()
    for v, frame in enumerate(views.frames):
        if str(frame) in corrections:
            matrix = correction_matrix(corrections[str(frame)]).to(transforms)
            transforms[v] = matrix @ transforms[v]
    return dataclasses.replace(views, aligned_to_view=transforms)

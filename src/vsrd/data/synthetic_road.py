"""The synthetic street's road: centreline, road coordinates, rigid transforms and stuff classes.

Convention: KITTI-360 world frame, z up, metres, radians. The ground is the plane ``z = 0``.
The road is described in *road coordinates* ``(s, d)``: ``s`` = arc length along the road
centreline, ``d`` = signed lateral offset, positive to the left of the driving direction.
"""

from __future__ import annotations

import math

import numpy as np
from jaxtyping import Float

# KITTI-360 semantic ids (labels.py "id") of the stuff classes the generator draws.
SEMANTIC_ROAD = 7
SEMANTIC_SIDEWALK = 8
SEMANTIC_BUILDING = 11
SEMANTIC_WALL = 12
SEMANTIC_POLE = 17
SEMANTIC_VEGETATION = 21
SEMANTIC_TERRAIN = 22
SEMANTIC_SKY = 23


class Road:
    """A gently curving road: centreline ``y = a (1 - cos(2 pi x / P + phi)) - a (1 - cos phi)``.

    Arc length ``s`` is tabulated on a fine x grid, so road coordinates ``(s, d)`` map to world
    ``(x, y)`` exactly up to the table's interpolation (centimetres).
    """

    _STEP = 0.05

    def __init__(self, amplitude: float, period: float, phase: float, s_min: float, s_max: float):
        self.amplitude, self.period, self.phase = amplitude, period, phase
        x = np.arange(s_min - 10.0, s_max * 1.2 + 10.0, self._STEP)
        slope = self.slope(x)
        increments = np.sqrt(1.0 + slope**2) * self._STEP
        s = np.concatenate([[0.0], np.cumsum(0.5 * (increments[1:] + increments[:-1]))])
        s -= np.interp(0.0, x, s)
        self._x, self._s = x, s

    def lateral_curve(self, x: np.ndarray | float) -> np.ndarray:
        """Centreline y at world x (m)."""
        angle = 2 * math.pi * np.asarray(x, dtype=float) / self.period + self.phase
        return np.asarray(self.amplitude * ((1 - np.cos(angle)) - (1 - math.cos(self.phase))))

    def slope(self, x: np.ndarray | float) -> np.ndarray:
        """dy/dx of the centreline."""
        angle = 2 * math.pi * np.asarray(x, dtype=float) / self.period + self.phase
        return np.asarray(self.amplitude * 2 * math.pi / self.period * np.sin(angle))

    def heading(self, s: np.ndarray | float) -> np.ndarray:
        """Direction of travel (radians about world z) at arc length ``s``."""
        return np.asarray(np.arctan(self.slope(np.interp(s, self._s, self._x))))

    def to_world(self, s: np.ndarray | float, d: np.ndarray | float) -> np.ndarray:
        """World (x, y) of road coordinates; shape (..., 2)."""
        x = np.asarray(np.interp(s, self._s, self._x))
        heading = np.arctan(self.slope(x))
        centre = np.stack([x, self.lateral_curve(x)], axis=-1)
        left = np.stack([-np.sin(heading), np.cos(heading)], axis=-1)
        return centre + np.asarray(d, dtype=float)[..., None] * left

    def to_road(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Approximate road coordinates ``(s, d)`` of world points (..., 2); exact on a straight road,
        second order in the curvature otherwise (millimetres here): used for ground shading only."""
        x, y = xy[..., 0], xy[..., 1]
        slope = self.slope(x)
        norm = np.sqrt(1.0 + slope**2)
        d = np.asarray((y - self.lateral_curve(x)) / norm)
        s = np.asarray(np.interp(x, self._x, self._s) - d * slope / norm)
        return s, d


def rotation_z(angle: float) -> Float[np.ndarray, "3 3"]:
    """(3, 3) rotation about world z by ``angle`` radians."""
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def rigid(rotation: Float[np.ndarray, "3 3"], translation: Float[np.ndarray, "3"]) -> Float[np.ndarray, "4 4"]:
    """(4, 4) rigid transform from a rotation and a translation."""
    transform = np.eye(4)
    transform[:3, :3] = rotation
    transform[:3, 3] = translation
    return transform


CAMERA_IN_VEHICLE = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
"""Rotation of the rectified cam0 (x right, y down, z forward) in a vehicle frame (x forward,
y left, z up): its columns are the camera axes."""


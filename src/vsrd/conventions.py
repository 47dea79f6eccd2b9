"""The project's conventions, stated once. Tests in ``tests/test_conventions.py`` pin each of them.

Camera frame
    Rectified cam0, OpenCV/KITTI: x right, y down, z forward. Metres. A pixel centre sits at
    integer coordinates: ``u = fx * x / z + cx``, ``v = fy * y / z + cy``.

World frame (KITTI-360)
    z up. ``cam_to_world`` (4x4) maps homogeneous camera points to world points.

Box
    ``centre`` (3,) in metres, ``size`` = (length, height, width) along the box's local (x, y, z),
    ``yaw`` in radians about the camera y axis with KITTI's
    ``R_y(yaw) = [[cos, 0, sin], [0, 1, 0], [-sin, 0, cos]]``. Heading = local +x, which points
    along ``(cos yaw, 0, -sin yaw)`` in the camera frame: yaw 0 faces right (+x), yaw -pi/2 faces
    forward (+z), yaw +pi/2 faces the camera.

Corner order (8 corners, local signs of x, y, z times half-size)
    0..3: bottom face (local +y, i.e. towards the ground), 4..7: top face; within a face:
    (+x,+z), (+x,-z), (-x,-z), (-x,+z). Corners 0, 1, 4, 5 form the front (heading) face.

KITTI label
    15 columns ``type trunc occ alpha x1 y1 x2 y2 h w l x y z ry`` (+ ``score`` for predictions).
    Location = bottom-face centre = centre + (0, h/2, 0). ``alpha = ry - atan2(x, z)`` of the
    location, wrapped to (-pi, pi].

Gravity-aligned (optimisation) frame of a target
    The target camera rotated by the smallest rotation that makes its y axis parallel to gravity
    (world -z). For a camera without roll this is exactly a rotation about the camera's x axis;
    boxes there are yaw-only.
"""

from __future__ import annotations

import math

CORNER_SIGNS: tuple[tuple[int, int, int], ...] = (
    (+1, +1, +1),
    (+1, +1, -1),
    (-1, +1, -1),
    (-1, +1, +1),
    (+1, -1, +1),
    (+1, -1, -1),
    (-1, -1, -1),
    (-1, -1, +1),
)
"""Local (x, y, z) signs of the 8 box corners; y = +1 is the bottom face (camera y points down)."""

BOX_EDGES: tuple[tuple[int, int], ...] = (
    (0, 1), (1, 2), (2, 3), (3, 0),  # bottom face
    (4, 5), (5, 6), (6, 7), (7, 4),  # top face
    (0, 4), (1, 5), (2, 6), (3, 7),  # vertical edges
)
"""The 12 edges of a box as pairs of corner indices."""

FRONT_CORNERS: tuple[int, ...] = (0, 1, 5, 4)
"""Corners of the face the heading (local +x) points out of, in drawing order."""

GRAVITY_WORLD: tuple[float, float, float] = (0.0, 0.0, -1.0)
"""Direction of gravity in the KITTI-360 world frame (z up)."""

CAR = "Car"
"""The one class vsrd labels and evaluates."""

KITTI360_CAR_SEMANTIC_ID = 26
"""semanticId of a car in KITTI-360 2D instance maps (value = semanticId * 1000 + instanceId)."""

KITTI360_CAR_KITTI_ID = 13
"""The id KITTI-360's 3D box XML stores in ``semanticId`` for cars (its kittiId, not 26)."""

INSTANCE_ID_FACTOR = 1000
"""KITTI-360 instance map value = semanticId * INSTANCE_ID_FACTOR + instanceId."""


def wrap_angle(angle: float) -> float:
    """Wrap an angle in radians to (-pi, pi]."""
    wrapped = math.atan2(math.sin(angle), math.cos(angle))
    return math.pi if wrapped == -math.pi else wrapped

"""Procedural car shapes and the cars of the synthetic street.

Car meshes are built in the KITTI-360 box frame: local x = heading (length), local y = left
(width), local z = up (height), origin at the centre of the mesh's tight box. Metres.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import trimesh

from vsrd.conventions import INSTANCE_ID_FACTOR, KITTI360_CAR_SEMANTIC_ID
from vsrd.data.synthetic_road import rigid

@dataclass(frozen=True)
class BodyType:
    """Size ranges and side-profile proportions of one kind of car (metres, fractions of size).

    Attributes:
        name: e.g. ``"sedan"``.
        length, width, height: (min, max) of the tight box, metres.
        belt_fraction: height of the body's top edge (window line) as a fraction of the height.
        cabin_base: (rear, front) x of the cabin's base, as fractions of the length from the centre.
        cabin_roof: (rear, front) x of the roof, fractions of the length from the centre.
        roof_width_fraction: roof width as a fraction of the body width (the cabin tapers).
        wheel_radius: (min, max) wheel radius, metres.
        hood_drop_fraction: how far the front top edge drops below the belt line, fraction of height.
    """

    name: str
    length: tuple[float, float]
    width: tuple[float, float]
    height: tuple[float, float]
    belt_fraction: float
    cabin_base: tuple[float, float]
    cabin_roof: tuple[float, float]
    roof_width_fraction: float
    wheel_radius: tuple[float, float]
    hood_drop_fraction: float


@dataclass(frozen=True)
class CarGeometry:
    """Proportions every body type shares (metres unless stated)."""

    clearance_fraction: float = 0.55
    """Underbody height as a fraction of the wheel radius."""
    bumper_rise: tuple[float, float] = (0.18, 0.2)
    """(rear, front) height of the bumper's lower edge above the underbody."""
    underbody_chamfer: float = 0.35
    """Length over which the underbody rises to the bumpers."""
    bonnet_chamfer: float = 0.4
    """Length over which the front top edge drops from the belt line to the bonnet."""
    tail_chamfer: tuple[float, float] = (0.15, 0.08)
    """(length, drop) of the rounded rear top edge."""
    cabin_base_width_fraction: float = 0.94
    """Width of the cabin's base as a fraction of the body width."""
    cabin_overlap: float = 0.02
    """The cabin's base sits this far inside the body (no gap at the belt line)."""
    tyre_width: float = 0.22
    """Tyre width."""
    tyre_inset: float = 0.03
    """Gap between a tyre's outer face and the body side."""
    axle_overhang: tuple[float, float] = (0.45, 0.17)
    """The front axle sits max(wheel radius + a, b * length) behind the front; the rear axle the
    same plus :attr:`rear_axle_shift` ahead of the rear."""
    rear_axle_shift: float = 0.05
    """Extra rear overhang."""
    wheel_sections: int = 20
    """Polygon sides of a wheel."""
    roof_normal_z: float = 0.9
    """Cabin faces whose normal's z exceeds this are roof (paint); the others are windows."""


BODY_TYPES: tuple[BodyType, ...] = (
    BodyType("sedan", (4.3, 4.9), (1.74, 1.86), (1.38, 1.50), 0.60, (-0.34, 0.20), (-0.22, 0.05), 0.80, (0.31, 0.34), 0.10),
    BodyType("hatchback", (3.7, 4.3), (1.66, 1.80), (1.42, 1.55), 0.58, (-0.46, 0.18), (-0.42, 0.02), 0.82, (0.29, 0.32), 0.10),
    BodyType("wagon", (4.5, 5.0), (1.76, 1.88), (1.45, 1.56), 0.58, (-0.46, 0.18), (-0.45, 0.04), 0.82, (0.31, 0.34), 0.10),
    BodyType("suv", (4.3, 4.9), (1.80, 1.96), (1.62, 1.82), 0.60, (-0.45, 0.20), (-0.43, 0.06), 0.84, (0.35, 0.39), 0.08),
    BodyType("van", (4.8, 5.4), (1.90, 2.02), (1.85, 2.10), 0.50, (-0.49, 0.34), (-0.48, 0.22), 0.88, (0.33, 0.36), 0.06),
)
"""The body types the generator draws from (realistic European size ranges)."""

CAR_COLOURS: tuple[tuple[float, float, float], ...] = (
    (0.85, 0.85, 0.86), (0.08, 0.08, 0.09), (0.60, 0.62, 0.65), (0.35, 0.36, 0.38),
    (0.62, 0.08, 0.08), (0.10, 0.20, 0.50), (0.06, 0.10, 0.25), (0.20, 0.35, 0.22),
    (0.72, 0.66, 0.52), (0.85, 0.55, 0.10),
)
"""Car paint albedos (linear RGB in [0, 1])."""

WINDOW_ALBEDO = (0.10, 0.12, 0.16)
TYRE_ALBEDO = (0.05, 0.05, 0.05)


@dataclass(frozen=True)
class Part:
    """A mesh with one semantic value (``semanticId * 1000 + instanceId``) and per-face albedo.

    Attributes:
        mesh: triangles, world or local frame depending on the owner.
        value: instance-map value of every face.
        albedo: (F, 3) linear RGB albedo per face.
    """

    mesh: trimesh.Trimesh
    value: int
    albedo: np.ndarray


@dataclass(frozen=True)
class CarShape:
    """A procedural car in its box frame (x heading, y left, z up; origin = tight-box centre).

    Attributes:
        body_type: name of the body type.
        mesh: all triangles (body, cabin, wheels).
        albedo: (F, 3) per-face albedo.
        size_lwh: (length, width, height) of the tight box, metres.
    """

    body_type: str
    mesh: trimesh.Trimesh
    albedo: np.ndarray
    size_lwh: np.ndarray


@dataclass(frozen=True)
class Car:
    """A car of the scene.

    Attributes:
        instance_id: id in the instance maps and the 3D box XML (>= 1).
        shape: its mesh.
        poses: (F, 4, 4) box-to-world transform per frame (one repeated pose if parked); the box
            frame's origin is the tight box's centre.
        moving: whether it moves.
        motion: for a moving car, what its behaviour claims (``behaviour``, ``speed_mps``,
            ``yaw_rate_rps``, ...; see :mod:`vsrd.data.synthetic_traffic`), else None.
    """

    instance_id: int
    shape: CarShape
    poses: np.ndarray
    moving: bool
    motion: dict | None = None

    @property
    def value(self) -> int:
        return KITTI360_CAR_SEMANTIC_ID * INSTANCE_ID_FACTOR + self.instance_id



def uniform(rng: np.random.Generator, bounds: tuple[float, float]) -> float:
    return float(rng.uniform(bounds[0], bounds[1]))


def hull(points: np.ndarray) -> trimesh.Trimesh:
    return trimesh.convex.convex_hull(points)


def make_car_shape(body: BodyType, rng: np.random.Generator, geometry: CarGeometry = CarGeometry()) -> CarShape:
    """A car-like, non-cuboid mesh: a lower body with sloped ends, a narrower tapered cabin and
    four wheels that touch the ground. The returned size is the mesh's tight box."""
    length, width, height = uniform(rng, body.length), uniform(rng, body.width), uniform(rng, body.height)
    wheel_radius = uniform(rng, body.wheel_radius)
    clearance = geometry.clearance_fraction * wheel_radius
    belt = body.belt_fraction * height
    half_l, half_w = length / 2, width / 2
    hood = belt - body.hood_drop_fraction * height
    chamfer, (tail_length, tail_drop) = geometry.underbody_chamfer, geometry.tail_chamfer
    profile = [  # side profile (x, z) of the lower body, convex
        (-half_l, clearance + geometry.bumper_rise[0]), (-half_l + chamfer, clearance), (half_l - chamfer, clearance),
        (half_l, clearance + geometry.bumper_rise[1]), (half_l, hood), (half_l - geometry.bonnet_chamfer, belt),
        (-half_l + tail_length, belt), (-half_l, belt - tail_drop),
    ]
    body_points = np.array([(x, y, z) for x, z in profile for y in (-half_w, half_w)])
    cabin_half_base = 0.5 * geometry.cabin_base_width_fraction * width
    cabin_half_roof = 0.5 * body.roof_width_fraction * width
    base_height = belt - geometry.cabin_overlap
    cabin_points = np.array(
        [(body.cabin_base[i] * length, sign * cabin_half_base, base_height) for i in (0, 1) for sign in (-1, 1)]
        + [(body.cabin_roof[i] * length, sign * cabin_half_roof, height) for i in (0, 1) for sign in (-1, 1)]
    )
    body_mesh, cabin_mesh = hull(body_points), hull(cabin_points)
    tyre_width = geometry.tyre_width
    axle_inset = max(wheel_radius + geometry.axle_overhang[0], geometry.axle_overhang[1] * length)
    axle_to_side = half_w - tyre_width / 2 - geometry.tyre_inset
    wheels = []
    for x in (half_l - axle_inset, -half_l + axle_inset + geometry.rear_axle_shift):
        for side in (-1, 1):
            wheel = trimesh.creation.cylinder(radius=wheel_radius, height=tyre_width, sections=geometry.wheel_sections)
            axis_along_y = np.array([[1.0, 0, 0], [0, 0, -1.0], [0, 1.0, 0]])
            wheel.apply_transform(rigid(axis_along_y, np.array([x, side * axle_to_side, wheel_radius])))
            wheels.append(wheel)
    paint = np.array(CAR_COLOURS[int(rng.integers(len(CAR_COLOURS)))])
    cabin_albedo = np.where(
        (cabin_mesh.face_normals[:, 2] > geometry.roof_normal_z)[:, None], paint[None], np.array(WINDOW_ALBEDO)[None]
    )
    meshes = [body_mesh, cabin_mesh, *wheels]
    albedo = np.concatenate(
        [np.tile(paint, (len(body_mesh.faces), 1)), cabin_albedo]
        + [np.tile(TYRE_ALBEDO, (len(wheel.faces), 1)) for wheel in wheels]
    )
    mesh = trimesh.util.concatenate(meshes)
    low, high = mesh.bounds
    mesh.apply_translation(-(low + high) / 2)  # origin = tight-box centre; the wheels' lowest point is the box bottom
    return CarShape(body.name, mesh, albedo, high - low)



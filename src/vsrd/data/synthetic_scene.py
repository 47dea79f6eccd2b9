"""The synthetic street: road, ego trajectory, procedural car shapes, occluders and their layout.

Pure scene description, no rendering and no files (see :mod:`vsrd.data.synthetic` for those).

Convention: KITTI-360 world frame, z up, metres, radians. The ground is the plane ``z = 0``.
The road is described in *road coordinates* ``(s, d)``: ``s`` = arc length along the road
centreline, ``d`` = signed lateral offset, positive to the left of the driving direction.
Car meshes are built in the KITTI-360 box frame: local x = heading (length), local y = left
(width), local z = up (height), origin at the centre of the mesh's tight box.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import trimesh
from jaxtyping import Float

from vsrd.conventions import INSTANCE_ID_FACTOR, KITTI360_CAR_SEMANTIC_ID

# KITTI-360 semantic ids (labels.py "id") of the stuff classes the generator draws.
SEMANTIC_ROAD = 7
SEMANTIC_SIDEWALK = 8
SEMANTIC_BUILDING = 11
SEMANTIC_WALL = 12
SEMANTIC_POLE = 17
SEMANTIC_VEGETATION = 21
SEMANTIC_TERRAIN = 22
SEMANTIC_SKY = 23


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
class SceneConfig:
    """Layout of the synthetic street. Road coordinates ``(s, d)``, metres, frames.

    Attributes are documented one by one below.
    """

    road_amplitude: tuple[float, float] = (4.0, 12.0)
    """Range of the centreline's lateral swing (m): the road is ``y = a (1 - cos(2 pi x / P + phi))``."""
    road_period: tuple[float, float] = (250.0, 450.0)
    """Range of the curve period P (m)."""
    metres_per_frame: float = 1.0
    """Ego speed, metres per frame."""
    camera_height: float = 1.55
    """Camera height above the ground (m)."""
    ego_lateral: float = -1.75
    """Lateral offset of the ego lane's centre (m, right of the centreline)."""
    lane_half_width: float = 3.5
    """Half width of the two driving lanes (m); lane markings at d = 0 and +-lane_half_width."""
    kerb: float = 5.6
    """Lateral offset of the kerb (m): road for |d| < kerb, sidewalk beyond."""
    sidewalk_outer: float = 9.0
    """Outer edge of the sidewalk (m); terrain beyond."""
    strip_parking: tuple[float, float] = (4.4, 4.8)
    """|d| range of the centre of cars parked at the kerb (m)."""
    bay_parking: tuple[float, float] = (7.3, 8.0)
    """|d| range of the centre of cars parked in bays behind the tree line (m)."""
    bay_fraction: float = 0.3
    """Share of parked cars placed in bays (behind poles and trees: they get occluded)."""
    parked_yaw_jitter_deg: float = 4.0
    """Standard deviation of a parked car's heading around the road direction (degrees)."""
    left_reversed_probability: float = 0.7
    """Probability that a car parked on the left faces against the driving direction."""
    parked_gap: float = 0.8
    """Minimum gap between consecutive parked cars (m)."""
    parking_start: float = 6.0
    """Parked cars start this far ahead of the first camera position (m)."""
    parking_beyond_end: float = 35.0
    """Parked cars extend this far beyond the last camera position (m)."""
    oncoming_speed: tuple[float, float] = (0.8, 1.4)
    """Speed range of oncoming cars (metres per frame)."""
    ahead_speed: tuple[float, float] = (0.85, 1.2)
    """Speed range of cars driving ahead in the ego lane (metres per frame)."""
    ahead_gap: tuple[float, float] = (9.0, 22.0)
    """Initial distance range between the camera and a car ahead (m)."""
    ahead_min_gap: float = 6.0
    """A car ahead never comes closer than this (m); its speed is raised if needed."""
    meeting_fraction: tuple[float, float] = (0.3, 0.75)
    """An oncoming car passes the camera at this fraction of the sequence."""
    prop_lateral: tuple[float, float] = (5.8, 6.0)
    """|d| range of poles and trees (between kerb-parked cars and bays)."""
    pole_spacing: tuple[float, float] = (12.0, 30.0)
    """Distance range between consecutive poles on one side (m)."""
    tree_spacing: tuple[float, float] = (8.0, 22.0)
    """Distance range between consecutive trees on one side (m)."""
    building_setback: tuple[float, float] = (11.0, 15.0)
    """|d| range of building fronts (m)."""
    building_length: tuple[float, float] = (8.0, 26.0)
    """Range of building lengths along the road (m)."""
    building_height: tuple[float, float] = (6.0, 18.0)
    """Range of building heights (m)."""
    building_gap_probability: float = 0.2
    """Probability of a gap (no building) after each building."""
    wall_probability: float = 0.35
    """Probability that a building has a low wall in front of it."""
    wall_height: tuple[float, float] = (0.8, 1.8)
    """Range of wall heights (m)."""
    scenery_margin: float = 80.0
    """Props and buildings extend this far behind the start and beyond the end (m)."""
    body_types: tuple[BodyType, ...] = field(default=BODY_TYPES)
    """The body types cars are drawn from (uniformly)."""
    car_geometry: CarGeometry = field(default_factory=CarGeometry)
    """Proportions shared by all body types."""
    prop_clearance: float = 0.15
    """Poles and trees keep this distance (m) from parked cars' footprints."""
    pole_radius: tuple[float, float] = (0.08, 0.15)
    """Range of pole radii (m)."""
    pole_height: tuple[float, float] = (4.0, 8.0)
    """Range of pole heights (m)."""
    trunk_radius: tuple[float, float] = (0.15, 0.25)
    """Range of tree-trunk radii (m)."""
    trunk_height: tuple[float, float] = (2.3, 3.2)
    """Range of the height (m) where a tree's crown starts."""
    crown_radius: tuple[float, float] = (1.4, 2.4)
    """Range of crown radii (m); each crown vertex is jittered by crown_jitter."""
    crown_jitter: tuple[float, float] = (0.8, 1.2)
    """Range of the random scale of each crown vertex (lumpy crowns)."""
    building_depth: tuple[float, float] = (8.0, 14.0)
    """Range of building depths (m)."""
    building_gap: tuple[float, float] = (4.0, 15.0)
    """Range of gap lengths between buildings (m)."""
    wall_thickness: float = 0.3
    """Thickness of front walls (m); they stand 0.5 m beyond the sidewalk's outer edge."""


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


def camera_poses(road: Road, frames: int, config: SceneConfig) -> Float[np.ndarray, "F 4 4"]:
    """(frames, 4, 4) true cam0-to-world poses of the ego camera driving the ego lane."""
    s = np.arange(frames) * config.metres_per_frame
    xy = road.to_world(s, np.full_like(s, config.ego_lateral))
    headings = road.heading(s)
    poses = np.empty((frames, 4, 4))
    for index in range(frames):
        position = np.array([xy[index, 0], xy[index, 1], config.camera_height])
        poses[index] = rigid(rotation_z(float(headings[index])) @ CAMERA_IN_VEHICLE, position)
    return poses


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
    """

    instance_id: int
    shape: CarShape
    poses: np.ndarray
    moving: bool

    @property
    def value(self) -> int:
        return KITTI360_CAR_SEMANTIC_ID * INSTANCE_ID_FACTOR + self.instance_id


@dataclass(frozen=True)
class Scene:
    """Everything the renderer draws.

    Attributes:
        road: the road.
        camera_to_world: (F, 4, 4) true camera poses.
        cars: parked cars first, then moving cars.
        props: static stuff (poles, trees, buildings, walls) in the world frame.
    """

    road: Road
    camera_to_world: np.ndarray
    cars: list[Car]
    props: list[Part]


def _uniform(rng: np.random.Generator, bounds: tuple[float, float]) -> float:
    return float(rng.uniform(bounds[0], bounds[1]))


def _hull(points: np.ndarray) -> trimesh.Trimesh:
    return trimesh.convex.convex_hull(points)


def make_car_shape(body: BodyType, rng: np.random.Generator, geometry: CarGeometry = CarGeometry()) -> CarShape:
    """A car-like, non-cuboid mesh: a lower body with sloped ends, a narrower tapered cabin and
    four wheels that touch the ground. The returned size is the mesh's tight box."""
    length, width, height = _uniform(rng, body.length), _uniform(rng, body.width), _uniform(rng, body.height)
    wheel_radius = _uniform(rng, body.wheel_radius)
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
    body_mesh, cabin_mesh = _hull(body_points), _hull(cabin_points)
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


def _parked_slots(rng: np.random.Generator, count: int, start: float, end: float, lengths: list[float], gap: float) -> list[float]:
    """Arc lengths of ``count`` cars on one kerb: spread at random over [start, end], then pushed
    apart so that consecutive cars keep ``gap`` metres between bumpers."""
    positions = np.sort(rng.uniform(start, end, size=count))
    placed: list[float] = []
    for index, position in enumerate(positions):
        if placed:
            position = max(position, placed[-1] + (lengths[index - 1] + lengths[index]) / 2 + gap)
        placed.append(float(position))
    return placed


def _box_pose(road: Road, s: float, d: float, yaw_offset: float, height: float) -> np.ndarray:
    xy = road.to_world(np.array(s), np.array(d))
    heading = float(road.heading(np.array(s))) + yaw_offset
    return rigid(rotation_z(heading), np.array([xy[0], xy[1], height / 2]))


@dataclass(frozen=True)
class _Footprint:
    """An axis-aligned rectangle in road coordinates, for keeping props off cars."""

    s_low: float
    s_high: float
    d_low: float
    d_high: float

    def overlaps(self, other: "_Footprint", margin: float) -> bool:
        return not (
            self.s_high + margin < other.s_low or other.s_high + margin < self.s_low
            or self.d_high + margin < other.d_low or other.d_high + margin < self.d_low
        )


def build_scene(config: SceneConfig, frames: int, parked_cars: int, moving_cars: int, rng: np.random.Generator) -> Scene:
    """Lay out a street for a drive of ``frames`` frames: road, camera poses, cars and props."""
    drive_length = (frames - 1) * config.metres_per_frame
    road = Road(
        _uniform(rng, config.road_amplitude), _uniform(rng, config.road_period),
        float(rng.uniform(0, 2 * math.pi)), -config.scenery_margin,
        drive_length + config.parking_beyond_end + config.scenery_margin,
    )
    poses = camera_poses(road, frames, config)
    cars: list[Car] = []
    footprints: list[_Footprint] = []
    shapes = [make_car_shape(config.body_types[int(rng.integers(len(config.body_types)))], rng, config.car_geometry)
              for _ in range(parked_cars + moving_cars)]

    groups: dict[tuple[int, bool], list[int]] = {}
    for index in range(parked_cars):
        side = 1 if index % 2 else -1  # alternate right (-1) and left (+1)
        in_bay = bool(rng.uniform() < config.bay_fraction)
        groups.setdefault((side, in_bay), []).append(index)
    start, end = config.parking_start, drive_length + config.parking_beyond_end
    parked: dict[int, Car] = {}
    for (side, in_bay), members in sorted(groups.items()):
        lengths = [float(shapes[i].size_lwh[0]) for i in members]
        slots = _parked_slots(rng, len(members), start, end, lengths, config.parked_gap)
        for index, s in zip(members, slots):
            shape = shapes[index]
            d = side * _uniform(rng, config.bay_parking if in_bay else config.strip_parking)
            reversed_ = side > 0 and rng.uniform() < config.left_reversed_probability
            yaw = math.radians(float(rng.normal(0.0, config.parked_yaw_jitter_deg))) + (math.pi if reversed_ else 0.0)
            pose = _box_pose(road, s, d, yaw, float(shape.size_lwh[2]))
            parked[index] = Car(index + 1, shape, np.repeat(pose[None], frames, axis=0), moving=False)
            half_l, half_w = shape.size_lwh[0] / 2, shape.size_lwh[1] / 2
            footprints.append(_Footprint(s - half_l, s + half_l, d - half_w, d + half_w))
    cars.extend(parked[index] for index in range(parked_cars))

    frame_numbers = np.arange(frames, dtype=float)
    ego_s = frame_numbers * config.metres_per_frame
    for offset in range(moving_cars):
        index = parked_cars + offset
        shape = shapes[index]
        if offset % 2 == 0:  # oncoming, in the left lane
            speed = _uniform(rng, config.oncoming_speed)
            meeting = _uniform(rng, config.meeting_fraction) * (frames - 1)
            s = meeting * config.metres_per_frame + speed * (meeting - frame_numbers)
            d, yaw = -config.ego_lateral, math.pi
        else:  # ahead, in the ego lane
            gap = _uniform(rng, config.ahead_gap)
            slowest = config.metres_per_frame - (gap - config.ahead_min_gap) / max(frames - 1, 1)
            speed = max(_uniform(rng, config.ahead_speed), slowest)
            s = ego_s + gap + (speed - config.metres_per_frame) * frame_numbers
            d, yaw = config.ego_lateral, 0.0
        car_poses = np.stack([_box_pose(road, float(si), d, yaw, float(shape.size_lwh[2])) for si in s])
        cars.append(Car(index + 1, shape, car_poses, moving=True))

    props = _scenery(road, config, rng, footprints, -config.scenery_margin, end + config.scenery_margin)
    return Scene(road, poses, cars, props)


def _scenery(road: Road, config: SceneConfig, rng: np.random.Generator, cars: list[_Footprint], start: float, end: float) -> list[Part]:
    """Poles, trees, buildings and walls along both sides, kept off the parked cars."""
    parts: list[Part] = []
    for side in (-1, 1):
        parts += _along(rng, start, end, config.pole_spacing, lambda s: _pole(road, config, rng, side, s, cars))
        parts += _along(rng, start, end, config.tree_spacing, lambda s: _tree(road, config, rng, side, s, cars))
        s = start
        while s < end:
            length = _uniform(rng, config.building_length)
            parts += _building(road, config, rng, side, s, length)
            s += length + (_uniform(rng, config.building_gap) if rng.uniform() < config.building_gap_probability else 0.0)
    return parts


def _along(rng: np.random.Generator, start: float, end: float, spacing: tuple[float, float], make) -> list[Part]:
    parts: list[Part] = []
    s = start + _uniform(rng, spacing) / 2
    while s < end:
        parts += make(s)
        s += _uniform(rng, spacing)
    return parts


def _clear(footprint: _Footprint, cars: list[_Footprint], margin: float) -> bool:
    return not any(footprint.overlaps(car, margin=margin) for car in cars)


def _placed(mesh: trimesh.Trimesh, road: Road, s: float, d: float, yaw: float = 0.0) -> trimesh.Trimesh:
    xy = road.to_world(np.array(s), np.array(d))
    mesh.apply_transform(rigid(rotation_z(float(road.heading(np.array(s))) + yaw), np.array([xy[0], xy[1], 0.0])))
    return mesh


def _solid(mesh: trimesh.Trimesh, semantic: int, albedo: tuple[float, float, float]) -> Part:
    return Part(mesh, semantic * INSTANCE_ID_FACTOR, np.tile(np.array(albedo), (len(mesh.faces), 1)))


def _pole(road: Road, config: SceneConfig, rng: np.random.Generator, side: int, s: float, cars: list[_Footprint]) -> list[Part]:
    radius, height = _uniform(rng, config.pole_radius), _uniform(rng, config.pole_height)
    d = side * _uniform(rng, config.prop_lateral)
    if not _clear(_Footprint(s - radius, s + radius, d - radius, d + radius), cars, config.prop_clearance):
        return []
    pole = trimesh.creation.cylinder(radius=radius, height=height, sections=12)
    pole.apply_translation((0.0, 0.0, height / 2))
    return [_solid(_placed(pole, road, s, d), SEMANTIC_POLE, (0.45, 0.45, 0.47))]


def _tree(road: Road, config: SceneConfig, rng: np.random.Generator, side: int, s: float, cars: list[_Footprint]) -> list[Part]:
    trunk_radius, trunk_height = _uniform(rng, config.trunk_radius), _uniform(rng, config.trunk_height)
    crown_radius = _uniform(rng, config.crown_radius)
    d = side * _uniform(rng, config.prop_lateral)
    trunk_footprint = _Footprint(s - trunk_radius, s + trunk_radius, d - trunk_radius, d + trunk_radius)
    if not _clear(trunk_footprint, cars, config.prop_clearance):
        return []
    trunk = trimesh.creation.cylinder(radius=trunk_radius, height=trunk_height + 0.5, sections=10)
    trunk.apply_translation((0.0, 0.0, (trunk_height + 0.5) / 2))
    crown = trimesh.creation.icosphere(subdivisions=1, radius=crown_radius)
    crown.vertices *= rng.uniform(config.crown_jitter[0], config.crown_jitter[1], size=crown.vertices.shape)
    crown = _hull(crown.vertices)
    crown.apply_translation((0.0, 0.0, trunk_height + 0.8 * crown_radius))
    green = (0.12 + 0.08 * float(rng.uniform()), 0.30 + 0.1 * float(rng.uniform()), 0.10)
    return [
        _solid(_placed(trunk, road, s, d), SEMANTIC_VEGETATION, (0.30, 0.22, 0.14)),
        _solid(_placed(crown, road, s, d), SEMANTIC_VEGETATION, green),
    ]


def _building(road: Road, config: SceneConfig, rng: np.random.Generator, side: int, s: float, length: float) -> list[Part]:
    front = _uniform(rng, config.building_setback)
    depth, height = _uniform(rng, config.building_depth), _uniform(rng, config.building_height)
    tone = float(rng.uniform(0.45, 0.85))
    colour = (tone, tone * float(rng.uniform(0.85, 1.0)), tone * float(rng.uniform(0.75, 0.95)))
    block = trimesh.creation.box(extents=(length, depth, height))
    block.apply_translation((0.0, 0.0, height / 2))
    parts = [_solid(_placed(block, road, s + length / 2, side * (front + depth / 2)), SEMANTIC_BUILDING, colour)]
    if rng.uniform() < config.wall_probability:
        wall_height = _uniform(rng, config.wall_height)
        wall = trimesh.creation.box(extents=(length, config.wall_thickness, wall_height))
        wall.apply_translation((0.0, 0.0, wall_height / 2))
        wall_d = side * (config.sidewalk_outer + 0.5)
        parts.append(_solid(_placed(wall, road, s + length / 2, wall_d), SEMANTIC_WALL, (0.55, 0.50, 0.46)))
    return parts

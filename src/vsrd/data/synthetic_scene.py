"""The synthetic street's layout: the ego drive, parked cars, moving cars and scenery.

Pure scene description, no rendering and no files (see :mod:`vsrd.data.synthetic` for those).
The pieces live beside it: the road in :mod:`vsrd.data.synthetic_road`, car shapes in
:mod:`vsrd.data.synthetic_cars`, moving-car behaviours in :mod:`vsrd.data.synthetic_traffic`,
poles, trees and buildings in :mod:`vsrd.data.synthetic_props`.

Convention: KITTI-360 world frame, z up, metres, radians; road coordinates ``(s, d)``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Annotated

import numpy as np
import tyro
from jaxtyping import Float

from vsrd.data.synthetic_cars import BODY_TYPES, BodyType, Car, CarGeometry, Part, uniform, make_car_shape
from vsrd.data.synthetic_props import Footprint, scenery
from vsrd.data.synthetic_road import CAMERA_IN_VEHICLE, Road, rigid, rotation_z
from vsrd.data.synthetic_traffic import (
    FRAME_RATE,
    Rectangle,
    Street,
    TrafficConfig,
    alternating_trajectories,
    varied_trajectories,
)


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
    body_types: Annotated[tuple[BodyType, ...], tyro.conf.Suppress] = field(default=BODY_TYPES)
    """The body types cars are drawn from (uniformly); not a command-line option."""
    car_geometry: Annotated[CarGeometry, tyro.conf.Suppress] = field(default_factory=CarGeometry)
    """Proportions shared by all body types; not a command-line option."""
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
    traffic: TrafficConfig = field(default_factory=TrafficConfig)
    """Behaviours of the ``varied`` traffic (the ``alternating`` traffic uses the fields above)."""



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
class Scene:
    """Everything the renderer draws.

    Attributes:
        road: the road.
        camera_to_world: (F, 4, 4) true camera poses.
        cars: parked cars first, then moving cars.
        props: static stuff (poles, trees, buildings, walls) in the world frame.
        junction: arc length (m) of the side road's centre line, or None (no side road).
        junction_half_width: half width (m) of the side road (drawn as road surface).
    """

    road: Road
    camera_to_world: np.ndarray
    cars: list[Car]
    props: list[Part]
    junction: float | None = None
    junction_half_width: float = 0.0


def _parked_slots(
    rng: np.random.Generator, count: int, start: float, end: float, lengths: list[float], gap: float,
    keep_clear: tuple[float, float] | None = None,
) -> list[float]:
    """Arc lengths of ``count`` cars on one kerb: spread at random over [start, end], then pushed
    apart so that consecutive cars keep ``gap`` metres between bumpers, and pushed past the
    ``keep_clear`` interval (a side road) with the same gap."""
    positions = np.sort(rng.uniform(start, end, size=count))
    placed: list[float] = []
    for index, position in enumerate(positions):
        if placed:
            position = max(position, placed[-1] + (lengths[index - 1] + lengths[index]) / 2 + gap)
        if keep_clear is not None:
            half = lengths[index] / 2 + gap
            if position - half < keep_clear[1] and position + half > keep_clear[0]:
                position = keep_clear[1] + half
        placed.append(float(position))
    return placed


def _box_pose(road: Road, s: float, d: float, yaw_offset: float, height: float) -> np.ndarray:
    xy = road.to_world(np.array(s), np.array(d))
    heading = float(road.heading(np.array(s))) + yaw_offset
    return rigid(rotation_z(heading), np.array([xy[0], xy[1], height / 2]))



def build_scene(
    config: SceneConfig, frames: int, parked_cars: int, moving_cars: int, rng: np.random.Generator,
    traffic: str = "alternating", traffic_rng: np.random.Generator | None = None,
) -> Scene:
    """Lay out a street for a drive of ``frames`` frames: road, camera poses, cars and props.

    ``traffic``: ``"alternating"`` (the original scene, drawn from ``rng``) or ``"varied"`` (see
    :mod:`vsrd.data.synthetic_traffic`; its draws come from ``traffic_rng``, and a side road
    joins beyond the drive's end, kept clear of parked cars and props).
    """
    if traffic not in ("alternating", "varied"):
        raise ValueError(f"unknown traffic {traffic!r}: expected 'alternating' or 'varied'")
    drive_length = (frames - 1) * config.metres_per_frame
    junction, keep_clear = None, None
    if traffic == "varied":
        if traffic_rng is None:
            raise ValueError("varied traffic needs its own random stream (traffic_rng)")
        junction = drive_length + uniform(traffic_rng, config.traffic.junction_ahead)
        half = config.traffic.junction_half_width
        keep_clear = (junction - half, junction + half)
    road = Road(
        uniform(rng, config.road_amplitude), uniform(rng, config.road_period),
        float(rng.uniform(0, 2 * math.pi)), -config.scenery_margin,
        drive_length + config.parking_beyond_end + config.scenery_margin,
    )
    poses = camera_poses(road, frames, config)
    cars: list[Car] = []
    footprints: list[Footprint] = []
    parked_rectangles: list[Rectangle] = []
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
        slots = _parked_slots(rng, len(members), start, end, lengths, config.parked_gap, keep_clear)
        for index, s in zip(members, slots):
            shape = shapes[index]
            d = side * uniform(rng, config.bay_parking if in_bay else config.strip_parking)
            reversed_ = side > 0 and rng.uniform() < config.left_reversed_probability
            yaw = math.radians(float(rng.normal(0.0, config.parked_yaw_jitter_deg))) + (math.pi if reversed_ else 0.0)
            pose = _box_pose(road, s, d, yaw, float(shape.size_lwh[2]))
            parked[index] = Car(index + 1, shape, np.repeat(pose[None], frames, axis=0), moving=False)
            half_l, half_w = shape.size_lwh[0] / 2, shape.size_lwh[1] / 2
            footprints.append(Footprint(s - half_l, s + half_l, d - half_w, d + half_w))
            parked_rectangles.append(Rectangle(np.array([[s, d]]).repeat(frames, 0), np.full(frames, yaw),
                                               float(shape.size_lwh[0]), float(shape.size_lwh[1])))
    cars.extend(parked[index] for index in range(parked_cars))

    if traffic == "varied":
        street = Street(frames, config.metres_per_frame * FRAME_RATE, config.ego_lateral, junction)
        sizes = [(float(shapes[i].size_lwh[0]), float(shapes[i].size_lwh[1])) for i in range(parked_cars, parked_cars + moving_cars)]
        trajectories = varied_trajectories(traffic_rng, street, config.traffic, sizes, parked_rectangles)
    else:
        trajectories = alternating_trajectories(
            rng, frames, moving_cars, config.metres_per_frame, config.ego_lateral, config.oncoming_speed,
            config.meeting_fraction, config.ahead_speed, config.ahead_gap, config.ahead_min_gap)
    for offset, trajectory in enumerate(trajectories):
        index = parked_cars + offset
        shape = shapes[index]
        car_poses = np.stack([_box_pose(road, float(s), float(d), float(theta), float(shape.size_lwh[2]))
                              for s, d, theta in zip(trajectory.s, trajectory.d, trajectory.theta)])
        cars.append(Car(index + 1, shape, car_poses, moving=True, motion=trajectory.motion))

    props = scenery(road, config, rng, footprints, -config.scenery_margin, end + config.scenery_margin, keep_clear)
    return Scene(road, poses, cars, props, junction, config.traffic.junction_half_width)



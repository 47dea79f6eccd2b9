"""Moving cars of the synthetic street: behaviours, their trajectories and a collision check.

Two traffic modes. ``alternating`` (the original scene): moving cars alternate oncoming (left
lane) and ahead (ego lane). ``varied``: each car gets a behaviour from :data:`VARIED_BEHAVIOURS`
in order (ahead at the ego's speed, stopping, oncoming slow, crossing at a junction, turning,
oncoming fast and medium), its parameters drawn until it overlaps no other car, parked car or the ego
vehicle in any frame.

Trajectories are written in road coordinates ``(s, d)`` (see :mod:`vsrd.data.synthetic_road`)
with a heading ``theta`` relative to the road direction (radians, counter-clockwise seen from
above). Time: frame ``f`` is at ``f / FRAME_RATE`` seconds; speeds in m/s, yaw rates in rad/s.
Collision checks treat road coordinates as a plane (the road's curvature bends them by about
1 %, far below the clearance).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from vsrd.data.synthetic_cars import uniform

FRAME_RATE = 10.0
"""Frames per second of a synthetic sequence (KITTI-360's rate; ``timestamps.txt`` says so)."""

VARIED_BEHAVIOURS: tuple[str, ...] = (
    "ahead_same_speed", "stopping", "oncoming_slow", "crossing", "turning", "oncoming_fast", "oncoming",
)
"""Behaviours of the ``varied`` traffic, in the order cars get them (cycled beyond 7 cars)."""


@dataclass(frozen=True)
class TrafficConfig:
    """Parameters of the ``varied`` traffic (m/s, m/s^2, metres, fractions of the drive)."""

    same_speed_gap: tuple[float, float] = (7.0, 9.0)
    """Distance range (m) between the camera and the car ahead at the ego's speed (the hard case:
    it stands still in the camera frame)."""
    oncoming_fast_speed: tuple[float, float] = (12.0, 15.0)
    """Speed range of the fast oncoming car (m/s)."""
    oncoming_slow_speed: tuple[float, float] = (2.0, 5.0)
    """Speed range of the slow oncoming car (m/s)."""
    oncoming_speed: tuple[float, float] = (6.0, 11.0)
    """Speed range of the other oncoming cars (m/s)."""
    meeting_fraction: tuple[float, float] = (0.1, 0.9)
    """An oncoming car passes the camera at this fraction of the drive ..."""
    fast_meeting_fraction: tuple[float, float] = (0.0, 0.5)
    """... the fast one in the first half (it must stay ahead of the stopping car)."""
    junction_ahead: tuple[float, float] = (16.0, 20.0)
    """A side road joins at this distance (m) beyond the camera's last position, past the reach
    of the ego lane's cars, so that crossing and turning cars never meet them."""
    junction_half_width: float = 4.0
    """Half width (m) of the side road; its lanes are at +-side_lane from its centre line."""
    side_lane: float = 1.75
    """Offset (m) of the side road's lanes from its centre line."""
    crossing_speed: tuple[float, float] = (6.0, 10.0)
    """Speed range of the car crossing the street along the side road (m/s)."""
    event_fraction: tuple[float, float] = (0.6, 0.95)
    """Crossing (centre line) and the middle of a turn happen at this fraction of the drive."""
    turning_speed: tuple[float, float] = (4.0, 6.0)
    """Speed range of the turning car (m/s); it turns right from the side road into the
    oncoming lane."""
    turning_radius: tuple[float, float] = (6.0, 8.0)
    """Radius range (m) of the turn; its yaw rate is -speed / radius (clockwise)."""
    stopping_speed: tuple[float, float] = (8.0, 12.0)
    """Initial speed range of the stopping car (m/s); it comes oncoming and stops in its lane."""
    stopping_deceleration: tuple[float, float] = (2.5, 4.0)
    """Deceleration range (m/s^2) of the stopping car."""
    clearance: float = 0.3
    """Cars keep at least this gap (m) between their footprints in every frame."""
    stop_fraction: tuple[float, float] = (0.4, 0.7)
    """The stopping car comes to rest at this fraction of the drive ..."""
    stop_ahead: tuple[float, float] = (12.0, 25.0)
    """... this far (m) ahead of the camera's position at that time (the ego then drives past it)."""
    ego_length: float = 4.6
    """Length (m) of the ego vehicle's footprint; its centre is ego_centre_behind behind the camera."""
    ego_width: float = 1.9
    """Width (m) of the ego vehicle's footprint."""
    ego_centre_behind: float = 1.2
    """Distance (m) from the camera back to the ego vehicle's centre."""
    attempts: int = 200
    """Draws per car before the whole traffic is drawn again."""
    restarts: int = 30
    """Times the whole traffic is drawn again before giving up."""


@dataclass(frozen=True)
class Trajectory:
    """A car's path in road coordinates, one value per frame.

    Attributes:
        s: (F,) arc length along the road, metres.
        d: (F,) lateral offset, metres, positive left.
        theta: (F,) heading relative to the road direction, radians.
        motion: what the behaviour claims (``behaviour`` name, ``speed_mps``, ``yaw_rate_rps``
            relative to the road's direction (the road's gentle curve adds its own, at most about
            0.1 rad/s), times in seconds, ...): written to ``synthetic/<seq>/traffic.json`` and
            checked by the tests.
    """

    s: np.ndarray
    d: np.ndarray
    theta: np.ndarray
    motion: dict


@dataclass(frozen=True)
class Rectangle:
    """A car footprint per frame in road coordinates: centre (F, 2), heading (F,), length, width."""

    centre: np.ndarray
    heading: np.ndarray
    length: float
    width: float

    def corners(self) -> np.ndarray:
        """(F, 4, 2) corners."""
        forward = np.stack([np.cos(self.heading), np.sin(self.heading)], axis=-1)
        left = np.stack([-forward[:, 1], forward[:, 0]], axis=-1)
        signs = np.array([(1, 1), (1, -1), (-1, -1), (-1, 1)], dtype=float)
        offsets = (signs[:, 0, None, None] * forward[None] * self.length / 2
                   + signs[:, 1, None, None] * left[None] * self.width / 2)
        return self.centre[:, None, :] + offsets.transpose(1, 0, 2)


def _corners_and_axes(rectangle: Rectangle, margin: float) -> tuple[np.ndarray, np.ndarray]:
    """(F, 4, 2) corners of the footprint grown by ``margin / 2`` on every side, (F, 2, 2) its axes."""
    grown = Rectangle(rectangle.centre, rectangle.heading, rectangle.length + margin, rectangle.width + margin)
    forward = np.stack([np.cos(rectangle.heading), np.sin(rectangle.heading)], axis=-1)
    left = np.stack([-forward[:, 1], forward[:, 0]], axis=-1)
    return grown.corners(), np.stack([forward, left], axis=1)


def overlaps_any(candidate: Rectangle, others: list[Rectangle], margin: float) -> np.ndarray:
    """(K, F) whether ``candidate`` overlaps each of ``others`` in each frame, every footprint
    grown by ``margin / 2`` (separating-axis test of two rectangles)."""
    corners, axes = _corners_and_axes(candidate, margin)
    pairs = [_corners_and_axes(other, margin) for other in others]
    other_corners = np.stack([c for c, _ in pairs])  # (K, F, 4, 2)
    all_axes = np.concatenate([np.broadcast_to(axes, (len(others), *axes.shape)),
                               np.stack([a for _, a in pairs])], axis=2)  # (K, F, 4, 2)
    projected = np.einsum("fcx,kfax->kfac", corners, all_axes)
    projected_other = np.einsum("kfcx,kfax->kfac", other_corners, all_axes)
    separated = (projected.max(-1) < projected_other.min(-1)) | (projected_other.max(-1) < projected.min(-1))
    return ~separated.any(-1)


def rectangles_overlap(a: Rectangle, b: Rectangle, margin: float) -> np.ndarray:
    """(F,) whether the two footprints, each grown by ``margin / 2``, overlap."""
    return overlaps_any(a, [b], margin)[0]


@dataclass(frozen=True)
class Street:
    """What a behaviour needs to know about the street (road coordinates, metres, frames)."""

    frames: int
    ego_speed: float
    """m/s (metres per frame times :data:`FRAME_RATE`)."""
    ego_lateral: float
    junction: float
    """Arc length of the side road's centre line."""

    @property
    def times(self) -> np.ndarray:
        """(F,) seconds."""
        return np.arange(self.frames, dtype=float) / FRAME_RATE

    @property
    def ego_s(self) -> np.ndarray:
        return self.times * self.ego_speed

    def event_time(self, rng: np.random.Generator, fraction: tuple[float, float]) -> float:
        return uniform(rng, fraction) * (self.frames - 1) / FRAME_RATE


def _constant(value: float, frames: int) -> np.ndarray:
    return np.full(frames, float(value))


def ahead_same_speed(rng: np.random.Generator, street: Street, config: TrafficConfig, length: float) -> Trajectory:
    """In the ego lane, a constant gap ahead of the camera at exactly the ego's speed."""
    gap = uniform(rng, config.same_speed_gap)
    frames = street.frames
    return Trajectory(street.ego_s + gap, _constant(street.ego_lateral, frames), _constant(0.0, frames),
                      {"behaviour": "ahead_same_speed", "speed_mps": street.ego_speed, "yaw_rate_rps": 0.0, "gap_m": gap})


def oncoming(speed_range: tuple[float, float], meeting_range: tuple[float, float], name: str):
    """An oncoming car in the left lane at a constant speed from ``speed_range`` (m/s), passing
    the camera at a fraction ``meeting_range`` of the drive."""

    def behaviour(rng: np.random.Generator, street: Street, config: TrafficConfig, length: float) -> Trajectory:
        speed = uniform(rng, speed_range)
        meeting = street.event_time(rng, meeting_range)
        s = meeting * street.ego_speed + speed * (meeting - street.times)
        frames = street.frames
        return Trajectory(s, _constant(-street.ego_lateral, frames), _constant(math.pi, frames),
                          {"behaviour": name, "speed_mps": speed, "yaw_rate_rps": 0.0})

    return behaviour


def crossing(rng: np.random.Generator, street: Street, config: TrafficConfig, length: float) -> Trajectory:
    """Along the side road across the street, right to left (heading +d), at a constant speed."""
    speed = uniform(rng, config.crossing_speed)
    centre_time = street.event_time(rng, config.event_fraction)
    frames = street.frames
    return Trajectory(_constant(street.junction + config.side_lane, frames), speed * (street.times - centre_time),
                      _constant(math.pi / 2, frames),
                      {"behaviour": "crossing", "speed_mps": speed, "yaw_rate_rps": 0.0, "centre_line_time_s": centre_time})


def turning(rng: np.random.Generator, street: Street, config: TrafficConfig, length: float) -> Trajectory:
    """From the left side road (heading -d) a right turn of radius R into the oncoming lane
    (heading -s) at a constant speed: yaw rate -speed / R during the quarter circle, 0 before and after."""
    speed, radius = uniform(rng, config.turning_speed), uniform(rng, config.turning_radius)
    arc = math.pi * radius / 2
    start = street.event_time(rng, config.event_fraction) - arc / (2 * speed)
    lane_s, lane_d = street.junction - config.side_lane, -street.ego_lateral
    along = speed * (street.times - start)  # arc length from the start of the turn
    phi = -np.clip(along, 0.0, arc) / radius
    centre_s, centre_d = lane_s - radius, lane_d + radius
    s = centre_s + radius * np.cos(phi) - np.clip(along - arc, 0.0, None)
    d = centre_d + radius * np.sin(phi) - np.clip(along, None, 0.0)
    return Trajectory(s, d, phi - math.pi / 2,
                      {"behaviour": "turning", "speed_mps": speed, "yaw_rate_rps": -speed / radius,
                       "radius_m": radius, "turn_start_time_s": start, "turn_end_time_s": start + arc / speed})


def stopping(rng: np.random.Generator, street: Street, config: TrafficConfig, length: float) -> Trajectory:
    """Oncoming at ``v0``, then braking at a constant deceleration to a stop in its lane, ahead of
    the camera (which later drives past it)."""
    speed, deceleration = uniform(rng, config.stopping_speed), uniform(rng, config.stopping_deceleration)
    stop_time = street.event_time(rng, config.stop_fraction)
    braking = speed / deceleration
    remaining_time = np.clip(stop_time - street.times, 0.0, None)
    braking_left = np.minimum(remaining_time, braking)
    remaining = 0.5 * deceleration * braking_left**2 + speed * (remaining_time - braking_left)
    stop_s = stop_time * street.ego_speed + uniform(rng, config.stop_ahead)
    stop_s = min(stop_s, street.junction - config.junction_half_width - length / 2 - 1.0)  # not in the junction
    frames = street.frames
    return Trajectory(stop_s + remaining, _constant(-street.ego_lateral, frames), _constant(math.pi, frames),
                      {"behaviour": "stopping", "speed_mps": speed, "yaw_rate_rps": 0.0,
                       "deceleration_mps2": deceleration, "stop_time_s": stop_time, "final_speed_mps": 0.0})


def behaviour_function(name: str, config: TrafficConfig):
    """The trajectory sampler of a behaviour name of :data:`VARIED_BEHAVIOURS`."""
    table = {
        "ahead_same_speed": ahead_same_speed,
        "stopping": stopping,
        "crossing": crossing,
        "turning": turning,
        "oncoming_fast": oncoming(config.oncoming_fast_speed, config.fast_meeting_fraction, "oncoming_fast"),
        "oncoming_slow": oncoming(config.oncoming_slow_speed, config.meeting_fraction, "oncoming_slow"),
        "oncoming": oncoming(config.oncoming_speed, config.meeting_fraction, "oncoming"),
    }
    return table[name]


def footprint(trajectory: Trajectory, length: float, width: float) -> Rectangle:
    return Rectangle(np.stack([trajectory.s, trajectory.d], axis=-1), trajectory.theta, length, width)


def ego_footprint(street: Street, config: TrafficConfig) -> Rectangle:
    frames = street.frames
    centre = np.stack([street.ego_s - config.ego_centre_behind, _constant(street.ego_lateral, frames)], axis=-1)
    return Rectangle(centre, np.zeros(frames), config.ego_length, config.ego_width)


def varied_trajectories(
    rng: np.random.Generator, street: Street, config: TrafficConfig, sizes: list[tuple[float, float]],
    obstacles: list[Rectangle],
) -> list[Trajectory]:
    """One trajectory per car of size (length, width), behaviours from :data:`VARIED_BEHAVIOURS`
    in order, each redrawn until its footprint keeps ``config.clearance`` from the ego vehicle,
    the ``obstacles`` (parked cars) and the cars placed before it in every frame; when a car
    cannot be placed in ``config.attempts`` draws, all cars are drawn again (``config.restarts``
    times at most).

    Raises ValueError when no collision-free traffic was found.
    """
    for _ in range(config.restarts):
        trajectories = _place_in_order(rng, street, config, sizes, obstacles)
        if trajectories is not None:
            return trajectories
    raise ValueError(f"could not place {len(sizes)} moving cars without a collision ({config.restarts} tries of "
                     f"{config.attempts} draws per car); use fewer moving cars or more frames")


def _place_in_order(rng, street, config, sizes, obstacles) -> list[Trajectory] | None:
    placed: list[Rectangle] = [ego_footprint(street, config), *obstacles]
    trajectories = []
    for index, (length, width) in enumerate(sizes):
        sample = behaviour_function(VARIED_BEHAVIOURS[index % len(VARIED_BEHAVIOURS)], config)
        for _ in range(config.attempts):
            trajectory = sample(rng, street, config, length)
            candidate = footprint(trajectory, length, width)
            if not overlaps_any(candidate, placed, config.clearance).any():
                break
        else:
            return None
        placed.append(candidate)
        trajectories.append(trajectory)
    return trajectories


def alternating_trajectories(
    rng: np.random.Generator, frames: int, count: int, metres_per_frame: float, ego_lateral: float,
    oncoming_speed: tuple[float, float], meeting_fraction: tuple[float, float],
    ahead_speed: tuple[float, float], ahead_gap: tuple[float, float], ahead_min_gap: float,
) -> list[Trajectory]:
    """The original traffic: cars alternate oncoming (left lane) and ahead (ego lane, never
    closer than ``ahead_min_gap``). Speeds and gaps in metres per frame and metres."""
    frame_numbers = np.arange(frames, dtype=float)
    ego_s = frame_numbers * metres_per_frame
    trajectories = []
    for offset in range(count):
        if offset % 2 == 0:
            speed = uniform(rng, oncoming_speed)
            meeting = uniform(rng, meeting_fraction) * (frames - 1)
            s = meeting * metres_per_frame + speed * (meeting - frame_numbers)
            d, theta, name = -ego_lateral, math.pi, "oncoming"
        else:
            gap = uniform(rng, ahead_gap)
            slowest = metres_per_frame - (gap - ahead_min_gap) / max(frames - 1, 1)
            speed = max(uniform(rng, ahead_speed), slowest)
            s = ego_s + gap + (speed - metres_per_frame) * frame_numbers
            d, theta, name = ego_lateral, 0.0, "ahead"
        trajectories.append(Trajectory(s, _constant(d, frames), _constant(theta, frames),
                                       {"behaviour": name, "speed_mps": speed * FRAME_RATE, "yaw_rate_rps": 0.0}))
    return trajectories

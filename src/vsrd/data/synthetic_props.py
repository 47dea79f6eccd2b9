"""Static scenery of the synthetic street: poles, trees, buildings and walls, kept off the cars.

Road coordinates ``(s, d)`` as in :mod:`vsrd.data.synthetic_road`; metres.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import trimesh

from vsrd.conventions import INSTANCE_ID_FACTOR
from vsrd.data.synthetic_cars import Part, hull, uniform
from vsrd.data.synthetic_road import SEMANTIC_BUILDING, SEMANTIC_POLE, SEMANTIC_VEGETATION, SEMANTIC_WALL, Road, rigid, rotation_z

if TYPE_CHECKING:
    from vsrd.data.synthetic_scene import SceneConfig

@dataclass(frozen=True)
class Footprint:
    """An axis-aligned rectangle in road coordinates, for keeping props off cars."""

    s_low: float
    s_high: float
    d_low: float
    d_high: float

    def overlaps(self, other: "Footprint", margin: float) -> bool:
        return not (
            self.s_high + margin < other.s_low or other.s_high + margin < self.s_low
            or self.d_high + margin < other.d_low or other.d_high + margin < self.d_low
        )


SIDE_ROAD_MARGIN = 1.0
"""Props and buildings keep this distance (m) from a side road's edges."""


def scenery(
    road: Road, config: SceneConfig, rng: np.random.Generator, cars: list[Footprint], start: float, end: float,
    keep_clear: tuple[float, float] | None = None,
) -> list[Part]:
    """Poles, trees, buildings and walls along both sides, kept off the parked cars and off the
    ``keep_clear`` arc-length interval (a side road, both sides, any lateral offset)."""
    parts: list[Part] = []
    if keep_clear is not None:
        low, high = keep_clear[0] - SIDE_ROAD_MARGIN, keep_clear[1] + SIDE_ROAD_MARGIN
        cars = [*cars, Footprint(low, high, -1e6, 1e6)]
    for side in (-1, 1):
        parts += _along(rng, start, end, config.pole_spacing, lambda s: _pole(road, config, rng, side, s, cars))
        parts += _along(rng, start, end, config.tree_spacing, lambda s: _tree(road, config, rng, side, s, cars))
        s = start
        while s < end:
            length = uniform(rng, config.building_length)
            if keep_clear is not None and s < high and s + length > low:
                if s < low:  # a shorter building up to the side road
                    parts += _building(road, config, rng, side, s, low - s)
                s = high
                continue
            parts += _building(road, config, rng, side, s, length)
            s += length + (uniform(rng, config.building_gap) if rng.uniform() < config.building_gap_probability else 0.0)
    return parts


def _along(rng: np.random.Generator, start: float, end: float, spacing: tuple[float, float], make) -> list[Part]:
    parts: list[Part] = []
    s = start + uniform(rng, spacing) / 2
    while s < end:
        parts += make(s)
        s += uniform(rng, spacing)
    return parts


def _clear(footprint: Footprint, cars: list[Footprint], margin: float) -> bool:
    return not any(footprint.overlaps(car, margin=margin) for car in cars)


def _placed(mesh: trimesh.Trimesh, road: Road, s: float, d: float, yaw: float = 0.0) -> trimesh.Trimesh:
    xy = road.to_world(np.array(s), np.array(d))
    mesh.apply_transform(rigid(rotation_z(float(road.heading(np.array(s))) + yaw), np.array([xy[0], xy[1], 0.0])))
    return mesh


def _solid(mesh: trimesh.Trimesh, semantic: int, albedo: tuple[float, float, float]) -> Part:
    return Part(mesh, semantic * INSTANCE_ID_FACTOR, np.tile(np.array(albedo), (len(mesh.faces), 1)))


def _pole(road: Road, config: SceneConfig, rng: np.random.Generator, side: int, s: float, cars: list[Footprint]) -> list[Part]:
    radius, height = uniform(rng, config.pole_radius), uniform(rng, config.pole_height)
    d = side * uniform(rng, config.prop_lateral)
    if not _clear(Footprint(s - radius, s + radius, d - radius, d + radius), cars, config.prop_clearance):
        return []
    pole = trimesh.creation.cylinder(radius=radius, height=height, sections=12)
    pole.apply_translation((0.0, 0.0, height / 2))
    return [_solid(_placed(pole, road, s, d), SEMANTIC_POLE, (0.45, 0.45, 0.47))]


def _tree(road: Road, config: SceneConfig, rng: np.random.Generator, side: int, s: float, cars: list[Footprint]) -> list[Part]:
    trunk_radius, trunk_height = uniform(rng, config.trunk_radius), uniform(rng, config.trunk_height)
    crown_radius = uniform(rng, config.crown_radius)
    d = side * uniform(rng, config.prop_lateral)
    trunk_footprint = Footprint(s - trunk_radius, s + trunk_radius, d - trunk_radius, d + trunk_radius)
    if not _clear(trunk_footprint, cars, config.prop_clearance):
        return []
    trunk = trimesh.creation.cylinder(radius=trunk_radius, height=trunk_height + 0.5, sections=10)
    trunk.apply_translation((0.0, 0.0, (trunk_height + 0.5) / 2))
    crown = trimesh.creation.icosphere(subdivisions=1, radius=crown_radius)
    crown.vertices *= rng.uniform(config.crown_jitter[0], config.crown_jitter[1], size=crown.vertices.shape)
    crown = hull(crown.vertices)
    crown.apply_translation((0.0, 0.0, trunk_height + 0.8 * crown_radius))
    green = (0.12 + 0.08 * float(rng.uniform()), 0.30 + 0.1 * float(rng.uniform()), 0.10)
    return [
        _solid(_placed(trunk, road, s, d), SEMANTIC_VEGETATION, (0.30, 0.22, 0.14)),
        _solid(_placed(crown, road, s, d), SEMANTIC_VEGETATION, green),
    ]


def _building(road: Road, config: SceneConfig, rng: np.random.Generator, side: int, s: float, length: float) -> list[Part]:
    front = uniform(rng, config.building_setback)
    depth, height = uniform(rng, config.building_depth), uniform(rng, config.building_height)
    tone = float(rng.uniform(0.45, 0.85))
    colour = (tone, tone * float(rng.uniform(0.85, 1.0)), tone * float(rng.uniform(0.75, 0.95)))
    block = trimesh.creation.box(extents=(length, depth, height))
    block.apply_translation((0.0, 0.0, height / 2))
    parts = [_solid(_placed(block, road, s + length / 2, side * (front + depth / 2)), SEMANTIC_BUILDING, colour)]
    if rng.uniform() < config.wall_probability:
        wall_height = uniform(rng, config.wall_height)
        wall = trimesh.creation.box(extents=(length, config.wall_thickness, wall_height))
        wall.apply_translation((0.0, 0.0, wall_height / 2))
        wall_d = side * (config.sidewalk_outer + 0.5)
        parts.append(_solid(_placed(wall, road, s + length / 2, wall_d), SEMANTIC_WALL, (0.55, 0.50, 0.46)))
    return parts

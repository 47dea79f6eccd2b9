"""Exact ray casting of the synthetic street (Embree through trimesh) and per-car visibility.

One ray per pixel centre against the scene's meshes and an analytic ground plane ``z = 0``, so
a car's mask pixels are exactly the pixels whose centre ray hits its mesh.
Conventions: world z up, metres; camera = rectified cam0 (x right, y down, z forward).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import trimesh
from jaxtyping import Float, Int
from trimesh.ray.ray_pyembree import RayMeshIntersector

from vsrd.conventions import INSTANCE_ID_FACTOR
from vsrd.data.synthetic_config import SynthConfig, intrinsics
from vsrd.data.synthetic_cars import Car, Part
from vsrd.data.synthetic_road import SEMANTIC_ROAD, SEMANTIC_SIDEWALK, SEMANTIC_SKY, SEMANTIC_TERRAIN
from vsrd.data.synthetic_scene import Scene

UNIT_CUBE_VERTICES = np.array(
    [[0.5, 0.5, 0.5], [0.5, 0.5, -0.5], [0.5, -0.5, 0.5], [0.5, -0.5, -0.5],
     [-0.5, 0.5, -0.5], [-0.5, 0.5, 0.5], [-0.5, -0.5, -0.5], [-0.5, -0.5, 0.5]]
)
"""KITTI-360's vertex order of the box's unit cube (local x heading, y left, z up)."""

BOX_EDGES_KITTI360 = ((0, 5), (1, 4), (2, 7), (3, 6), (0, 1), (1, 3), (3, 2), (2, 0), (4, 5), (5, 7), (7, 6), (6, 4))
"""The 12 edges of :data:`UNIT_CUBE_VERTICES`."""

NEAR_PLANE = 0.05
"""Depth (m) at which moving-car boxes are clipped when finding the pixels they may cover."""



@dataclass
class _Caster:
    """Exact first-hit ray casting of a triangle soup with per-face values and albedo (Embree)."""

    mesh: trimesh.Trimesh
    values: np.ndarray
    albedo: np.ndarray
    intersector: RayMeshIntersector = field(init=False)

    def __post_init__(self) -> None:
        if len(self.values) != len(self.mesh.faces) or len(self.albedo) != len(self.mesh.faces):
            raise ValueError("one value and one albedo per face expected")
        self.intersector = RayMeshIntersector(self.mesh)

    @classmethod
    def from_parts(cls, parts: list[Part]) -> "_Caster":
        mesh = trimesh.util.concatenate([part.mesh for part in parts])
        values = np.concatenate([np.full(len(part.mesh.faces), part.value, dtype=np.int64) for part in parts])
        return cls(mesh, values, np.concatenate([part.albedo for part in parts]))

    def cast(self, origin: np.ndarray, directions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Distance along each unit ray to its first hit (inf for a miss) and the hit face (-1)."""
        origins = np.broadcast_to(origin, directions.shape)
        faces = self.intersector.intersects_first(origins, directions)
        distance = np.full(len(directions), np.inf)
        hit = faces >= 0
        normals = self.mesh.face_normals[faces[hit]]
        first_vertex = self.mesh.triangles[faces[hit], 0]
        along = np.einsum("ij,ij->i", normals, directions[hit])
        distance[hit] = np.einsum("ij,ij->i", normals, first_vertex - origin) / along
        return distance, faces


def _car_parts(cars: list[Car], frame: int) -> list[Part]:
    parts = []
    for car in cars:
        mesh = car.shape.mesh.copy()
        mesh.apply_transform(car.poses[frame])
        parts.append(Part(mesh, car.value, car.shape.albedo))
    return parts


def projected_extent(
    size_lwh: Float[np.ndarray, "3"],
    box_to_world: Float[np.ndarray, "4 4"],
    cam_to_world: Float[np.ndarray, "4 4"],
    intrinsics: Float[np.ndarray, "3 3"],
) -> Float[np.ndarray, "4"] | None:
    """Unclipped pixel extent ``(u_min, v_min, u_max, v_max)`` of a box's projection, or None if
    the box lies behind the camera. Edges are clipped at :data:`NEAR_PLANE` first, so boxes that
    reach behind the camera project correctly (KITTI-360 box frame: x heading, y left, z up)."""
    corners = (UNIT_CUBE_VERTICES * size_lwh) @ box_to_world[:3, :3].T + box_to_world[:3, 3]
    world_to_camera = np.linalg.inv(cam_to_world)
    camera = corners @ world_to_camera[:3, :3].T + world_to_camera[:3, 3]
    edges = np.array(BOX_EDGES_KITTI360)
    start, end = camera[edges[:, 0]], camera[edges[:, 1]]
    crosses = (start[:, 2] - NEAR_PLANE) * (end[:, 2] - NEAR_PLANE) < 0
    fraction = (NEAR_PLANE - start[crosses, 2]) / (end[crosses, 2] - start[crosses, 2])
    crossing = start[crosses] + fraction[:, None] * (end[crosses] - start[crosses])
    candidates = np.concatenate([camera[camera[:, 2] >= NEAR_PLANE], crossing])
    if len(candidates) == 0:
        return None
    pixels = candidates @ intrinsics.T
    pixels = pixels[:, :2] / pixels[:, 2:]
    return np.concatenate([pixels.min(axis=0), pixels.max(axis=0)])


@dataclass(frozen=True)
class CarVisibility:
    """How much of a car a frame shows.

    Attributes:
        value: the car's instance-map value (26 * 1000 + instanceId).
        visible_pixels: its pixels in the clean instance map.
        silhouette_pixels: its pixels were it alone in the scene (inside the image).
        occlusion: ``1 - visible / silhouette``, in [0, 1].
        truncation: share of its projected 3D box's area outside the image, in [0, 1].
    """

    value: int
    visible_pixels: int
    silhouette_pixels: int
    occlusion: float
    truncation: float


@dataclass(frozen=True)
class RenderedFrame:
    """One rendered frame: (H, W, 3) uint8 RGB, (H, W) int64 instance-map values and (H, W)
    ray distance in metres (inf for sky)."""

    rgb: np.ndarray
    values: np.ndarray
    distance: np.ndarray


class Renderer:
    """Renders frames of a :class:`Scene`: static geometry is indexed once, moving cars per frame."""

    def __init__(self, scene: Scene, config: SynthConfig):
        self.scene, self.config = scene, config
        self.intrinsics, self.image_size = intrinsics(config)
        width, height = self.image_size
        columns, rows = np.meshgrid(np.arange(width, dtype=float), np.arange(height, dtype=float))
        pixels = np.stack([columns.ravel(), rows.ravel(), np.ones(width * height)], axis=-1)
        rays = pixels @ np.linalg.inv(self.intrinsics).T
        self.camera_rays = rays / np.linalg.norm(rays, axis=-1, keepdims=True)
        parked = [car for car in scene.cars if not car.moving]
        self.moving = [car for car in scene.cars if car.moving]
        self.static = _Caster.from_parts(scene.props + _car_parts(parked, 0))
        self.sun = np.array(config.sun_direction) / np.linalg.norm(config.sun_direction)
        self._parked_casters = {car.instance_id: _Caster.from_parts(_car_parts([car], 0)) for car in parked}
        _ = self.static.mesh.face_normals, self.static.mesh.triangles  # fill trimesh's caches before threads share them

    def render(self, frame: int, cam_to_world: Float[np.ndarray, "4 4"], rng: np.random.Generator) -> RenderedFrame:
        """Render the frame seen from the (true) pose ``cam_to_world``."""
        width, height = self.image_size
        origin = cam_to_world[:3, 3]
        directions = np.einsum("ij,kj->ik", self.camera_rays, cam_to_world[:3, :3])  # no BLAS threads
        count = len(directions)
        distance, faces = self.static.cast(origin, directions)
        values = np.full(count, SEMANTIC_SKY * INSTANCE_ID_FACTOR, dtype=np.int64)
        albedo = np.zeros((count, 3), dtype=np.float32)
        normals = np.zeros((count, 3), dtype=np.float32)
        hit = np.flatnonzero(faces >= 0)
        values[hit] = self.static.values[faces[hit]]
        albedo[hit] = self.static.albedo[faces[hit]]
        normals[hit] = self.static.mesh.face_normals[faces[hit]]
        rays = self._moving_car_rays(frame, cam_to_world)
        if rays.size:
            dynamic = _Caster.from_parts(_car_parts(self.moving, frame))
            dynamic_distance, dynamic_faces = dynamic.cast(origin, directions[rays])
            nearer = dynamic_distance < distance[rays]
            chosen, pixels = dynamic_faces[nearer], rays[nearer]
            distance[pixels] = dynamic_distance[nearer]
            values[pixels] = dynamic.values[chosen]
            albedo[pixels] = dynamic.albedo[chosen]
            normals[pixels] = dynamic.mesh.face_normals[chosen]
        self._ground(origin, directions, distance, values, albedo, normals)

        sun = self.sun.astype(np.float32)
        normal_dot_sun = np.einsum("ij,j->i", normals, sun)
        normal_dot_ray = np.einsum("ij,ij->i", normals, directions.astype(np.float32))
        lit = np.where(normal_dot_ray * normal_dot_sun < 0, np.abs(normal_dot_sun), 0.0)  # two-sided Lambert
        shade = self.config.ambient + (1 - self.config.ambient) * lit
        sky = ~np.isfinite(distance)
        haze = (1.0 - np.exp(-np.where(sky, 0.0, distance) / self.config.haze_distance)).astype(np.float32)
        horizon, zenith = np.array(self.config.palette.horizon), np.array(self.config.palette.zenith)
        colour = albedo * (shade * (1 - haze))[:, None] + horizon.astype(np.float32) * haze[:, None]
        elevation = (np.clip(directions[sky, 2], 0.0, 1.0) ** 0.6).astype(np.float32)[:, None]
        colour[sky] = horizon + (zenith - horizon) * elevation
        levels = colour * 255.0 + self.config.pixel_noise * rng.standard_normal(colour.shape, dtype=np.float32)
        rgb = np.clip(np.rint(levels), 0, 255).astype(np.uint8).reshape(height, width, 3)
        return RenderedFrame(rgb, values.reshape(height, width), distance.reshape(height, width))

    def _moving_car_rays(self, frame: int, cam_to_world: np.ndarray) -> np.ndarray:
        """Indices of the pixels inside the projected boxes of the moving cars: only those rays
        can hit them."""
        width, height = self.image_size
        covered = np.zeros((height, width), dtype=bool)
        for car in self.moving:
            window = self._pixel_window(car, frame, cam_to_world)
            if window is not None:
                covered[window] = True
        return np.flatnonzero(covered.ravel())

    def _pixel_window(self, car: Car, frame: int, cam_to_world: np.ndarray) -> tuple[slice, slice] | None:
        """(rows, columns) slices of the image that contain the car's projected box, or None."""
        extent = projected_extent(car.shape.size_lwh, car.poses[frame], cam_to_world, self.intrinsics)
        if extent is None:
            return None
        width, height = self.image_size
        low = np.clip(np.floor(extent[:2]) - 1, 0, (width, height)).astype(int)
        high = np.clip(np.ceil(extent[2:]) + 2, 0, (width, height)).astype(int)
        if (high <= low).any():
            return None
        return slice(low[1], high[1]), slice(low[0], high[0])

    def visibility(
        self, frame: int, cam_to_world: Float[np.ndarray, "4 4"], values: Int[np.ndarray, "H W"]
    ) -> dict[int, CarVisibility]:
        """Occlusion and truncation of every car whose box projects into the frame.

        Each car is ray cast alone inside its projected box: its unoccluded silhouette, compared
        with its pixels in the (clean) instance map ``values`` (H, W), gives the occlusion.
        """
        width, height = self.image_size
        origin = cam_to_world[:3, 3]
        result = {}
        for car in self.scene.cars:
            window = self._pixel_window(car, frame, cam_to_world)
            if window is None:
                continue
            rows, columns = np.mgrid[window]
            pixels = (rows * width + columns).ravel()
            directions = np.einsum("ij,kj->ik", self.camera_rays[pixels], cam_to_world[:3, :3])
            alone = self._alone_caster(car, frame)
            distance, _ = alone.cast(origin, directions)
            silhouette = int(np.isfinite(distance).sum())
            if silhouette == 0:
                continue
            visible = int((values.ravel()[pixels] == car.value).sum())
            extent = projected_extent(car.shape.size_lwh, car.poses[frame], cam_to_world, self.intrinsics)
            full_area = float(np.prod(extent[2:] - extent[:2]))
            clipped = np.clip(extent, 0, (width - 1, height - 1, width - 1, height - 1))
            inside_area = float(np.prod(np.clip(clipped[2:] - clipped[:2], 0, None)))
            truncation = 1.0 - inside_area / full_area if full_area > 0 else 1.0
            result[car.value] = CarVisibility(car.value, visible, silhouette, 1.0 - visible / silhouette, truncation)
        return result

    def _alone_caster(self, car: Car, frame: int) -> "_Caster":
        if car.moving:
            return _Caster.from_parts(_car_parts([car], frame))
        return self._parked_casters[car.instance_id]

    def _ground(self, origin, directions, distance, values, albedo, normals) -> None:
        """Intersect the rays with the ground plane z = 0 and fill road, sidewalk or terrain."""
        scene_config, palette = self.config.scene, self.config.palette
        downward = directions[:, 2] < -1e-9
        ground_distance = np.full(len(directions), np.inf)
        ground_distance[downward] = -origin[2] / directions[downward, 2]
        ground = (ground_distance < distance) & (ground_distance < self.config.max_ground_distance)
        points = origin[None, :2] + ground_distance[ground, None] * directions[ground, :2]
        s, d = self.scene.road.to_road(points)
        lateral = np.abs(d)
        on_road = lateral < scene_config.kerb
        if self.scene.junction is not None:  # the side road's surface
            on_road |= np.abs(s - self.scene.junction) < self.scene.junction_half_width
        semantic = np.where(
            on_road, SEMANTIC_ROAD,
            np.where(lateral < scene_config.sidewalk_outer, SEMANTIC_SIDEWALK, SEMANTIC_TERRAIN),
        )
        colour = np.where(
            (semantic == SEMANTIC_ROAD)[:, None], np.array(palette.road),
            np.where((semantic == SEMANTIC_SIDEWALK)[:, None], np.array(palette.sidewalk), np.array(palette.terrain)),
        )
        centre_line = (lateral < palette.marking_half_width) & (np.mod(s, palette.dash_period) < palette.dash_length)
        edge_line = np.abs(lateral - scene_config.lane_half_width) < palette.marking_half_width
        colour = np.where((centre_line | edge_line)[:, None], np.array(palette.marking), colour)
        distance[ground] = ground_distance[ground]
        values[ground] = semantic * INSTANCE_ID_FACTOR
        albedo[ground] = colour
        normals[ground] = (0.0, 0.0, 1.0)



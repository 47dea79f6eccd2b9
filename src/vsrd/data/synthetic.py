"""Synthetic KITTI-360-like benchmark: render a street scene and write it in the KITTI-360 layout.

``generate_sequence(root, config)`` writes exactly what :mod:`vsrd.data.kitti360` reads (see
DESIGN.md, "KITTI-360 layout"): calibration, noisy and true poses, 8-bit RGB images, 16-bit
instance maps and the 3D box XML. Rendering is exact ray casting of procedural meshes (Embree
through trimesh's ``RayMeshIntersector``) against an analytic ground plane: one ray per pixel
centre, so a car's mask pixels are exactly the pixels whose centre ray hits its mesh, and its
GT box is the mesh's tight box. Same config (seed included) gives the same bytes.

Conventions: world z up, metres; camera = rectified cam0 (x right, y down, z forward); pixel
centres at integer coordinates.
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
import trimesh
from jaxtyping import Float, Int
from PIL import Image
from scipy.spatial.transform import Rotation
from tqdm import tqdm
from trimesh.ray.ray_pyembree import RayMeshIntersector

from vsrd.conventions import INSTANCE_ID_FACTOR, KITTI360_CAR_KITTI_ID, KITTI360_CAR_SEMANTIC_ID
from vsrd.data.kitti_labels import write_text_atomic
from vsrd.data.synthetic_scene import (
    CAMERA_IN_VEHICLE,
    SEMANTIC_ROAD,
    SEMANTIC_SIDEWALK,
    SEMANTIC_SKY,
    SEMANTIC_TERRAIN,
    Car,
    Part,
    Scene,
    SceneConfig,
    build_scene,
    rigid,
)


@dataclass(frozen=True)
class Palette:
    """Colours of the sky and the ground (linear RGB in [0, 1]) and the road markings' layout."""

    horizon: tuple[float, float, float] = (0.78, 0.84, 0.90)
    """Sky colour at the horizon; far surfaces fade towards it (haze)."""
    zenith: tuple[float, float, float] = (0.33, 0.52, 0.84)
    """Sky colour straight up."""
    road: tuple[float, float, float] = (0.30, 0.30, 0.31)
    """Asphalt albedo."""
    marking: tuple[float, float, float] = (0.85, 0.85, 0.82)
    """Lane-marking albedo."""
    sidewalk: tuple[float, float, float] = (0.58, 0.56, 0.53)
    """Sidewalk albedo."""
    terrain: tuple[float, float, float] = (0.32, 0.40, 0.20)
    """Terrain (grass) albedo beyond the sidewalk."""
    marking_half_width: float = 0.08
    """Half width of the painted lines (m)."""
    dash_period: float = 9.0
    """Centre-line dash period (m)."""
    dash_length: float = 3.0
    """Painted length of each centre-line dash (m)."""


@dataclass(frozen=True)
class SynthConfig:
    """What to generate. Every field has a default; the default scene is a 60-frame drive."""

    seed: int = 0
    """Random seed; the same config gives byte-identical files."""
    sequence_number: int = 0
    """Sequence number: the sequence is named ``2013_05_28_drive_{number:04d}_sync``."""
    frames: int = 60
    """Number of frames (the ego camera drives about 1 m per frame)."""
    parked_cars: int = 16
    """Cars parked along both sides of the road."""
    moving_cars: int = 2
    """Moving cars, alternating oncoming (left lane) and ahead (ego lane)."""
    half_resolution: bool = False
    """Render 704x188 with halved intrinsics instead of KITTI-360's 1408x376."""
    pose_noise_translation: float = 0.0
    """Standard deviation (m, per axis) of the noise added to the poses in ``cam0_to_world.txt``."""
    pose_noise_rotation: float = 0.0
    """Standard deviation (degrees, per axis of a rotation vector) of the pose noise."""
    mask_morphology_px: int = 0
    """Each car mask in each frame is eroded or dilated by a random radius in [-k, k] pixels."""
    mask_blur_px: float = 0.0
    """Gaussian blur (sigma, pixels) of each car mask, re-thresholded at 0.5: wobbly boundaries."""
    mask_min_area_px: int = 0
    """Car masks smaller than this many pixels are dropped from the instance maps."""
    mask_drop_probability: float = 0.0
    """Probability that a car mask is dropped from a frame (a missed detection)."""
    focal_length: float = 552.554261
    """Full-resolution focal length (pixels); KITTI-360's value by default."""
    principal_point: tuple[float, float] = (682.049453, 238.769549)
    """Full-resolution principal point (cx, cy), pixels."""
    image_size: tuple[int, int] = (1408, 376)
    """Full-resolution (width, height), pixels."""
    stereo_baseline: float = 0.59
    """Baseline (m) written into the ``_01`` calibration lines (the generator renders cam0 only)."""
    camera_in_imu: tuple[float, float, float] = (1.575, 0.004, -0.65)
    """Position of cam0 in the IMU/pose frame (m), for ``calib_cam_to_pose.txt`` and ``poses.txt``."""
    sun_direction: tuple[float, float, float] = (0.45, 0.35, 0.82)
    """Direction towards the sun (world frame), for Lambertian shading."""
    ambient: float = 0.45
    """Ambient share of the shading; the rest is Lambertian."""
    haze_distance: float = 350.0
    """Distance (m) over which far surfaces fade towards the horizon colour by a factor 1/e."""
    max_ground_distance: float = 400.0
    """Ground farther than this (m) is drawn as sky (the horizon)."""
    pixel_noise: float = 1.5
    """Standard deviation of the RGB noise, in 8-bit levels."""
    png_compress_level: int = 1
    """zlib level of every PNG (fixed, so the bytes are reproducible)."""
    write_visibility: bool = True
    """Write each car's occlusion and truncation per frame to ``synthetic/<seq>/visibility.json``
    (ground truth, like the 3D boxes: for evaluation subsets, never for labeling)."""
    progress: bool = True
    """Show a progress bar over frames."""
    workers: int = 2
    """Threads rendering frames in parallel (Embree, numpy and zlib release the GIL); the output
    does not depend on it."""
    scene: SceneConfig = field(default_factory=SceneConfig)
    """Street layout: road, parking, moving cars, props."""
    palette: Palette = field(default_factory=Palette)
    """Sky and ground colours, road markings."""

    @property
    def sequence_name(self) -> str:
        return f"2013_05_28_drive_{self.sequence_number:04d}_sync"


DEFAULT_DEMO_CONFIG = SynthConfig(seed=7, frames=48, parked_cars=12, moving_cars=2)
"""The embedded scene of ``vsrd demo``: 48 frames at full resolution, cars on both sides, one
oncoming car and one ahead."""


@dataclass(frozen=True)
class SynthSummary:
    """What :func:`generate_sequence` wrote.

    Attributes:
        sequence: sequence name.
        root: dataset root (KITTI-360 layout).
        frames: frames written.
        cars: cars in the scene (parked and moving).
        moving_cars: moving cars among them.
        seconds: wall time of the generation.
    """

    sequence: str
    root: Path
    frames: int
    cars: int
    moving_cars: int
    seconds: float


# Stream ids: one random stream per purpose (and per frame), so e.g. mask noise does not change
# the scene and frames can be rendered in any order.
_SCENE_STREAM, _POSE_STREAM, _MASK_STREAM, _PIXEL_STREAM = 0, 1, 2, 3



def intrinsics(config: SynthConfig) -> tuple[np.ndarray, tuple[int, int]]:
    """(3, 3) pinhole matrix and (width, height) of the rendered images.

    Half resolution keeps the pixel-centre convention: ``u_half = (u + 0.5) / 2 - 0.5``.
    """
    fx, (cx, cy), (width, height) = config.focal_length, config.principal_point, config.image_size
    if config.half_resolution:
        fx, cx, cy, width, height = fx / 2, (cx + 0.5) / 2 - 0.5, (cy + 0.5) / 2 - 0.5, width // 2, height // 2
    matrix = np.array([[fx, 0.0, cx], [0.0, fx, cy], [0.0, 0.0, 1.0]])
    return matrix, (width, height)


def cam_to_pose(config: SynthConfig) -> np.ndarray:
    """(4, 4) cam0-to-IMU transform (IMU frame: x forward, y left, z up)."""
    return rigid(CAMERA_IN_VEHICLE, np.array(config.camera_in_imu))


def perturbed_poses(
    poses: Float[np.ndarray, "F 4 4"], translation_std: float, rotation_std_deg: float, rng: np.random.Generator
) -> Float[np.ndarray, "F 4 4"]:
    """(F, 4, 4) poses ``pose @ delta`` with a random small rigid ``delta`` in the camera frame."""
    noisy = poses.copy()
    for index in range(len(poses)):
        rotation = Rotation.from_rotvec(rng.normal(0.0, math.radians(rotation_std_deg), size=3)).as_matrix()
        delta = rigid(rotation, rng.normal(0.0, translation_std, size=3))
        noisy[index] = poses[index] @ delta
    return noisy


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
        semantic = np.where(
            lateral < scene_config.kerb, SEMANTIC_ROAD,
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


def noisy_instance_map(
    values: Int[np.ndarray, "H W"], distance: Float[np.ndarray, "H W"], config: SynthConfig, rng: np.random.Generator
) -> Int[np.ndarray, "H W"]:
    """Apply the mask-noise knobs to the car instances of an instance map.

    Cars are redrawn far to near, each eroded or dilated, blurred, or dropped; pixels a car loses
    become 0 (unlabelled). Other classes are untouched. ``values``: (H, W) int64; ``distance``:
    (H, W) metres, used for the drawing order.
    """
    car_low = KITTI360_CAR_SEMANTIC_ID * INSTANCE_ID_FACTOR
    is_car = (values > car_low) & (values < car_low + INSTANCE_ID_FACTOR)
    car_values = np.unique(values[is_car])
    noisy = np.where(is_car, 0, values)
    order = sorted(car_values, key=lambda value: -float(np.mean(distance[values == value])))
    for value in order:
        mask = (values == value).astype(np.uint8)
        if config.mask_morphology_px > 0:
            radius = int(rng.integers(-config.mask_morphology_px, config.mask_morphology_px + 1))
            if radius:
                kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * abs(radius) + 1, 2 * abs(radius) + 1))
                mask = cv2.dilate(mask, kernel) if radius > 0 else cv2.erode(mask, kernel)
        if config.mask_blur_px > 0:
            blurred = cv2.GaussianBlur(mask.astype(np.float32), (0, 0), config.mask_blur_px)
            mask = (blurred >= 0.5).astype(np.uint8)
        dropped = rng.uniform() < config.mask_drop_probability
        if dropped or int(mask.sum()) < max(config.mask_min_area_px, 1):
            continue
        noisy[mask.astype(bool)] = value
    return noisy


def _has_mask_noise(config: SynthConfig) -> bool:
    return (config.mask_morphology_px > 0 or config.mask_blur_px > 0 or config.mask_min_area_px > 0
            or config.mask_drop_probability > 0)


def _numbers(values) -> str:
    return " ".join(f"{float(v):.12g}" for v in np.asarray(values).ravel())


def _write_png(path: Path, array: np.ndarray, compress_level: int) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    image = Image.fromarray(array.astype(np.uint16) if array.ndim == 2 else array)
    temporary = path.with_name(path.name + ".tmp")
    image.save(temporary, format="PNG", compress_level=compress_level)
    temporary.replace(path)


def write_calibration(root: Path, config: SynthConfig) -> None:
    """``calibration/perspective.txt`` and ``calibration/calib_cam_to_pose.txt``."""
    matrix, (width, height) = intrinsics(config)
    lines = []
    for camera, baseline in (("00", 0.0), ("01", config.stereo_baseline)):
        projection = np.concatenate([matrix, np.array([[-matrix[0, 0] * baseline], [0.0], [0.0]])], axis=1)
        lines += [
            f"S_rect_{camera}: {width:.6e} {height:.6e}",
            f"R_rect_{camera}: " + " ".join(f"{v:.9e}" for v in np.eye(3).ravel()),
            f"P_rect_{camera}: " + " ".join(f"{v:.9e}" for v in projection.ravel()),
        ]
    write_text_atomic(root / "calibration" / "perspective.txt", "\n".join(lines) + "\n")
    cam0 = cam_to_pose(config)
    cam1 = cam0 @ rigid(np.eye(3), np.array([config.stereo_baseline, 0.0, 0.0]))
    text = "".join(f"image_{camera}: {_numbers(pose[:3])}\n" for camera, pose in (("00", cam0), ("01", cam1)))
    write_text_atomic(root / "calibration" / "calib_cam_to_pose.txt", text)


def write_poses(root: Path, sequence: str, poses: np.ndarray, true_poses: np.ndarray, config: SynthConfig) -> None:
    """``cam0_to_world.txt`` (as recorded: noisy), ``cam0_to_world_true.txt`` (clean) and
    ``poses.txt`` (IMU to world, consistent with ``calib_cam_to_pose.txt`` and the recorded poses)."""
    folder = root / "data_poses" / sequence
    pose_to_cam = np.linalg.inv(cam_to_pose(config))
    write_text_atomic(folder / "cam0_to_world.txt", "".join(f"{i} {_numbers(p)}\n" for i, p in enumerate(poses)))
    write_text_atomic(folder / "cam0_to_world_true.txt", "".join(f"{i} {_numbers(p)}\n" for i, p in enumerate(true_poses)))
    write_text_atomic(folder / "poses.txt", "".join(f"{i} {_numbers((p @ pose_to_cam)[:3])}\n" for i, p in enumerate(poses)))


UNIT_CUBE_VERTICES = np.array(
    [[0.5, 0.5, 0.5], [0.5, 0.5, -0.5], [0.5, -0.5, 0.5], [0.5, -0.5, -0.5],
     [-0.5, 0.5, -0.5], [-0.5, 0.5, 0.5], [-0.5, -0.5, -0.5], [-0.5, -0.5, 0.5]]
)
"""KITTI-360's vertex order of the box's unit cube (local x heading, y left, z up)."""

BOX_EDGES_KITTI360 = ((0, 5), (1, 4), (2, 7), (3, 6), (0, 1), (1, 3), (3, 2), (2, 0), (4, 5), (5, 7), (7, 6), (6, 4))
"""The 12 edges of :data:`UNIT_CUBE_VERTICES`."""

NEAR_PLANE = 0.05
"""Depth (m) at which moving-car boxes are clipped when finding the pixels they may cover."""


def _cube_faces() -> np.ndarray:
    """(12, 3) outward triangles of :data:`UNIT_CUBE_VERTICES`."""
    triangles = []
    for axis in range(3):
        for sign in (1.0, -1.0):
            corner_ids = [i for i, v in enumerate(UNIT_CUBE_VERTICES) if v[axis] == sign * 0.5]
            centre = UNIT_CUBE_VERTICES[corner_ids].mean(axis=0)
            u_axis, v_axis = [a for a in range(3) if a != axis]
            angles = [math.atan2(UNIT_CUBE_VERTICES[i][v_axis] - centre[v_axis], UNIT_CUBE_VERTICES[i][u_axis] - centre[u_axis]) for i in corner_ids]
            ring = [corner_ids[i] for i in np.argsort(angles)]
            for triangle in ((ring[0], ring[1], ring[2]), (ring[0], ring[2], ring[3])):
                a, b, c = (UNIT_CUBE_VERTICES[i] for i in triangle)
                outward = np.dot(np.cross(b - a, c - a), centre) > 0
                triangles.append(triangle if outward else (triangle[0], triangle[2], triangle[1]))
    return np.array(triangles)


def _opencv_matrix(name: str, matrix: np.ndarray, dtype: str) -> str:
    rows, cols = matrix.shape
    data = " ".join(f"{int(v)}" if dtype == "u" else f"{float(v):.12g}" for v in matrix.ravel())
    return (f"  <{name} type_id=\"opencv-matrix\">\n    <rows>{rows}</rows>\n    <cols>{cols}</cols>\n"
            f"    <dt>{dtype}</dt>\n    <data>\n      {data}</data></{name}>\n")


def boxes_xml(cars: list[Car], frames: int) -> str:
    """The 3D box XML (OpenCV storage) of the cars: one element per static car (timestamp -1) and
    one per frame of each moving car (timestamp = frame). ``transform = [R diag(l, w, h) | t]``."""
    faces = _cube_faces()
    elements = []
    for car in cars:
        stamps = range(frames) if car.moving else [-1]
        for stamp in stamps:
            pose = car.poses[max(stamp, 0)]
            transform = np.eye(4)
            transform[:3, :3] = pose[:3, :3] @ np.diag(car.shape.size_lwh)
            transform[:3, 3] = pose[:3, 3]
            index = len(elements)
            elements.append(
                f"<object{index + 1} type_id=\"opencv-matrix\">\n"
                + _opencv_matrix("transform", transform, "f")
                + _opencv_matrix("vertices", UNIT_CUBE_VERTICES, "f")
                + _opencv_matrix("faces", faces, "u")
                + "  <label>car</label>\n  <category>vehicle</category>\n"
                + f"  <semanticId>{KITTI360_CAR_KITTI_ID}</semanticId>\n  <instanceId>{car.instance_id}</instanceId>\n"
                + f"  <index>{index}</index>\n  <timestamp>{stamp}</timestamp>\n  <dynamic>{int(car.moving)}</dynamic>\n"
                + f"  <start_frame>0</start_frame>\n  <end_frame>{frames - 1}</end_frame>\n"
                + f"</object{index + 1}>\n"
            )
    return "<?xml version=\"1.0\"?>\n<opencv_storage>\n" + "".join(elements) + "</opencv_storage>\n"


def visibility_json(visibility: dict[int, dict[int, CarVisibility]]) -> str:
    """``{"<frame>": {"<instance-map value>": {visible_pixels, silhouette_pixels, occlusion,
    truncation}}}`` with 6-decimal fractions (byte-stable)."""
    document = {
        str(frame): {
            str(value): {
                "visible_pixels": seen.visible_pixels,
                "silhouette_pixels": seen.silhouette_pixels,
                "occlusion": round(seen.occlusion, 6),
                "truncation": round(seen.truncation, 6),
            }
            for value, seen in sorted(cars.items())
        }
        for frame, cars in sorted(visibility.items())
    }
    return json.dumps(document, indent=1) + "\n"


_RUNTIME_FIELDS = ("progress", "workers")
"""Config fields that do not change the output; left out of the saved config so it stays byte-stable."""


def config_json(config: SynthConfig) -> str:
    """The resolved generator config as written to synthetic/<seq>/config.json (byte-stable)."""
    resolved = {k: v for k, v in dataclasses.asdict(config).items() if k not in _RUNTIME_FIELDS}
    return json.dumps(resolved, indent=2, sort_keys=True) + "\n"


def _remove_frame_files(folder: Path) -> None:
    """Delete the frame files (``<10 digits>.png``) a previous run wrote into ``folder``."""
    if folder.is_dir():
        for path in folder.glob("*.png"):
            if len(path.stem) == 10 and path.stem.isdigit():
                path.unlink()


def make_scene(config: SynthConfig) -> Scene:
    """The scene a config describes (deterministic in ``config.seed``)."""
    return build_scene(config.scene, config.frames, config.parked_cars, config.moving_cars,
                       np.random.default_rng([config.seed, _SCENE_STREAM]))


def generate_sequence(root: Path | str, config: SynthConfig = SynthConfig()) -> SynthSummary:
    """Generate one synthetic sequence under ``root`` in the KITTI-360 layout.

    Writes calibration, poses (recorded = noisy, ``cam0_to_world_true.txt`` = clean), RGB images,
    instance maps (with the mask noise applied), ``data_3d_bboxes/train/<seq>.xml``, the resolved
    config in ``synthetic/<seq>/config.json`` and (optionally) per-frame car occlusion and
    truncation in ``synthetic/<seq>/visibility.json``. Returns a summary.
    """
    if config.frames < 1:
        raise ValueError("frames must be >= 1")
    if config.parked_cars + config.moving_cars >= INSTANCE_ID_FACTOR:
        raise ValueError(f"at most {INSTANCE_ID_FACTOR - 1} cars fit the instance-map encoding")
    started = time.perf_counter()
    root = Path(root)
    sequence = config.sequence_name
    scene = make_scene(config)
    true_poses = scene.camera_to_world
    recorded = true_poses
    if config.pose_noise_translation > 0 or config.pose_noise_rotation > 0:
        recorded = perturbed_poses(true_poses, config.pose_noise_translation, config.pose_noise_rotation,
                                   np.random.default_rng([config.seed, _POSE_STREAM]))
    write_calibration(root, config)
    write_poses(root, sequence, recorded, true_poses, config)
    renderer = Renderer(scene, config)
    image_folder = root / "data_2d_raw" / sequence / "image_00" / "data_rect"
    instance_folder = root / "data_2d_semantics" / "train" / sequence / "image_00" / "instance"
    for folder in (image_folder, instance_folder):  # a shorter rerun must not leave stale frames behind
        _remove_frame_files(folder)

    def write_frame(frame: int) -> dict[int, CarVisibility]:
        rendered = renderer.render(frame, true_poses[frame], np.random.default_rng([config.seed, _PIXEL_STREAM, frame]))
        values = rendered.values
        seen = renderer.visibility(frame, true_poses[frame], values) if config.write_visibility else {}
        if _has_mask_noise(config):
            mask_rng = np.random.default_rng([config.seed, _MASK_STREAM, frame])
            values = noisy_instance_map(values, rendered.distance, config, mask_rng)
        _write_png(image_folder / f"{frame:010d}.png", rendered.rgb, config.png_compress_level)
        _write_png(instance_folder / f"{frame:010d}.png", values, config.png_compress_level)
        return seen

    visibility = {}
    progress = tqdm(total=config.frames, desc=f"synth {sequence}", unit="frame", disable=not config.progress)
    with progress, ThreadPoolExecutor(max_workers=max(config.workers, 1)) as pool:
        for frame, seen in enumerate(pool.map(write_frame, range(config.frames))):
            visibility[frame] = seen
            progress.update()
    write_text_atomic(root / "data_3d_bboxes" / "train" / f"{sequence}.xml", boxes_xml(scene.cars, config.frames))
    write_text_atomic(root / "synthetic" / sequence / "config.json", config_json(config))
    if config.write_visibility:
        write_text_atomic(root / "synthetic" / sequence / "visibility.json", visibility_json(visibility))
    moving = sum(car.moving for car in scene.cars)
    return SynthSummary(sequence, root, config.frames, len(scene.cars), moving, time.perf_counter() - started)

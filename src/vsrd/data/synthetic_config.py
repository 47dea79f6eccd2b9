"""What ``vsrd synth`` generates: the generator's config, its presets and the camera it implies.

Conventions: world z up, metres; camera = rectified cam0 (x right, y down, z forward); pixel
centres at integer coordinates.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields, replace
from typing import Annotated, Literal

import numpy as np
import tyro

from vsrd.data.kitti360_layout import sequence_name
from vsrd.data.synthetic_road import CAMERA_IN_VEHICLE, rigid
from vsrd.data.synthetic_scene import SceneConfig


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
    noise_seed: int | None = None
    """Seed of the noise streams only (pose noise and drift, mask and segmenter noise, id switches and splits): another value gives the same scene, images and exact instance maps with another noise draw. None = --seed (the output of a config without it)."""
    sequence_number: Annotated[int, tyro.conf.arg(aliases=("--sequence",))] = 0
    """Sequence number: the sequence is named ``2013_05_28_drive_{number:04d}_sync``."""
    frames: int = 60
    """Number of frames (the ego camera drives about 1 m per frame)."""
    parked_cars: int = 16
    """Cars parked along both sides of the road."""
    moving_cars: int = 2
    """Moving cars (see --traffic)."""
    traffic: Literal["alternating", "varied"] = "alternating"
    """How moving cars behave. alternating: oncoming (left lane) and ahead (ego lane) in turn (the original scene). varied: car by car ahead at the ego's speed, stopping (oncoming, brakes to 0), oncoming slow (2-5 m/s), crossing the street at a junction ahead, turning right from the side road into the oncoming lane, oncoming fast (12-15 m/s) and medium (6-11 m/s), no two cars overlapping in any frame (needs about 30 frames or more). Each moving car's claimed motion goes to synthetic/<seq>/traffic.json."""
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
    mask_head_resolution: int = 0
    """Low-resolution mask head: each car mask's box is resampled to an NxN grid and back (bilinear, threshold 0.5), as a 28x28 Mask R-CNN head; details finer than box/N vanish. 0 = off."""
    mask_jitter_px: float = 0.0
    """Smooth boundary jitter: each car's boundary moves in or out by a smooth random field of this standard deviation (pixels). 0 = off."""
    mask_jitter_scale_px: float = 8.0
    """Correlation length (Gaussian sigma, pixels) of the boundary jitter."""
    mask_miss_area_px: float = 0.0
    """Missed masks: each car mask is dropped with probability exp(-area / A) for this A (pixels): small (often occluded) cars go missing most. 0 = off."""
    mask_id_switch_probability: float = 0.0
    """Id switches: per car and frame, the probability that its track id changes to a new id from that frame on."""
    mask_split_probability: float = 0.0
    """Splits: per car and frame, the probability that its mask is cut in two at a random column, the right part under a new id in that frame only."""
    mask_false_positives: float = 0.0
    """False positives: mean number (Poisson) of blobs per frame labelled as cars with a new id each, on non-car pixels."""
    mask_false_positive_area_px: tuple[float, float] = (150.0, 2500.0)
    """Area range (pixels, log-uniform) of the false-positive blobs."""
    mask_merge_probability: float = 0.0
    """Merged neighbours: probability that two car masks that touch (within 2 px) in a frame come out as one mask under the nearer car's id."""
    pose_drift_translation: float = 0.0
    """Pose drift: standard deviation (m, per axis) of each frame's step of a random walk added to the recorded poses (in the camera frame), besides the per-frame noise; the error grows as sqrt(frame)."""
    pose_drift_rotation: float = 0.0
    """Pose drift: standard deviation (degrees, per rotation-vector axis) of each frame's rotation step."""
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
        return sequence_name(self.sequence_number)


MOVING_PRESET = {"traffic": "varied", "moving_cars": 7, "parked_cars": 14}
"""``vsrd synth --preset moving``: seven moving cars of varied behaviour (see ``traffic``; needs
about 30 frames or more to fit them all without collisions)."""

DEFAULT_DEMO_CONFIG = SynthConfig(seed=7, frames=48, parked_cars=12, moving_cars=2)
"""The embedded scene of ``vsrd demo``: 48 frames at full resolution, cars on both sides, one
oncoming car and one ahead."""

SCENE_PRESETS = {"none": {}, "moving": MOVING_PRESET,
                 "demo": {f.name: getattr(DEFAULT_DEMO_CONFIG, f.name) for f in fields(SynthConfig)}}
"""``vsrd synth --preset``: field values each preset sets."""


SEGMENTER_MASK_NOISE = {
    "mask_head_resolution": 28, "mask_jitter_px": 1.5, "mask_jitter_scale_px": 8.0, "mask_miss_area_px": 250.0,
    "mask_id_switch_probability": 0.01, "mask_split_probability": 0.01, "mask_false_positives": 0.3,
    "mask_merge_probability": 0.3,
}
"""``vsrd synth --mask-noise segmenter``: segmenter-like masks (a 28x28 mask head, 1.5 px boundary
jitter, masks of 250 px missed 37 % of the time, an id switch or split per car every 100 frames,
0.3 false positives per frame, touching cars merged 30 % of the time)."""

MASK_NOISE_PRESETS = {"none": {}, "segmenter": SEGMENTER_MASK_NOISE}


def mask_noise_preset(config: SynthConfig, name: str) -> SynthConfig:
    """``config`` with the fields of mask-noise preset ``name`` (:data:`MASK_NOISE_PRESETS`) set."""
    if name not in MASK_NOISE_PRESETS:
        raise ValueError(f"unknown mask-noise preset {name!r}: expected one of {sorted(MASK_NOISE_PRESETS)}")
    return replace(config, **MASK_NOISE_PRESETS[name])


def scene_preset(config: SynthConfig, name: str) -> SynthConfig:
    """``config`` with the fields of scene preset ``name`` (:data:`SCENE_PRESETS`) set."""
    if name not in SCENE_PRESETS:
        raise ValueError(f"unknown scene preset {name!r}: expected one of {sorted(SCENE_PRESETS)}")
    return replace(config, **SCENE_PRESETS[name])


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



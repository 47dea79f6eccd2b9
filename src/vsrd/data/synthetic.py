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

import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from tqdm import tqdm

from vsrd.conventions import INSTANCE_ID_FACTOR
from vsrd.data import kitti360_layout as layout
from vsrd.data.kitti_labels import write_text_atomic
from vsrd.data.synthetic_config import DEFAULT_DEMO_CONFIG, Palette, SynthConfig, cam_to_pose, intrinsics
from vsrd.data.synthetic_files import (
    _remove_frame_files,
    _write_png,
    boxes_xml,
    config_json,
    traffic_json,
    visibility_json,
    write_calibration,
    write_poses,
    write_timestamps,
)
from vsrd.data.synthetic_noise import TrackNoise, drifting_poses, has_mask_noise, noisy_instance_map, perturbed_poses
from vsrd.data.synthetic_segmenter import one_frame_ids, track_id_schedule
from vsrd.data.synthetic_render import CarVisibility, Renderer, projected_extent
from vsrd.data.synthetic_scene import Scene, build_scene

__all__ = [
    "DEFAULT_DEMO_CONFIG", "Palette", "SynthConfig", "SynthSummary", "Renderer", "CarVisibility",
    "boxes_xml", "cam_to_pose", "config_json", "generate_sequence", "generate_unless_present", "intrinsics", "make_scene",
    "drifting_poses", "noisy_instance_map", "perturbed_poses", "projected_extent", "visibility_json",
]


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
_SCENE_STREAM, _POSE_STREAM, _MASK_STREAM, _PIXEL_STREAM, _TRAFFIC_STREAM = 0, 1, 2, 3, 4
_SEGMENTER_STREAM, _TRACK_STREAM, _DRIFT_STREAM = 5, 6, 7


def make_scene(config: SynthConfig) -> Scene:
    """The scene a config describes (deterministic in ``config.seed``)."""
    return build_scene(config.scene, config.frames, config.parked_cars, config.moving_cars,
                       np.random.default_rng([config.seed, _SCENE_STREAM]), config.traffic,
                       np.random.default_rng([config.seed, _TRAFFIC_STREAM]))


def noise_seed_of(config: SynthConfig) -> int:
    """The seed of the noise streams (pose, drift, mask, segmenter, track ids): ``noise_seed``,
    or ``seed`` where it is None. The scene, traffic and pixel streams always read ``seed``."""
    return config.seed if config.noise_seed is None else config.noise_seed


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
    noise_seed = noise_seed_of(config)
    true_poses = scene.camera_to_world
    recorded = true_poses
    if config.pose_noise_translation > 0 or config.pose_noise_rotation > 0:
        recorded = perturbed_poses(true_poses, config.pose_noise_translation, config.pose_noise_rotation,
                                   np.random.default_rng([noise_seed, _POSE_STREAM]))
    if config.pose_drift_translation > 0 or config.pose_drift_rotation > 0:
        recorded = drifting_poses(recorded, config.pose_drift_translation, config.pose_drift_rotation,
                                  np.random.default_rng([noise_seed, _DRIFT_STREAM]))
    car_values = [car.value for car in scene.cars]
    schedule, first_spare = track_id_schedule(car_values, config.frames, config.mask_id_switch_probability,
                                              len(scene.cars) + 1, np.random.default_rng([noise_seed, _TRACK_STREAM]))
    write_calibration(root, config)
    write_poses(root, sequence, recorded, true_poses, config)
    renderer = Renderer(scene, config)
    image_folder, instance_folder = layout.image_dir(root, sequence), layout.instance_dir(root, sequence)
    exact_folder = layout.exact_instance_dir(root, sequence)
    for folder in (image_folder, instance_folder, exact_folder):  # a rerun must not leave stale frames behind
        _remove_frame_files(folder)

    def write_frame(frame: int) -> dict[int, CarVisibility]:
        rendered = renderer.render(frame, true_poses[frame], np.random.default_rng([config.seed, _PIXEL_STREAM, frame]))
        values = rendered.values
        seen = renderer.visibility(frame, true_poses[frame], values) if config.write_visibility else {}
        if has_mask_noise(config):
            mask_rng = np.random.default_rng([noise_seed, _MASK_STREAM, frame])
            segmenter_rng = np.random.default_rng([noise_seed, _SEGMENTER_STREAM, frame])
            track = TrackNoise(schedule[frame], one_frame_ids(frame, first_spare))
            _write_png(exact_folder / layout.frame_file_name(frame), values, config.png_compress_level)
            values = noisy_instance_map(values, rendered.distance, config, mask_rng, segmenter_rng, track)
        _write_png(image_folder / layout.frame_file_name(frame), rendered.rgb, config.png_compress_level)
        _write_png(instance_folder / layout.frame_file_name(frame), values, config.png_compress_level)
        return seen

    visibility = {}
    progress = tqdm(total=config.frames, desc=f"synth {sequence}", unit="frame", disable=not config.progress)
    with progress, ThreadPoolExecutor(max_workers=max(config.workers, 1)) as pool:
        for frame, seen in enumerate(pool.map(write_frame, range(config.frames))):
            visibility[frame] = seen
            progress.update()
    write_timestamps(root, sequence, config.frames, config.sequence_number)
    write_text_atomic(layout.boxes_xml_path(root, sequence), boxes_xml(scene.cars, config.frames))
    side_files = layout.synthetic_dir(root, sequence)
    write_text_atomic(side_files / "config.json", config_json(config))
    write_text_atomic(side_files / "traffic.json", traffic_json(scene.cars))
    if config.write_visibility:
        write_text_atomic(side_files / "visibility.json", visibility_json(visibility))
    moving = sum(car.moving for car in scene.cars)
    return SynthSummary(sequence, root, config.frames, len(scene.cars), moving, time.perf_counter() - started)


def generate_unless_present(root: Path | str, config: SynthConfig) -> bool:
    """Generate the sequence into ``root`` unless it already holds it with the same configuration
    (``synthetic/<seq>/config.json``, runtime fields aside). Returns whether it generated."""
    stamp = layout.synthetic_dir(Path(root), config.sequence_name) / "config.json"
    if stamp.is_file() and stamp.read_text() == config_json(config):
        return False
    generate_sequence(root, config)
    return True

"""Writers of the synthetic sequence's files in the KITTI-360 layout (byte-stable text and PNGs).

Paths come from :mod:`vsrd.data.kitti360_layout`, the module the reader uses.
"""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import numpy as np
from PIL import Image

from vsrd.conventions import KITTI360_CAR_KITTI_ID
from vsrd.data import kitti360_layout as layout
from vsrd.data.kitti_labels import write_text_atomic
from vsrd.data.synthetic_cars import Car
from vsrd.data.synthetic_config import SynthConfig, cam_to_pose, intrinsics
from vsrd.data.synthetic_render import UNIT_CUBE_VERTICES, CarVisibility
from vsrd.data.synthetic_road import rigid
from vsrd.data.synthetic_traffic import FRAME_RATE
from vsrd.data.timestamps import format_kitti360_timestamp


def _numbers(values) -> str:
    return " ".join(f"{float(v):.12g}" for v in np.asarray(values).ravel())


def _write_png(path: Path, array: np.ndarray, compress_level: int) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    image = Image.fromarray(array.astype(np.uint16) if array.ndim == 2 else array)
    temporary = path.with_name(path.name + ".tmp")
    image.save(temporary, format="PNG", compress_level=compress_level)
    temporary.replace(path)


TIMESTAMP_ORIGIN_NS = 1_369_728_000_000_000_000
"""2013-05-28 08:00:00 UTC (the day of KITTI-360's sequence names), nanoseconds since the epoch."""


def write_timestamps(root: Path, sequence: str, frames: int, sequence_number: int) -> None:
    """``data_2d_raw/<seq>/image_00/timestamps.txt``: one KITTI-360 timestamp per frame at exactly
    :data:`~vsrd.data.synthetic_traffic.FRAME_RATE` Hz (sequence n starts n minutes after 08:00)."""
    start = TIMESTAMP_ORIGIN_NS + sequence_number * 60_000_000_000
    step = int(round(1e9 / FRAME_RATE))
    text = "".join(format_kitti360_timestamp(start + frame * step) + "\n" for frame in range(frames))
    write_text_atomic(layout.timestamps_path(root, sequence), text)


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
    write_text_atomic(layout.perspective_path(root), "\n".join(lines) + "\n")
    cam0 = cam_to_pose(config)
    cam1 = cam0 @ rigid(np.eye(3), np.array([config.stereo_baseline, 0.0, 0.0]))
    text = "".join(f"image_{camera}: {_numbers(pose[:3])}\n" for camera, pose in (("00", cam0), ("01", cam1)))
    write_text_atomic(layout.cam_to_pose_path(root), text)


def write_poses(root: Path, sequence: str, poses: np.ndarray, true_poses: np.ndarray, config: SynthConfig) -> None:
    """``cam0_to_world.txt`` (as recorded: noisy), ``cam0_to_world_true.txt`` (clean) and
    ``poses.txt`` (IMU to world, consistent with ``calib_cam_to_pose.txt`` and the recorded poses)."""
    pose_to_cam = np.linalg.inv(cam_to_pose(config))
    write_text_atomic(layout.poses_path(root, sequence), "".join(f"{i} {_numbers(p)}\n" for i, p in enumerate(poses)))
    write_text_atomic(layout.true_poses_path(root, sequence), "".join(f"{i} {_numbers(p)}\n" for i, p in enumerate(true_poses)))
    write_text_atomic(layout.imu_poses_path(root, sequence), "".join(f"{i} {_numbers((p @ pose_to_cam)[:3])}\n" for i, p in enumerate(poses)))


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


def traffic_json(cars: list[Car]) -> str:
    """``{"<instance-map value>": {"behaviour": ..., "speed_mps": ..., "yaw_rate_rps": ..., ...}}``
    of the moving cars: what each behaviour claims (ground truth, for benchmarks and tests)."""
    document = {
        str(car.value): {key: round(value, 6) if isinstance(value, float) else value
                         for key, value in sorted((car.motion or {}).items())}
        for car in cars if car.moving
    }
    return json.dumps(document, indent=1) + "\n"


_RUNTIME_FIELDS = ("progress", "workers")
"""Config fields that do not change the output; left out of the saved config so it stays byte-stable."""


def config_json(config: SynthConfig) -> str:
    """The resolved generator config as written to synthetic/<seq>/config.json (byte-stable)."""
    resolved = {k: v for k, v in dataclasses.asdict(config).items() if k not in _RUNTIME_FIELDS}
    if resolved["noise_seed"] is None:  # = seed: the files of a config without the field
        del resolved["noise_seed"]
    return json.dumps(resolved, indent=2, sort_keys=True) + "\n"


def _remove_frame_files(folder: Path) -> None:
    """Delete the frame files (``<10 digits>.png``) a previous run wrote into ``folder``."""
    if folder.is_dir():
        for path in folder.glob("*.png"):
            if len(path.stem) == 10 and path.stem.isdigit():
                path.unlink()



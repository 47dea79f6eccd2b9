"""Where the files of a KITTI-360 sequence live (see DESIGN.md, "KITTI-360 layout").

The one place these paths are written down: the reader (:mod:`vsrd.data.kitti360`) and the
synthetic writer (:mod:`vsrd.data.synthetic_files`, :mod:`vsrd.data.synthetic`) both use it.
"""

from __future__ import annotations

from pathlib import Path


def sequence_name(number: int) -> str:
    """KITTI-360's sequence directory name, e.g. ``2013_05_28_drive_0000_sync``."""
    return f"2013_05_28_drive_{number:04d}_sync"


def frame_file_name(frame: int) -> str:
    """File name of a frame's image or instance map, e.g. ``0000000042.png``."""
    return f"{frame:010d}.png"


def image_dir(root: Path, sequence: str) -> Path:
    """8-bit RGB images of the rectified left camera."""
    return root / "data_2d_raw" / sequence / "image_00" / "data_rect"


def timestamps_path(root: Path, sequence: str) -> Path:
    """Capture times, one line per frame (line number = frame index), e.g. ``2013-05-28 08:46:02.904266856``."""
    return root / "data_2d_raw" / sequence / "image_00" / "timestamps.txt"


def instance_dir(root: Path, sequence: str) -> Path:
    """16-bit instance maps (semanticId * 1000 + instanceId)."""
    return root / "data_2d_semantics" / "train" / sequence / "image_00" / "instance"


def poses_path(root: Path, sequence: str) -> Path:
    """Recorded cam0-to-world poses: per line a frame index and 16 numbers."""
    return root / "data_poses" / sequence / "cam0_to_world.txt"


def true_poses_path(root: Path, sequence: str) -> Path:
    """The synthetic generator's noise-free poses (ground truth; not part of KITTI-360)."""
    return root / "data_poses" / sequence / "cam0_to_world_true.txt"


def imu_poses_path(root: Path, sequence: str) -> Path:
    """IMU-to-world poses: per line a frame index and 12 numbers."""
    return root / "data_poses" / sequence / "poses.txt"


def perspective_path(root: Path) -> Path:
    return root / "calibration" / "perspective.txt"


def cam_to_pose_path(root: Path) -> Path:
    return root / "calibration" / "calib_cam_to_pose.txt"


def boxes_xml_path(root: Path, sequence: str) -> Path:
    """3D boxes (ground truth, evaluation only)."""
    return root / "data_3d_bboxes" / "train" / f"{sequence}.xml"


def synthetic_dir(root: Path, sequence: str) -> Path:
    """The synthetic generator's side files (config, visibility, traffic; ground truth)."""
    return root / "synthetic" / sequence


def exact_instance_dir(root: Path, sequence: str) -> Path:
    """Noise-free instance maps of a synthetic sequence written with mask noise (evaluation only:
    the ground truth's 2D boxes and which cars it holds come from them, not from the noisy masks)."""
    return synthetic_dir(root, sequence) / "instance_exact"

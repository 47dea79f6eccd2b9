"""Reader of the plain folder layout for users' own data (documented in the README).

```
my_scene/
  intrinsics.txt       3x3 pinhole matrix of the (undistorted) camera, 9 numbers, row-major
  poses.txt            per line: frame index + 16 numbers, camera-to-world 4x4, row-major;
                       camera x right, y down, z forward; world z up (against gravity); metres
  images/<frame>.png   RGB (jpg also accepted)
  instances/<frame>.png
                       16-bit PNG, 0 = no instance, other values = instance ids consistent over
                       time (from any segmenter + tracker)
  classes.json         optional {"<id>": "Car", ...}; without it every id is a Car
  instances.json       instead of instances/: COCO-style masks with track ids (vsrd.data.coco)
  timestamps.txt       optional; per line: frame index + capture time in seconds (increasing);
                       without it frames are taken 0.1 s apart (10 Hz)
```

Frame indices are the file stems' integers (any digit count).
"""

from __future__ import annotations

import json
import logging
from pathlib import Path

import numpy as np
from PIL import Image

from vsrd.conventions import CAR
from vsrd.data.kitti360 import read_cam0_to_world
from vsrd.data.sequence import DataError, Frame, Sequence
from vsrd.data.timestamps import read_folder_timestamps, with_timestamps

log = logging.getLogger(__name__)

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg")


def read_intrinsics(path: Path) -> np.ndarray:
    """(3, 3) intrinsics from 9 whitespace-separated numbers."""
    if not path.is_file():
        raise DataError(f"missing intrinsics file: {path}")
    try:
        values = [float(v) for v in path.read_text().split()]
    except ValueError:
        raise DataError(f"{path}: non-numeric value") from None
    if len(values) != 9:
        raise DataError(f"{path}: expected 9 numbers (3x3 matrix), found {len(values)}")
    matrix = np.array(values, dtype=np.float64).reshape(3, 3)
    if matrix[0, 0] <= 0 or matrix[1, 1] <= 0 or not np.allclose(matrix[2], [0, 0, 1]):
        raise DataError(f"{path}: not a pinhole matrix [[fx,0,cx],[0,fy,cy],[0,0,1]]")
    return matrix


class ClassTable:
    """Instance decoder of the folder layout: ids as stored, classes from ``classes.json``."""

    def __init__(self, classes: dict[int, str] | None):
        self.classes = classes

    def __call__(self, raw: np.ndarray) -> tuple[np.ndarray, dict[int, str]]:
        ids = raw.astype(np.int64)
        present = [int(v) for v in np.unique(ids) if v != 0]
        if self.classes is None:
            return ids, {value: CAR for value in present}
        return ids, {value: self.classes.get(value, "unknown") for value in present}


def read_folder(path: str | Path, name: str | None = None) -> Sequence:
    """Read a sequence in the plain folder layout. Errors name the offending file."""
    path = Path(path)
    if not path.is_dir():
        raise DataError(f"sequence folder not found: {path}")
    intrinsics = read_intrinsics(path / "intrinsics.txt")
    poses = read_cam0_to_world(path / "poses.txt")
    coco = _coco_instances(path)
    instance_paths = _coco_frames(coco) if coco else _frames_in(path / "instances", (".png",))
    image_paths = _frames_in(path / "images", IMAGE_SUFFIXES)
    classes = _read_classes(path / "classes.json")
    usable = sorted(set(poses) & set(instance_paths))
    if not usable:
        raise DataError(f"{path}: no frame has both a pose in poses.txt and an instance map")
    frames = [
        Frame(i, image_paths.get(i, path / "images" / f"{i}.png"), instance_paths[i], poses[i])
        for i in usable
    ]
    frames = with_timestamps(frames, read_folder_timestamps(path / "timestamps.txt"), path / "timestamps.txt")
    log.info(
        "%s: %d frames with pose and mask (skipped %d without mask, %d without pose)",
        path.name, len(frames), len(set(poses) - set(instance_paths)),
        len(set(instance_paths) - set(poses)),
    )
    if coco is not None:
        return Sequence(name or path.name, intrinsics, coco.image_size, frames, coco)
    with Image.open(frames[0].instance_path) as first:
        image_size = first.size
    return Sequence(name or path.name, intrinsics, image_size, frames, ClassTable(classes))


def _coco_instances(path: Path):  # noqa: ANN202 - CocoInstances | None, imported lazily
    """The folder's ``instances.json`` (COCO-style masks, :mod:`vsrd.data.coco`), if it has one."""
    from vsrd.data.coco import COCO_FILE, read_coco_instances

    if not (path / COCO_FILE).is_file():
        return None
    if (path / "instances").is_dir():
        raise DataError(f"{path}: has both instances/ and {COCO_FILE}; keep one")
    return read_coco_instances(path / COCO_FILE)


def _coco_frames(coco) -> dict[int, Path]:  # noqa: ANN001 - CocoInstances
    """Frame -> the frame's place in the COCO file (stands in for an instance PNG's path)."""
    return {frame: coco.instance_path(frame) for frame in coco.frames}


def _frames_in(directory: Path, suffixes: tuple[str, ...]) -> dict[int, Path]:
    if not directory.is_dir():
        raise DataError(f"missing directory: {directory}")
    found = {}
    for file in sorted(directory.iterdir()):
        if file.suffix.lower() in suffixes and file.stem.isdigit():
            found[int(file.stem)] = file
    return found


def _read_classes(path: Path) -> dict[int, str] | None:
    if not path.is_file():
        return None
    try:
        table = json.loads(path.read_text())
        return {int(key): str(value) for key, value in table.items()}
    except (json.JSONDecodeError, ValueError, AttributeError) as error:
        raise DataError(f"{path}: expected a JSON object {{id: class}} ({error})") from None


def open_sequence(root: str | Path, sequence: str | None = None) -> Sequence:
    """Open either layout: ``root`` + ``sequence`` for KITTI-360, or a plain folder.

    A plain folder is recognised by its ``poses.txt`` and ``instances/``; otherwise ``root`` is
    read as a KITTI-360 root and ``sequence`` is required.
    """
    from vsrd.data.kitti360 import read_kitti360

    root = Path(root)
    folder = root / sequence if sequence else root
    masks = (folder / "instances").is_dir() or (folder / "instances.json").is_file()
    if (folder / "poses.txt").is_file() and masks:
        return read_folder(folder)
    if sequence is None:
        raise DataError(f"{root}: not a plain sequence folder, and no KITTI-360 sequence was named")
    return read_kitti360(root, sequence)

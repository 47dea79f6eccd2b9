"""Reader of the KITTI-360 layout (see DESIGN.md, "KITTI-360 layout") into the sequence model.

Labeling uses :func:`read_kitti360` only. :func:`read_kitti360_ground_truth` reads the 3D box XML
for evaluation and never feeds labeling.
"""

from __future__ import annotations

import logging
import xml.etree.ElementTree as ElementTree
from pathlib import Path

import numpy as np

from vsrd.conventions import (
    CAR,
    INSTANCE_ID_FACTOR,
    KITTI360_CAR_KITTI_ID,
    KITTI360_CAR_SEMANTIC_ID,
)
from vsrd.data.kitti360_layout import (  # noqa: F401  (the layout's path functions, re-exported)
    boxes_xml_path,
    frame_file_name,
    image_dir,
    instance_dir,
    perspective_path,
    poses_path,
    sequence_name,
    timestamps_path,
)
from vsrd.data.sequence import DataError, Frame, GroundTruth, GroundTruthBox, Sequence
from vsrd.data.timestamps import read_kitti360_timestamps, with_timestamps

log = logging.getLogger(__name__)


def read_perspective(path: Path) -> tuple[np.ndarray, tuple[int, int]]:
    """Intrinsics ``K = P_rect_00[:, :3]`` (3, 3) and image size (W, H) from ``perspective.txt``."""
    if not path.is_file():
        raise DataError(f"missing calibration file: {path}")
    entries: dict[str, list[float]] = {}
    for number, line in enumerate(path.read_text().splitlines(), start=1):
        if ":" not in line:
            continue
        key, values = line.split(":", 1)
        try:
            entries[key.strip()] = [float(v) for v in values.split()]
        except ValueError:
            if key.strip().startswith(("P_rect", "R_rect", "S_rect")):
                raise DataError(f"{path}:{number}: non-numeric value in {key.strip()}") from None
    for key, count in (("P_rect_00", 12), ("S_rect_00", 2)):
        if key not in entries:
            raise DataError(f"{path}: no {key} line")
        if len(entries[key]) != count:
            raise DataError(f"{path}: {key} has {len(entries[key])} numbers, expected {count}")
    projection = np.array(entries["P_rect_00"], dtype=np.float64).reshape(3, 4)
    width, height = (int(round(v)) for v in entries["S_rect_00"])
    return projection[:, :3].copy(), (width, height)


def read_cam0_to_world(path: Path) -> dict[int, np.ndarray]:
    """Frame index -> (4, 4) camera-to-world pose from ``cam0_to_world.txt``.

    Raises:
        DataError: naming file, line and frame, for a malformed or non-finite line, a pose that
            is not rigid (see :func:`vsrd.validation.check_rigid_pose`) or a repeated frame.
    """
    from vsrd.validation import check_rigid_pose

    if not path.is_file():
        raise DataError(f"missing pose file: {path}")
    poses = {}
    first_line: dict[int, int] = {}
    for number, line in enumerate(path.read_text().splitlines(), start=1):
        fields = line.split()
        if not fields:
            continue
        if len(fields) != 17:
            raise DataError(
                f"{path}:{number}: expected a frame index and 16 numbers, found {len(fields)} values"
            )
        try:
            frame = int(fields[0])
            matrix = np.array([float(v) for v in fields[1:]], dtype=np.float64).reshape(4, 4)
        except ValueError:
            raise DataError(f"{path}:{number}: non-numeric value") from None
        if not np.isfinite(matrix).all():
            raise DataError(f"{path}:{number}: NaN or infinite pose (frame {frame})")
        if frame in first_line:
            raise DataError(
                f"{path}:{number}: frame {frame} repeated (first on line {first_line[frame]})"
            )
        check_rigid_pose(matrix, f"{path}:{number} (frame {frame})")
        first_line[frame] = number
        poses[frame] = matrix
    if not poses:
        raise DataError(f"{path}: no poses")
    return poses


def decode_kitti360_instances(raw: np.ndarray) -> tuple[np.ndarray, dict[int, str]]:
    """KITTI-360 instance values (semanticId * 1000 + instanceId) -> ids and classes.

    Pixels of instances (instanceId >= 1) keep their full value as id, so ids are unique across
    classes and consistent over the sequence; stuff pixels (instanceId 0) get id 0.
    """
    instance_part = raw % INSTANCE_ID_FACTOR
    ids = np.where(instance_part > 0, raw, 0)
    classes = {}
    for value in np.unique(ids):
        if value == 0:
            continue
        semantic = int(value) // INSTANCE_ID_FACTOR
        classes[int(value)] = CAR if semantic == KITTI360_CAR_SEMANTIC_ID else f"semantic{semantic}"
    return ids, classes


def read_kitti360(root: str | Path, sequence: str) -> Sequence:
    """Read one KITTI-360 sequence (frames with both a pose and an instance map).

    Never opens ``data_3d_bboxes``. Frames without a pose or without an instance map are skipped
    and counted in one log line. Raises :class:`DataError` naming the file for missing or
    corrupt calibration, poses or directories.
    """
    root = Path(root)
    if not root.is_dir():
        raise DataError(f"KITTI-360 root not found: {root}")
    intrinsics, image_size = read_perspective(perspective_path(root))
    poses = read_cam0_to_world(poses_path(root, sequence))
    masks = instance_dir(root, sequence)
    if not masks.is_dir():
        raise DataError(f"missing instance-mask directory: {masks}")
    mask_frames = {}
    for path in masks.glob("*.png"):
        if path.stem.isdigit():
            mask_frames[int(path.stem)] = path
    images = image_dir(root, sequence)
    frames = [
        Frame(index, images / frame_file_name(index), mask_frames[index], poses[index])
        for index in sorted(set(poses) & set(mask_frames))
    ]
    without_mask = len(set(poses) - set(mask_frames))
    without_pose = len(set(mask_frames) - set(poses))
    log.info(
        "%s: %d frames with pose and mask (skipped %d without mask, %d without pose)",
        sequence, len(frames), without_mask, without_pose,
    )
    stamps_file = timestamps_path(root, sequence)
    frames = with_timestamps(frames, read_kitti360_timestamps(stamps_file), stamps_file)
    if not frames:
        raise DataError(f"{sequence}: no frame has both a pose ({poses_path(root, sequence)}) "
                        f"and an instance map ({masks})")
    return Sequence(sequence, intrinsics, image_size, frames, decode_kitti360_instances)


def read_kitti360_ground_truth(root: str | Path, sequence: str) -> GroundTruth:
    """Ground-truth car boxes of a sequence from ``data_3d_bboxes/train/<sequence>.xml``.

    For evaluation only. Each box's ``instance_id`` is the value the instance maps use
    (26 * 1000 + instanceId). A moving car has one box per frame (its ``timestamp``).
    """
    path = boxes_xml_path(Path(root), sequence)
    if not path.is_file():
        raise DataError(f"missing 3D box file: {path}")
    try:
        tree = ElementTree.parse(path)
    except ElementTree.ParseError as error:
        raise DataError(f"{path}: malformed XML ({error})") from None
    boxes = []
    for element in tree.getroot():
        semantic = element.findtext("semanticId")
        if semantic is None or int(semantic) != KITTI360_CAR_KITTI_ID:
            continue
        boxes.append(_parse_box(element, path))
    if not boxes:
        raise DataError(f"{path}: no car (semanticId {KITTI360_CAR_KITTI_ID}) in the file")
    moving_ids = {box.instance_id for box in boxes if box.frame is not None}
    return GroundTruth([
        GroundTruthBox(b.instance_id, b.rotation, b.centre, b.size_lhw, b.frame,
                       b.instance_id in moving_ids)
        for b in boxes
    ])


def _parse_box(element: ElementTree.Element, path: Path) -> GroundTruthBox:
    where = f"{path}: <{element.tag}>"
    transform_element = element.find("transform")
    if transform_element is None:
        raise DataError(f"{where}: no transform")
    data = (transform_element.findtext("data") or "").split()
    try:
        transform = np.array([float(v) for v in data], dtype=np.float64)
    except ValueError:
        raise DataError(f"{where}: non-numeric transform") from None
    if transform.size != 16:
        raise DataError(f"{where}: transform has {transform.size} numbers, expected 16")
    transform = transform.reshape(4, 4)
    scaled = transform[:3, :3]
    length, width, height = np.linalg.norm(scaled, axis=0)
    if min(length, width, height) <= 0:
        raise DataError(f"{where}: degenerate box size")
    rotation = scaled / np.array([length, width, height])
    vertices = _read_matrix(element.find("vertices"))
    # Centre of the unit-cube vertices (0 for KITTI-360's [-0.5, 0.5] cube) mapped into the world.
    local_centre = vertices.mean(axis=0) if vertices is not None else np.zeros(3)
    centre = scaled @ local_centre + transform[:3, 3]
    instance = int(element.findtext("instanceId", "-1"))
    timestamp = int(element.findtext("timestamp", "-1"))
    return GroundTruthBox(
        instance_id=KITTI360_CAR_SEMANTIC_ID * 1000 + instance,
        rotation=rotation,
        centre=centre,
        size_lhw=np.array([length, height, width]),
        frame=None if timestamp < 0 else timestamp,
        moving=timestamp >= 0,
    )


def _read_matrix(element: ElementTree.Element | None) -> np.ndarray | None:
    if element is None:
        return None
    rows = int(element.findtext("rows", "0"))
    cols = int(element.findtext("cols", "0"))
    values = np.array([float(v) for v in (element.findtext("data") or "").split()])
    if rows * cols == 0 or values.size != rows * cols:
        return None
    return values.reshape(rows, cols)

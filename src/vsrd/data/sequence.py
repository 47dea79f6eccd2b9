"""The one sequence model every reader produces and everything downstream consumes.

A :class:`Sequence` holds what labeling may use: images, intrinsics, camera-to-world poses and
instance maps whose ids are consistent over time. Ground-truth 3D boxes live apart, in
:class:`GroundTruth`, which labeling code never receives.
"""

from __future__ import annotations

import functools
import logging
from dataclasses import dataclass, field
from pathlib import Path
from collections.abc import Callable

import numpy as np
from PIL import Image

from vsrd.conventions import CAR

log = logging.getLogger(__name__)


class DataError(ValueError):
    """Missing, corrupt or inconsistent input; the message names the file (and line or frame)."""


@dataclass(frozen=True)
class Instance:
    """One instance in one frame.

    Attributes:
        id: instance id, consistent over the sequence.
        class_name: e.g. ``"Car"``.
        mask: (H, W) bool.
        box2d: tight box of the mask ``(x1, y1, x2, y2)``: min/max pixel-centre columns and rows.
    """

    id: int
    class_name: str
    mask: np.ndarray
    box2d: tuple[float, float, float, float]

    @property
    def area(self) -> int:
        return int(self.mask.sum())


@dataclass(frozen=True)
class Frame:
    """A frame with a pose and an instance map.

    Attributes:
        index: frame number in the sequence.
        image_path: RGB image.
        instance_path: instance map (16-bit PNG), or where the sequence's decoder finds the
            frame's masks (the folder layout's ``instances.json/<frame:010d>``).
        cam_to_world: (4, 4) float64, camera (rectified cam0) to world, metres.
        timestamp: capture time in seconds where the source records it (KITTI-360
            ``timestamps.txt``, the folder layout's optional timestamps file), else None; use
            :meth:`Sequence.timestamp`, which falls back to the frame index at 10 Hz.
    """

    index: int
    image_path: Path
    instance_path: Path
    cam_to_world: np.ndarray
    timestamp: float | None = None


FALLBACK_FRAME_RATE = 10.0
"""Frames per second assumed where a sequence records no timestamps (KITTI-360's rate)."""

InstanceDecoder = Callable[[np.ndarray], tuple[np.ndarray, dict[int, str]]]
"""Turns a raw instance map into (ids (H, W) int64 with 0 = no instance, class name per id).

A decoder that also has ``decode_frame(instance_path, image_size) -> (ids, classes)`` makes the
frame's map itself instead of reading a 16-bit PNG (the folder layout's ``instances.json``:
:class:`vsrd.data.coco.CocoInstances`)."""


@dataclass
class Sequence:
    """A posed monocular video with instance maps.

    Attributes:
        name: sequence name.
        intrinsics: (3, 3) float64 pinhole matrix of the rectified camera, pixels.
        image_size: (width, height) in pixels.
        frames: frames with both a pose and an instance map, sorted by index.
        decode_instances: how raw instance-map values become ids and classes.
    """

    name: str
    intrinsics: np.ndarray
    image_size: tuple[int, int]
    frames: list[Frame]
    decode_instances: InstanceDecoder
    _by_index: dict[int, Frame] = field(init=False, repr=False)

    def __post_init__(self) -> None:
        self.frames = sorted(self.frames, key=lambda frame: frame.index)
        self._by_index = {frame.index: frame for frame in self.frames}

    @property
    def frame_indices(self) -> list[int]:
        return [frame.index for frame in self.frames]

    def frame(self, index: int) -> Frame:
        try:
            return self._by_index[index]
        except KeyError:
            raise DataError(f"{self.name}: frame {index} has no pose or no instance map") from None

    def timestamp(self, index: int) -> float:
        """Capture time of a frame in seconds: the recorded timestamp, else ``index / 10`` (10 Hz).

        Only differences between frames matter (the motion model integrates over
        ``t_view - t_target``), so the origin of the clock is arbitrary.
        """
        recorded = self.frame(index).timestamp
        return float(index) / FALLBACK_FRAME_RATE if recorded is None else float(recorded)

    def image(self, index: int) -> np.ndarray:
        """(H, W, 3) uint8 RGB image of a frame."""
        path = self.frame(index).image_path
        image = _open_image(path)
        self._check_size(image.size, path)
        return np.asarray(image.convert("RGB"))

    def instance_ids(self, index: int) -> tuple[np.ndarray, dict[int, str]]:
        """(H, W) int64 instance ids (0 = none) of a frame and the class of each id (decoded once
        per file version: a map rewritten in place is read anew)."""
        path = self.frame(index).instance_path
        return _decoded_instances(path, _file_version(path), self.image_size, self.decode_instances)

    def instances(self, index: int, class_name: str | None = CAR) -> dict[int, Instance]:
        """The instances of a frame (of one class, or all with ``class_name=None``), by id."""
        ids, classes = self.instance_ids(index)
        result = {}
        for instance_id, name in sorted(classes.items()):
            if class_name is not None and name != class_name:
                continue
            mask = ids == instance_id
            rows = np.flatnonzero(mask.any(axis=1))
            cols = np.flatnonzero(mask.any(axis=0))
            if rows.size == 0:
                continue
            box = (float(cols[0]), float(rows[0]), float(cols[-1]), float(rows[-1]))
            result[instance_id] = Instance(instance_id, name, mask, box)
        return result

    def _check_size(self, size: tuple[int, int], path: Path) -> None:
        if tuple(size) != tuple(self.image_size):
            raise DataError(
                f"{path}: image is {size[0]}x{size[1]} but the calibration says "
                f"{self.image_size[0]}x{self.image_size[1]}"
            )


def _open_image(path: Path) -> Image.Image:
    if not path.is_file():
        raise DataError(f"missing file: {path}")
    try:
        image = Image.open(path)
        image.load()
    except Exception as error:  # PIL raises many types for corrupt files
        raise DataError(f"{path}: cannot read image ({error})") from None
    return image


def _file_version(path: Path) -> tuple[int, int] | None:
    """``(mtime_ns, size)`` of a file, the cache key's part that changes when it is rewritten;
    None for a missing one (the decoder then raises its own error) and for a COCO frame
    (``instances.json/<frame>``: its decoder parsed the JSON when the folder was read)."""
    try:
        status = path.stat()
    except OSError:
        return None
    return status.st_mtime_ns, status.st_size


@functools.lru_cache(maxsize=64)
def _decoded_instances(
    path: Path, version: tuple[int, int] | None, image_size: tuple[int, int], decode: InstanceDecoder
) -> tuple[np.ndarray, dict[int, str]]:
    """The decoded instance map of ``path`` at ``version`` (:func:`_file_version`; only a key)."""
    decode_frame = getattr(decode, "decode_frame", None)  # a decoder that rasterises (COCO)
    if decode_frame is not None:
        ids, classes = decode_frame(path, image_size)
    else:
        ids, classes = decode(read_instance_png(path, image_size))
    ids.setflags(write=False)
    return ids, classes


def read_instance_png(path: Path, image_size: tuple[int, int]) -> np.ndarray:
    """Read a 16-bit instance PNG as (H, W) int64; errors name the file."""
    image = _open_image(path)
    if image.mode not in ("I;16", "I;16B", "I;16L", "I"):
        raise DataError(f"{path}: instance maps must be 16-bit PNGs, found mode {image.mode!r}")
    if tuple(image.size) != tuple(image_size):
        raise DataError(
            f"{path}: instance map is {image.size[0]}x{image.size[1]} but the calibration says "
            f"{image_size[0]}x{image_size[1]}"
        )
    return np.asarray(image).astype(np.int64)


@dataclass(frozen=True)
class GroundTruthBox:
    """A ground-truth 3D box in the world frame.

    Attributes:
        instance_id: the id the instance maps use for this object.
        rotation: (3, 3) world-frame rotation of the box's local axes; local x = heading
            (length), local y = width (left), local z = height (up), as in KITTI-360.
        centre: (3,) world frame, metres.
        size_lhw: (length, height, width), metres.
        frame: None for a static object; the frame index for one pose of a moving object.
        moving: whether the object moves during the sequence.
    """

    instance_id: int
    rotation: np.ndarray
    centre: np.ndarray
    size_lhw: np.ndarray
    frame: int | None
    moving: bool


@dataclass(frozen=True)
class CameraBox:
    """A ground-truth box in one frame's camera frame (yaw-only, KITTI form)."""

    instance_id: int
    centre: np.ndarray
    size_lhw: np.ndarray
    yaw: float
    moving: bool


@dataclass
class GroundTruth:
    """Ground-truth 3D boxes of a sequence. For evaluation only: labeling never receives it."""

    boxes: list[GroundTruthBox]

    def boxes_at(self, frame: int) -> list[GroundTruthBox]:
        """World boxes present at a frame: every static box, and moving boxes stamped ``frame``."""
        return [box for box in self.boxes if box.frame is None or box.frame == frame]

    def in_camera(self, frame: int, cam_to_world: np.ndarray) -> list[CameraBox]:
        """Boxes at ``frame`` in that frame's camera (yaw about camera y; pitch and roll dropped)."""
        world_to_cam = np.linalg.inv(cam_to_world)
        result = []
        for box in self.boxes_at(frame):
            centre = world_to_cam[:3, :3] @ box.centre + world_to_cam[:3, 3]
            heading = world_to_cam[:3, :3] @ box.rotation[:, 0]
            yaw = float(np.arctan2(-heading[2], heading[0]))
            result.append(CameraBox(box.instance_id, centre, box.size_lhw.copy(), yaw, box.moving))
        return result

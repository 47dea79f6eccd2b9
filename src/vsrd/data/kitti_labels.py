"""KITTI object label files: one object per line, 15 columns (16 with a score).

``type trunc occ alpha x1 y1 x2 y2 h w l x y z ry [score]``; location = bottom-face centre in the
camera frame (metres), ``ry`` = yaw about the camera y axis (radians), 2D box in pixels.
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from vsrd.files import write_text_atomic


class LabelFormatError(ValueError):
    """A label file that does not follow the KITTI format; the message names file and line."""


@dataclass(frozen=True)
class KittiObject:
    """One KITTI label line.

    Attributes:
        type: class name, e.g. ``"Car"``.
        truncation: fraction of the object outside the image, in [0, 1].
        occlusion: 0 visible, 1 partly, 2 largely occluded, 3 unknown.
        alpha: observation angle, radians.
        box2d: (x1, y1, x2, y2), pixels.
        dimensions: (height, width, length), metres (KITTI's column order).
        location: bottom-face centre (x, y, z), camera frame, metres.
        rotation_y: yaw about the camera y axis, radians.
        score: detection score or pseudo-label confidence; None for ground truth.
    """

    type: str
    truncation: float
    occlusion: int
    alpha: float
    box2d: tuple[float, float, float, float]
    dimensions: tuple[float, float, float]
    location: tuple[float, float, float]
    rotation_y: float
    score: float | None = None

    @property
    def size_lhw(self) -> tuple[float, float, float]:
        """(length, height, width): the box size along local (x, y, z)."""
        height, width, length = self.dimensions
        return (length, height, width)

    @property
    def centre(self) -> tuple[float, float, float]:
        """Box centre (camera frame, metres): location lifted by half the height."""
        x, y, z = self.location
        return (x, y - self.dimensions[0] / 2, z)

    def to_line(self) -> str:
        values = [
            self.type,
            f"{self.truncation:.2f}",
            str(int(self.occlusion)),
            f"{self.alpha:.6f}",
            *(f"{v:.2f}" for v in self.box2d),
            *(f"{v:.6f}" for v in self.dimensions),
            *(f"{v:.6f}" for v in self.location),
            f"{self.rotation_y:.6f}",
        ]
        if self.score is not None:
            values.append(f"{self.score:.6f}")
        return " ".join(values)


def parse_kitti_line(line: str, where: str = "<string>") -> KittiObject:
    """Parse one label line; ``where`` (``file:line``) goes into any error message."""
    fields = line.split()
    if len(fields) not in (15, 16):
        raise LabelFormatError(f"{where}: expected 15 or 16 columns, found {len(fields)}")
    try:
        numbers = [float(v) for v in fields[1:]]
    except ValueError as error:
        raise LabelFormatError(f"{where}: non-numeric value ({error})") from None
    if not all(math.isfinite(v) for v in numbers):
        raise LabelFormatError(f"{where}: NaN or infinite value")
    truncation, occlusion, alpha, x1, y1, x2, y2, h, w, l, x, y, z, ry = numbers[:14]
    if min(h, w, l) <= 0 and fields[0] != "DontCare":  # KITTI writes DontCare with -1 sizes
        raise LabelFormatError(f"{where}: non-positive size h={h} w={w} l={l}")
    return KittiObject(
        type=fields[0],
        truncation=truncation,
        occlusion=int(occlusion),
        alpha=alpha,
        box2d=(x1, y1, x2, y2),
        dimensions=(h, w, l),
        location=(x, y, z),
        rotation_y=ry,
        score=numbers[14] if len(numbers) == 15 else None,
    )


def read_kitti_labels(path: str | os.PathLike) -> list[KittiObject]:
    """Read a KITTI label file (empty file = no objects). Errors name the file and line."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"label file not found: {path}")
    objects = []
    for number, line in enumerate(path.read_text().splitlines(), start=1):
        if line.strip():
            objects.append(parse_kitti_line(line, where=f"{path}:{number}"))
    return objects


def write_kitti_labels(path: str | os.PathLike, objects: list[KittiObject]) -> None:
    """Write a label file atomically (temporary file, then rename)."""
    text = "".join(obj.to_line() + "\n" for obj in objects)
    write_text_atomic(Path(path), text)


def kitti_object_from_box(
    centre: np.ndarray,
    size_lhw: np.ndarray,
    yaw: float,
    box2d: Sequence[float],
    score: float | None = None,
    type: str = "Car",
    truncation: float = 0.0,
    occlusion: int = 0,
) -> KittiObject:
    """Build a label from a box (centre, (l, h, w), yaw) in the camera frame."""
    length, height, width = (float(v) for v in size_lhw)
    x, y, z = (float(v) for v in centre)
    location = (x, y + height / 2, z)
    alpha = math.atan2(math.sin(yaw - math.atan2(x, z)), math.cos(yaw - math.atan2(x, z)))
    return KittiObject(
        type=type,
        truncation=truncation,
        occlusion=occlusion,
        alpha=alpha,
        box2d=tuple(float(v) for v in box2d),
        dimensions=(height, width, length),
        location=location,
        rotation_y=float(math.atan2(math.sin(yaw), math.cos(yaw))),
        score=score,
    )

"""Omni3D-style JSON of KITTI labels (pseudo labels or predictions), and its reader.

Omni3D (Brazil et al., CVPR 2023; the format Cube R-CNN and the detectors after it read) is
COCO-like: ``info``, ``images``, ``categories``, ``annotations``, every 3D quantity in the camera
frame (x right, y down, z forward, metres), which is vsrd's camera frame. Field by field in
``docs/omni3d_export.md``. The points that need care:

- ``center_cam`` is the box *centre*, not KITTI's bottom-face location.
- ``dimensions`` is ``[width, height, length]``.
- ``R_cam`` maps the box's local axes to the camera frame, with Omni3D's cuboid local axes
  x = length, y = height, z = width (its corner function spreads ``l`` along x, ``h`` along y,
  ``w`` along z). Those are vsrd's (and KITTI's) local axes, so ``R_cam = R_y(ry)`` exactly:
  ``[[cos, 0, sin], [0, 1, 0], [-sin, 0, cos]]``; its first column is the heading.
- ``bbox3D_cam`` lists the 8 corners in Omni3D's vertex order (:data:`OMNI3D_CORNER_SIGNS`).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from vsrd.conventions import CAR
from vsrd.data.kitti_labels import KittiObject, kitti_object_from_box
from vsrd.data.sequence import DataError
from vsrd.files import write_text_atomic
from vsrd.geometry import rotation_y, yaw_from_rotation

OMNI3D_CORNER_SIGNS: tuple[tuple[int, int, int], ...] = (
    (-1, -1, -1), (+1, -1, -1), (+1, +1, -1), (-1, +1, -1),
    (-1, -1, +1), (+1, -1, +1), (+1, +1, +1), (-1, +1, +1),
)
"""Local (x = length, y = height, z = width) signs of Omni3D's vertices v0..v7: v0..v3 the
``-w/2`` face (v0, v1 on top, y = -h/2 being up), v4..v7 the ``+w/2`` face."""

CATEGORY_ID = 1
"""This file's category id of ``car`` (the only class); match categories by name elsewhere."""
UNAVAILABLE = -1
"""Omni3D's value for a field that is not available."""


@dataclass(frozen=True)
class ExportImage:
    """One frame to export: where its image is, its camera, its labels."""

    sequence: str
    frame: int
    file_path: str
    intrinsics: np.ndarray
    width: int
    height: int
    objects: list[KittiObject]


def omni3d_corners(centre: np.ndarray, size_lhw: np.ndarray, yaw: float) -> np.ndarray:
    """(8, 3) corners in Omni3D's vertex order; camera frame, metres."""
    local = np.array(OMNI3D_CORNER_SIGNS, dtype=np.float64) * (np.asarray(size_lhw) / 2)
    rotation = rotation_y(torch.tensor(float(yaw), dtype=torch.float64)).numpy()
    return local @ rotation.T + np.asarray(centre, dtype=np.float64)


def omni3d_annotation(obj: KittiObject, annotation_id: int, image_id: int,
                      intrinsics: np.ndarray) -> dict:
    """The Omni3D object of one KITTI label (Car)."""
    centre = np.array(obj.centre)
    length, height, width = obj.size_lhw
    rotation = rotation_y(torch.tensor(obj.rotation_y, dtype=torch.float64)).numpy()
    corners = omni3d_corners(centre, np.array(obj.size_lhw), obj.rotation_y)
    behind = bool((corners[:, 2] <= 0).any())
    if behind:
        projected = [UNAVAILABLE] * 4
    else:
        pixels = corners @ np.asarray(intrinsics).T
        pixels = pixels[:, :2] / pixels[:, 2:]
        projected = [*map(float, pixels.min(axis=0)), *map(float, pixels.max(axis=0))]
    x1, y1, x2, y2 = obj.box2d
    return {
        "id": annotation_id,
        "image_id": image_id,
        "category_id": CATEGORY_ID,
        "category_name": "car",
        "valid3D": True,
        "bbox2D_tight": [UNAVAILABLE] * 4,
        "bbox2D_proj": projected,
        "bbox2D_trunc": [x1, y1, x2, y2],
        "bbox": [x1, y1, x2 - x1, y2 - y1],
        "area": (x2 - x1) * (y2 - y1),
        "iscrowd": 0,
        "bbox3D_cam": corners.tolist(),
        "center_cam": centre.tolist(),
        "dimensions": [width, height, length],
        "R_cam": rotation.tolist(),
        "score": 1.0 if obj.score is None else obj.score,
        "behind_camera": behind,
        "visibility": UNAVAILABLE,
        "truncation": obj.truncation,
        "occluded": obj.occlusion,
        "segmentation_pts": UNAVAILABLE,
        "lidar_pts": UNAVAILABLE,
        "depth_error": UNAVAILABLE,
    }


def omni3d_document(images: list[ExportImage], name: str) -> dict:
    """The whole Omni3D dataset dict: every image (also those without labels) and its objects."""
    document = {
        "info": {"id": name, "source": "vsrd", "name": name, "split": "pseudo-labels",
                 "version": "1", "url": ""},
        "images": [],
        "categories": [{"id": CATEGORY_ID, "name": "car", "supercategory": "vehicle"}],
        "annotations": [],
    }
    for image_id, image in enumerate(images, start=1):
        document["images"].append({
            "id": image_id, "dataset_id": 0, "width": image.width, "height": image.height,
            "file_path": image.file_path, "K": np.asarray(image.intrinsics).tolist(),
            "src_90_rotate": 0, "src_flagged": False,
            "sequence": image.sequence, "frame": image.frame,
        })
        for obj in image.objects:
            if obj.type != CAR:
                continue
            annotation_id = len(document["annotations"]) + 1
            document["annotations"].append(
                omni3d_annotation(obj, annotation_id, image_id, image.intrinsics))
    return document


def write_omni3d(path: Path, images: list[ExportImage], name: str) -> dict:
    """Write the Omni3D JSON atomically; returns the document."""
    document = omni3d_document(images, name)
    write_text_atomic(Path(path), json.dumps(document, indent=1) + "\n")
    return document


def read_omni3d(path: Path) -> dict[tuple[str, int], list[KittiObject]]:
    """KITTI labels (camera frame, yaw from ``R_cam``'s heading) of an Omni3D file written by
    :func:`write_omni3d`, by (sequence, frame); errors name the file and annotation."""
    path = Path(path)
    try:
        document = json.loads(path.read_text())
        images = {image["id"]: (image.get("sequence", ""), int(image.get("frame", image["id"])))
                  for image in document["images"]}
    except (OSError, json.JSONDecodeError, KeyError, TypeError) as error:
        raise DataError(f"{path}: not an Omni3D JSON file ({error})") from None
    labels: dict[tuple[str, int], list[KittiObject]] = {key: [] for key in images.values()}
    for annotation in document.get("annotations", []):
        where = f"{path}: annotation {annotation.get('id')}"
        if annotation.get("image_id") not in images:
            raise DataError(f"{where}: unknown image_id {annotation.get('image_id')!r}")
        try:
            width, height, length = (float(v) for v in annotation["dimensions"])
            centre = np.array(annotation["center_cam"], dtype=np.float64)
            rotation = torch.tensor(annotation["R_cam"], dtype=torch.float64)
            box2d = tuple(float(v) for v in annotation["bbox2D_trunc"])
        except (KeyError, TypeError, ValueError) as error:
            raise DataError(f"{where}: missing or malformed field ({error})") from None
        if rotation.shape != (3, 3) or centre.shape != (3,):
            raise DataError(f"{where}: R_cam must be 3x3 and center_cam 3 numbers")
        yaw = float(yaw_from_rotation(rotation))
        labels[images[annotation["image_id"]]].append(kitti_object_from_box(
            centre, np.array([length, height, width]), yaw, box2d,
            score=float(annotation.get("score", 1.0)), type=CAR,
            truncation=float(annotation.get("truncation", 0.0)),
            occlusion=int(annotation.get("occluded", 0)),
        ))
    return labels


def export_labels(sequence, label_dir: Path, path: Path, relative_to: Path | None = None) -> dict:  # noqa: ANN001
    """Write the label files of ``label_dir`` (``<frame>.txt``, KITTI, 15 or 16 columns) of a
    :class:`~vsrd.data.sequence.Sequence` as an Omni3D JSON; image paths relative to
    ``relative_to`` where they lie under it. A label file of a frame the sequence lacks is an error.
    """
    from vsrd.data.kitti_labels import read_kitti_labels

    label_files = sorted((p for p in Path(label_dir).glob("*.txt") if p.stem.isdigit()),
                         key=lambda p: int(p.stem))
    if not label_files:
        raise DataError(f"{label_dir}: no label files (<frame>.txt)")
    width, height = sequence.image_size
    images = []
    for label_file in label_files:
        frame = sequence.frame(int(label_file.stem))
        image_path = Path(frame.image_path).resolve()
        if relative_to is not None and image_path.is_relative_to(Path(relative_to).resolve()):
            image_path = image_path.relative_to(Path(relative_to).resolve())
        images.append(ExportImage(sequence.name, frame.index, str(image_path), sequence.intrinsics,
                                  width, height, read_kitti_labels(label_file)))
    return write_omni3d(path, images, sequence.name)

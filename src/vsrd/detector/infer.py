"""Inference: KITTI predictions (16 columns, the last = score) for every frame of a sequence.

Files: ``<out>/<sequence>/<frame:010d>.txt`` (empty file = no detection), which
``vsrd evaluate`` reads. 3D boxes are in the original camera frame (resizing only changes the
intrinsics); 2D boxes are mapped back to original pixels.
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from vsrd.data.kitti_labels import KittiObject, kitti_object_from_box, write_kitti_labels
from vsrd.data.sequence import Sequence
from vsrd.detector.augment import ImageTransform, inference_transform
from vsrd.detector.config import DetectorConfig, resolve_input
from vsrd.detector.dataset import label_path, mean_fill, normalise_image
from vsrd.detector.model import MonocularDetector
from vsrd.detector.targets import Detections, decode_detections

log = logging.getLogger(__name__)


def detections_to_kitti(detections: Detections, transform: ImageTransform) -> list[KittiObject]:
    """KITTI objects (original image pixels, camera frame) from one image's detections."""
    boxes2d = transform.boxes2d_to_original(detections.box2d.detach().cpu().numpy())
    centres = detections.centre.detach().cpu().double().numpy()
    sizes = detections.size.detach().cpu().double().numpy()
    yaws = detections.yaw.detach().cpu().double().numpy()
    scores = detections.score.detach().cpu().double().numpy()
    objects = []
    for index in np.argsort(-scores):
        objects.append(
            kitti_object_from_box(
                centres[index], sizes[index], float(yaws[index]),
                tuple(float(v) for v in boxes2d[index]), score=float(scores[index]),
            )
        )
    return objects


@torch.no_grad()
def detect_sequence(
    model: MonocularDetector,
    config: DetectorConfig,
    sequence: Sequence,
    frames: list[int] | None = None,
    batch_size: int = 4,
    device: torch.device | str = "cpu",
    progress: bool = False,
) -> dict[int, list[KittiObject]]:
    """Detections of the given frames (default: all) of a sequence, by frame index."""
    model.eval()
    frames = sequence.frame_indices if frames is None else list(frames)
    transform = inference_transform(sequence.image_size, config.input.image_scale)
    intrinsics = torch.from_numpy(transform.intrinsics(sequence.intrinsics)).float().to(device)
    input_config = resolve_input(config.input, config.model)
    fill = mean_fill(input_config)
    results: dict[int, list[KittiObject]] = {}
    chunks = [frames[i : i + batch_size] for i in range(0, len(frames), batch_size)]
    for chunk in tqdm(chunks, desc=sequence.name, disable=not progress, dynamic_ncols=True):
        images = torch.stack(
            [normalise_image(transform.image(sequence.image(f), fill), input_config) for f in chunk]
        ).to(device)
        outputs = model(images)
        camera = intrinsics[None].expand(len(chunk), -1, -1)
        for frame, detections in zip(chunk, decode_detections(outputs, camera, config.model, config.decode)):
            results[frame] = detections_to_kitti(detections, transform)
    return results


def write_detections(out: Path, sequence: str, detections: dict[int, list[KittiObject]]) -> int:
    """Write one KITTI file per frame; returns the number of boxes written."""
    total = 0
    for frame, objects in sorted(detections.items()):
        write_kitti_labels(label_path(out, sequence, frame), objects)
        total += len(objects)
    return total


def read_image_folder(folder: Path, name: str | None = None) -> Sequence:
    """An image-only sequence for detection: ``folder/intrinsics.txt`` (3x3, row-major) and
    ``folder/images/<frame>.png|jpg``; no poses, no instance maps.

    Every image is a frame (indices: the file stems' integers). Only :meth:`Sequence.image`,
    ``intrinsics``, ``image_size`` and ``frame_indices`` are usable: the frames' poses are NaN
    and their instance paths do not exist.
    """
    from PIL import Image

    from vsrd.data.folder import IMAGE_SUFFIXES, read_intrinsics
    from vsrd.data.sequence import DataError, Frame

    folder = Path(folder)
    intrinsics = read_intrinsics(folder / "intrinsics.txt")
    images = folder / "images"
    if not images.is_dir():
        raise DataError(f"missing directory: {images}")
    paths = {
        int(path.stem): path for path in sorted(images.iterdir())
        if path.suffix.lower() in IMAGE_SUFFIXES and path.stem.isdigit()
    }
    if not paths:
        raise DataError(f"{images}: no <frame>.png or .jpg image")
    no_pose = np.full((4, 4), np.nan)
    frames = [Frame(index, path, folder / "no_instances" / path.name, no_pose) for index, path in paths.items()]
    with Image.open(frames[0].image_path) as first:
        image_size = first.size

    def no_instances(raw: np.ndarray) -> tuple[np.ndarray, dict[int, str]]:
        raise DataError(f"{folder}: an image-only folder has no instance maps")

    return Sequence(name or folder.name, intrinsics, image_size, frames, no_instances)


def open_for_detection(root: Path, sequence: str | None) -> Sequence:
    """``root/sequence`` (or ``root``) as an image-only folder when it holds ``intrinsics.txt``
    and ``images/`` (poses and masks are not needed to detect), else any layout
    :func:`vsrd.data.folder.open_sequence` reads (KITTI-360)."""
    from vsrd.data.folder import open_sequence

    folder = Path(root) / sequence if sequence else Path(root)
    if (folder / "intrinsics.txt").is_file() and (folder / "images").is_dir():
        return read_image_folder(folder)
    return open_sequence(root, sequence)

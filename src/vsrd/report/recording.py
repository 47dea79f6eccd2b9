"""An interactive Rerun recording (``.rrd``) of a labelled sequence; open it with ``rerun FILE.rrd``.

Entities (world frame of the sequence, z up, metres; timelines ``frame`` and ``time`` in seconds):

- ``world/trajectory``: the camera centres of all frames, one line strip (static).
- ``world/camera``: the camera pose of each frame (``Transform3D``, camera to world) and its
  pinhole (camera frame x right, y down, z forward).
- ``world/camera/image``: the frame's RGB image (JPEG-compressed unless asked otherwise);
  ``world/camera/image/masks``: its instance map (``SegmentationImage``, value = instance id);
  ``world/camera/image/labels``: the pseudo labels' 2D boxes.
- ``world/labels``: the frame's pseudo-label boxes (``Boxes3D``), coloured by confidence
  (red 0 -> yellow 0.5 -> green 1), labelled ``confidence``.
- ``world/ground_truth``: ground-truth boxes of the frame when a KITTI label folder is given
  (for viewing only; labeling never reads it), white.
- ``world/tracks/<instance id>``: the instance's box centres over the frames so far, a line
  strip that grows with time (from the target records: each target's box for every frame of its
  group, so a moving car's track shows its per-target jumps until labels are per frame).

Requires ``rerun-sdk`` (``pip install "vsrd[view]"``).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from vsrd.data.kitti_labels import KittiObject, read_kitti_labels
from vsrd.data.sequence import DataError, Sequence
from vsrd.geometry import rotation_y

log = logging.getLogger(__name__)

CONFIDENCE_COLOURMAP = "RdYlGn"
GROUND_TRUTH_COLOUR = (255, 255, 255)


@dataclass(frozen=True)
class RecordingSummary:
    path: Path
    frames: int
    label_boxes: int
    ground_truth_boxes: int
    tracks: int


def confidence_colours(scores: np.ndarray) -> np.ndarray:
    """(N, 3) uint8 colours of confidences in [0, 1]: red (0), yellow (0.5), green (1)."""
    from matplotlib import colormaps

    rgba = colormaps[CONFIDENCE_COLOURMAP](np.clip(np.asarray(scores, dtype=np.float64), 0, 1))
    return np.round(np.asarray(rgba)[..., :3] * 255).astype(np.uint8)


def boxes_in_world(objects: list[KittiObject], cam_to_world: np.ndarray
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(centres (N, 3), half sizes (N, 3) along local (length, height, width), quaternions
    (N, 4) xyzw) of camera-frame labels carried into the world frame by ``cam_to_world``."""
    from scipy.spatial.transform import Rotation

    if not objects:
        return np.zeros((0, 3)), np.zeros((0, 3)), np.zeros((0, 4))
    centres = np.array([obj.centre for obj in objects], dtype=np.float64)
    half = np.array([obj.size_lhw for obj in objects], dtype=np.float64) / 2
    yaws = torch.tensor([obj.rotation_y for obj in objects], dtype=torch.float64)
    rotations = cam_to_world[:3, :3] @ rotation_y(yaws).numpy()
    world = centres @ cam_to_world[:3, :3].T + cam_to_world[:3, 3]
    return world, half, Rotation.from_matrix(rotations).as_quat()


def instance_tracks(records: list, sequence: Sequence) -> dict[int, list[tuple[int, np.ndarray]]]:
    """World box centres of each instance, ``(frame, centre)`` sorted by frame, from the target
    records (:class:`vsrd.report.records.TargetRecord`): a target's box stands for every frame of
    its group; a frame labelled by two targets keeps the later target's box."""
    by_instance: dict[int, dict[int, np.ndarray]] = {}
    for record in records:
        pose = sequence.frame(record.target_frame).cam_to_world
        for box in record.boxes:
            centre = pose[:3, :3] @ box.centre_camera + pose[:3, 3]
            for frame in record.group_frames:
                by_instance.setdefault(box.instance_id, {})[frame] = centre
    return {instance: sorted(frames.items()) for instance, frames in sorted(by_instance.items())}


def _labels_by_frame(folder: Path | None) -> dict[int, list[KittiObject]]:
    if folder is None or not folder.is_dir():
        return {}
    return {int(p.stem): read_kitti_labels(p) for p in sorted(folder.glob("*.txt")) if p.stem.isdigit()}


def write_recording(
    sequence: Sequence,
    path: Path,
    labels_dir: Path | None = None,
    records: list | None = None,
    ground_truth_dir: Path | None = None,
    downsample: int = 1,
    jpeg_quality: int | None = 85,
    progress: bool = False,
) -> RecordingSummary:
    """Write the recording of ``sequence`` to ``path`` (see the module docstring for entities).

    Args:
        labels_dir: pseudo labels, ``<frame:010d>.txt`` (16 columns, score = confidence).
        records: target records, for the instance tracks.
        ground_truth_dir: ground-truth KITTI labels ``<frame>.txt``, drawn for viewing only.
        downsample: keep every k-th pixel of images and masks (the pinhole is scaled to match).
        jpeg_quality: JPEG quality of the images; None stores them raw.
        progress: show a progress bar over the frames.
    """
    from tqdm import tqdm

    try:
        import rerun as rr
    except ImportError:
        raise DataError('vsrd view needs rerun-sdk: pip install "vsrd[view]"') from None
    if downsample < 1:
        raise ValueError(f"downsample must be >= 1, got {downsample}")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    labels = _labels_by_frame(labels_dir)
    truth = _labels_by_frame(ground_truth_dir)
    tracks = instance_tracks(records or [], sequence)
    width, height = sequence.image_size
    intrinsics = np.diag([1 / downsample, 1 / downsample, 1.0]) @ sequence.intrinsics

    stream = rr.RecordingStream("vsrd", recording_id=f"vsrd-{sequence.name}")
    stream.save(path)
    stream.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    centres = np.array([frame.cam_to_world[:3, 3] for frame in sequence.frames])
    stream.log("world/trajectory", rr.LineStrips3D([centres], colors=[(80, 160, 255)]), static=True)
    stream.log("world/camera", rr.Pinhole(
        image_from_camera=intrinsics, resolution=[len(range(0, width, downsample)),
                                                  len(range(0, height, downsample))],
        camera_xyz=rr.ViewCoordinates.RDF), static=True)
    label_boxes = truth_boxes = 0
    for frame in tqdm(sequence.frames, desc=f"view {sequence.name}", unit="frame", disable=not progress):
        stream.set_time("frame", sequence=frame.index)
        stream.set_time("time", duration=sequence.timestamp(frame.index))
        pose = frame.cam_to_world
        stream.log("world/camera", rr.Transform3D(translation=pose[:3, 3], mat3x3=pose[:3, :3]))
        image = rr.Image(np.ascontiguousarray(sequence.image(frame.index)[::downsample, ::downsample]))
        stream.log("world/camera/image", image if jpeg_quality is None else image.compress(jpeg_quality))
        ids, _ = sequence.instance_ids(frame.index)
        stream.log("world/camera/image/masks", rr.SegmentationImage(
            np.ascontiguousarray(ids[::downsample, ::downsample]).astype(np.uint16)))
        objects = labels.get(frame.index, [])
        scores = np.array([1.0 if obj.score is None else obj.score for obj in objects])
        colours = confidence_colours(scores) if objects else np.zeros((0, 3), np.uint8)
        world, half, quaternions = boxes_in_world(objects, pose)
        stream.log("world/labels", rr.Boxes3D(
            centers=world, half_sizes=half, quaternions=quaternions, colors=colours,
            labels=[f"{score:.2f}" for score in scores]))
        stream.log("world/camera/image/labels", rr.Boxes2D(
            array=np.array([obj.box2d for obj in objects]).reshape(-1, 4) / downsample,
            array_format=rr.Box2DFormat.XYXY, colors=colours))
        label_boxes += len(objects)
        if truth:
            gt_world, gt_half, gt_quaternions = boxes_in_world(truth.get(frame.index, []), pose)
            stream.log("world/ground_truth", rr.Boxes3D(
                centers=gt_world, half_sizes=gt_half, quaternions=gt_quaternions,
                colors=[GROUND_TRUTH_COLOUR] * len(gt_world)))
            truth_boxes += len(gt_world)
        for instance, points in tracks.items():
            so_far = [centre for index, centre in points if index <= frame.index]
            if so_far and frame.index <= points[-1][0]:  # the last strip stays shown
                stream.log(f"world/tracks/{instance}", rr.LineStrips3D([np.array(so_far)]))
    stream.flush()
    stream.disconnect()
    return RecordingSummary(path, len(sequence.frames), label_boxes, truth_boxes, len(tracks))

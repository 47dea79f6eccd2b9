"""Training samples: images from :class:`~vsrd.data.sequence.Sequence` objects and KITTI labels.

Labels lie at ``<labels>/<sequence>/<frame:010d>.txt``: pseudo labels (16 columns, the 16th is
the confidence) or ground truth (15 columns, confidence 1). Frames without a label file are
skipped. Only ``Car`` lines are used.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch.utils.data import Dataset

from vsrd.conventions import CAR
from vsrd.data.kitti_labels import read_kitti_labels
from vsrd.data.sequence import Sequence
from vsrd.detector.augment import ImageTransform, padded_size, random_transform
from vsrd.detector.config import AugmentConfig, InputConfig, ModelConfig, TargetConfig, resolve_input
from vsrd.detector.label_filter import unlabelled_mask_boxes
from vsrd.detector.targets import encode_targets

log = logging.getLogger(__name__)


def label_path(labels_root: Path, sequence: str, frame: int) -> Path:
    """``<labels>/<sequence>/<frame:010d>.txt``."""
    return Path(labels_root) / sequence / f"{frame:010d}.txt"


@dataclass(frozen=True)
class LabelledFrame:
    """A frame of a sequence that has a label file."""

    sequence: int
    """Index into the dataset's list of sequences."""
    frame: int
    label_path: Path


@dataclass(frozen=True)
class FrameLabels:
    """The cars of one label file (camera frame, metres, radians, pixels)."""

    centre: np.ndarray
    """(N, 3) box centres (KITTI location lifted by half the height)."""
    size: np.ndarray
    """(N, 3) (length, height, width)."""
    yaw: np.ndarray
    """(N,)."""
    box2d: np.ndarray
    """(N, 4) (x1, y1, x2, y2)."""
    confidence: np.ndarray
    """(N,) label confidence in [0, 1] (1 for ground truth without a score column)."""


def read_frame_labels(path: Path) -> FrameLabels:
    """Cars of a KITTI label file; a 16th column is the confidence, clipped to [0, 1]."""
    cars = [obj for obj in read_kitti_labels(path) if obj.type == CAR]
    return FrameLabels(
        centre=np.array([obj.centre for obj in cars], dtype=np.float64).reshape(-1, 3),
        size=np.array([obj.size_lhw for obj in cars], dtype=np.float64).reshape(-1, 3),
        yaw=np.array([obj.rotation_y for obj in cars], dtype=np.float64).reshape(-1),
        box2d=np.array([obj.box2d for obj in cars], dtype=np.float64).reshape(-1, 4),
        confidence=np.clip(
            np.array([1.0 if obj.score is None else obj.score for obj in cars], dtype=np.float64),
            0.0,
            1.0,
        ).reshape(-1),
    )


def find_labelled_frames(sequences: list[Sequence], labels_root: Path) -> list[LabelledFrame]:
    """Frames of the sequences that have a label file, in sequence then frame order."""
    found = []
    for number, sequence in enumerate(sequences):
        present = 0
        for frame in sequence.frame_indices:
            path = label_path(labels_root, sequence.name, frame)
            if path.is_file():
                found.append(LabelledFrame(number, frame, path))
                present += 1
        log.info(
            "%s: %d of %d frames have labels in %s",
            sequence.name, present, len(sequence.frame_indices), labels_root / sequence.name,
        )
    return found


def select_fraction(
    frames: list[LabelledFrame], fraction: float, seed: int
) -> list[LabelledFrame]:
    """A deterministic subset of ``round(fraction * len)`` frames (at least one), kept in order.

    The same (frames, fraction, seed) always give the same subset, on every process.
    """
    if not 0 < fraction <= 1:
        raise ValueError(f"fraction must be in (0, 1], got {fraction}")
    if fraction == 1 or not frames:
        return list(frames)
    count = max(1, round(fraction * len(frames)))
    chosen = np.random.default_rng(seed).permutation(len(frames))[:count]
    return [frames[index] for index in sorted(chosen)]


def normalise_image(image: np.ndarray, config: InputConfig) -> torch.Tensor:
    """(H, W, 3) uint8 RGB -> (3, H, W) float32, mean-subtracted and scaled (``config`` after
    :func:`~vsrd.detector.config.resolve_input`)."""
    pixels = torch.from_numpy(np.ascontiguousarray(image)).float().div_(255)
    mean = torch.tensor(config.mean).view(1, 1, 3)
    std = torch.tensor(config.std).view(1, 1, 3)
    return ((pixels - mean) / std).permute(2, 0, 1).contiguous()


def mean_fill(config: InputConfig) -> tuple[int, int, int]:
    """Padding colour: the normalisation mean, so padding becomes zero input."""
    return tuple(int(round(value * 255)) for value in config.mean)  # type: ignore[return-value]


class DetectionDataset(Dataset):
    """Augmented training samples with their encoded targets.

    Each item: ``image`` (3, H, W), ``intrinsics`` (3, 3) of that image, ``sequence`` and
    ``frame`` numbers, and every key of :func:`~vsrd.detector.targets.encode_targets`. All items
    share one input size: the padded half-/full-resolution size of the first sequence.
    """

    def __init__(
        self,
        sequences: list[Sequence],
        frames: list[LabelledFrame],
        input_config: InputConfig,
        model_config: ModelConfig,
        target_config: TargetConfig,
        augment: AugmentConfig | None,
        seed: int = 0,
        cache_images: bool = False,
    ) -> None:
        if not frames:
            raise ValueError("no labelled frames to train on")
        self.sequences = sequences
        self.frames = frames
        self.input_config = resolve_input(input_config, model_config)
        self.model_config = model_config
        self.target_config = target_config
        self.augment = augment
        self.seed = seed
        self.epoch = 0
        self.input_size = padded_size(sequences[0].image_size, input_config.image_scale)
        self.cache: dict[int, np.ndarray] | None = {} if cache_images else None
        self.unlabelled: dict[int, np.ndarray] = {}

    def image(self, index: int) -> np.ndarray:
        """The decoded (H, W, 3) uint8 RGB image of an item (from the cache when enabled)."""
        if self.cache is not None and index in self.cache:
            return self.cache[index]
        item = self.frames[index]
        image = self.sequences[item.sequence].image(item.frame)
        if self.cache is not None:
            self.cache[index] = image
        return image

    def unlabelled_masks(self, index: int, labels: FrameLabels) -> np.ndarray:
        """(K, 4) tight boxes (original pixels) of the item's instance masks of the labelled
        class that no label matches (:func:`~vsrd.detector.label_filter.unlabelled_mask_boxes`);
        computed once per item."""
        if index not in self.unlabelled:
            item = self.frames[index]
            instances = self.sequences[item.sequence].instances(item.frame, CAR)
            boxes = np.array([instance.box2d for instance in instances.values()], dtype=np.float64)
            self.unlabelled[index] = unlabelled_mask_boxes(
                boxes.reshape(-1, 4), labels.box2d, self.target_config.unlabelled_mask_iou
            )
        return self.unlabelled[index]

    def set_epoch(self, epoch: int) -> None:
        """Change the augmentation draw (call before each pass; workers copy it)."""
        self.epoch = epoch

    def __len__(self) -> int:
        return len(self.frames)

    def transform(self, index: int) -> ImageTransform:
        """The image transform of an item in the current epoch."""
        sequence = self.sequences[self.frames[index].sequence]
        scale = self.input_config.image_scale
        if self.augment is None:
            return ImageTransform(sequence.image_size, scale, self.input_size)
        rng = np.random.default_rng((self.seed, self.epoch, index))
        return random_transform(rng, sequence.image_size, scale, self.input_size, self.augment)

    def __getitem__(self, index: int) -> dict[str, torch.Tensor]:
        item = self.frames[index]
        sequence = self.sequences[item.sequence]
        labels = read_frame_labels(item.label_path)
        transform = self.transform(index)
        image = transform.image(self.image(index), mean_fill(self.input_config))
        intrinsics = transform.intrinsics(sequence.intrinsics)
        centre, yaw = transform.boxes3d(labels.centre, labels.yaw)
        box2d = transform.boxes2d(labels.box2d)
        ignore_boxes = None
        if self.target_config.ignore_unlabelled_masks:
            moved = transform.boxes2d(self.unlabelled_masks(index, labels))
            inside = (moved[:, 2] > moved[:, 0]) & (moved[:, 3] > moved[:, 1])  # not cropped away
            ignore_boxes = torch.from_numpy(moved[inside]).float()
        targets = encode_targets(
            torch.from_numpy(centre).float(),
            torch.from_numpy(labels.size).float(),
            torch.from_numpy(yaw).float(),
            torch.from_numpy(box2d).float(),
            torch.from_numpy(labels.confidence).float(),
            torch.from_numpy(intrinsics).float(),
            self.input_size,
            self.model_config,
            self.target_config,
            ignore_boxes=ignore_boxes,
        )
        return {
            "image": normalise_image(image, self.input_config),
            "intrinsics": torch.from_numpy(intrinsics).float(),
            "sequence": torch.tensor(item.sequence),
            "frame": torch.tensor(item.frame),
            **targets,
        }

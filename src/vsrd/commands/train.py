"""``vsrd train``: train the monocular 3D detector on KITTI-format labels (pseudo or ground truth)."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

from vsrd.detector.config import DetectorConfig, ModelConfig, TrainConfig

BACKBONES: dict[str, ModelConfig] = {
    "base": ModelConfig(),
    "small": ModelConfig.small(),
    "tiny": ModelConfig.tiny(),
}
"""Named network widths; ``custom`` uses ``--detector.model.*`` as given."""


@dataclass(frozen=True)
class Train:
    """Train the detector on images of SEQUENCES under ROOT and labels in LABELS/<sequence>/<frame:010d>.txt.

    Labels with a 16th column (pseudo labels from `vsrd autolabel`) weight each instance's
    regression loss by that confidence; 15-column ground truth has confidence 1. Rerunning with
    the same --out resumes from OUT/last.pt. Under torchrun it trains with DDP.
    """

    root: Path
    """Dataset root: a KITTI-360 root (with --sequences) or a folder holding plain sequence folders."""
    sequences: tuple[str, ...]
    """Sequence names to train on, e.g. 2013_05_28_drive_0000_sync."""
    labels: Path
    """Label folder: LABELS/<sequence>/<frame:010d>.txt; frames without a file are skipped."""
    out: Path = Path("runs/detector")
    """Output folder: last.pt (checkpoint), log.csv (scalars), config.json."""
    init: Path | None = None
    """Start from this checkpoint's weights (e.g. pre-trained on pseudo labels) with a fresh optimiser."""
    fraction: float = 1.0
    """Train on this deterministic fraction of the labelled frames (semi-supervised fine-tuning)."""
    confidence_weighting: bool = True
    """Multiply each instance's regression loss by its label confidence (--no-confidence-weighting: all 1)."""
    steps: int = 20000
    """Optimiser steps."""
    batch_size: int = 8
    """Images per step per process."""
    learning_rate: float = 1e-3
    """Peak AdamW learning rate (warm-up, then cosine decay)."""
    image_scale: float = 1.0
    """Resize images by this factor (0.5 = half resolution)."""
    backbone: Literal["base", "small", "tiny", "custom"] = "base"
    """Network width preset; 'custom' takes --detector.model.* as given."""
    workers: int = 2
    """DataLoader worker processes."""
    seed: int = 0
    """Seed of weights, augmentation, shuffling."""
    threads: int | None = None
    """torch intra-op threads of this process (default: OMP_NUM_THREADS, else available cores / local processes)."""
    detector: DetectorConfig = field(default_factory=DetectorConfig)
    """Every further constant of the network, targets, losses, augmentation and decoding."""
    optimisation: TrainConfig = field(default_factory=TrainConfig)
    """Further optimisation settings (the flags above override their fields of the same name)."""

    def resolved(self) -> tuple[DetectorConfig, TrainConfig]:
        """The detector and training configuration this command runs with."""
        model = self.detector.model if self.backbone == "custom" else BACKBONES[self.backbone]
        detector = dataclasses.replace(
            self.detector,
            model=model,
            input=dataclasses.replace(self.detector.input, image_scale=self.image_scale),
        )
        train = dataclasses.replace(
            self.optimisation,
            steps=self.steps,
            batch_size=self.batch_size,
            learning_rate=self.learning_rate,
            fraction=self.fraction,
            confidence_weighting=self.confidence_weighting,
            workers=self.workers,
            seed=self.seed,
        )
        return detector, train

    def run(self) -> None:
        from vsrd.data.folder import open_sequence
        from vsrd.detector.train import train_detector
        from vsrd.threads import configure_threads
        from vsrd.validation import check_training_inputs, ensure_output_folder

        configure_threads(self.threads)
        detector, train = self.resolved()
        sequences = [open_sequence(self.root, name) for name in self.sequences]
        check_training_inputs(sequences, self.labels)
        ensure_output_folder(self.out)
        path = train_detector(sequences, self.labels, self.out, detector, train, init=self.init)
        print(f"checkpoint: {path}")

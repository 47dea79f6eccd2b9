"""``vsrd detect``: run a trained detector and write KITTI predictions."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path

import torch


@dataclass(frozen=True)
class Detect:
    """Detect cars in every frame of SEQUENCES and write OUT/<sequence>/<frame:010d>.txt.

    Each line is a KITTI label with a 16th column, the score (centre score x predicted
    confidence); `vsrd evaluate` reads these files.
    """

    ckpt: Path
    """Checkpoint written by `vsrd train` (OUT/last.pt)."""
    root: Path
    """Dataset root: a KITTI-360 root (with --sequences) or a folder holding plain sequence folders."""
    sequences: tuple[str, ...]
    """Sequence names to run on."""
    out: Path
    """Prediction folder."""
    batch_size: int = 4
    """Images per forward pass."""
    score_threshold: float | None = None
    """Drop detections scoring below this (default: the checkpoint's decode setting)."""
    device: str = "auto"
    """'auto' (GPU if present), 'cpu' or 'cuda[:i]'."""

    def run(self) -> None:
        from vsrd.data.folder import open_sequence
        from vsrd.detector.checkpoint import load_detector
        from vsrd.detector.infer import detect_sequence, write_detections
        from vsrd.validation import ensure_output_folder

        sequences = [open_sequence(self.root, name) for name in self.sequences]  # checked first
        ensure_output_folder(self.out)
        device = self.device
        if device == "auto":
            device = "cuda" if torch.cuda.is_available() else "cpu"
        model, config = load_detector(self.ckpt, device)
        if self.score_threshold is not None:
            config = dataclasses.replace(
                config, decode=dataclasses.replace(config.decode, score_threshold=self.score_threshold)
            )
        for sequence in sequences:
            detections = detect_sequence(
                model, config, sequence, batch_size=self.batch_size, device=device, progress=True
            )
            boxes = write_detections(self.out, sequence.name, detections)
            print(f"{sequence.name}: {boxes} boxes in {len(detections)} frames -> {self.out / sequence.name}")

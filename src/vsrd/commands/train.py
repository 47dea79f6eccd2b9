"""``vsrd train``: train the monocular 3D detector on KITTI-format labels (pseudo or ground truth)."""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Any

import tyro

from vsrd.detector.config import DetectorConfig, TrainConfig
from vsrd.detector.recipes import RECIPES, RecipeName, recipe


@dataclass(frozen=True)
class Train:
    """Train the detector on images of SEQUENCES under ROOT and labels in LABELS/<sequence>/<frame:010d>.txt.

    Labels with a 16th column (pseudo labels from `vsrd autolabel`) weight each instance's
    regression loss by that confidence; 15-column ground truth has confidence 1. Rerunning with
    the same --out resumes from OUT/last.pt. Under torchrun it trains with DDP. --recipe picks
    the defaults of every other flag (gpu: full resolution; cpu: a quarter of it, see
    vsrd.detector.recipes); flags given on the command line override them.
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
    recipe: RecipeName = "gpu"
    """Defaults of the flags below: gpu (full resolution) or cpu (a quarter of it, minutes per run)."""
    detector: DetectorConfig = field(default_factory=lambda: RECIPES["gpu"].detector)
    """The network, input, targets, losses, augmentation and decoding."""
    train: Annotated[TrainConfig, tyro.conf.OmitArgPrefixes] = field(
        default_factory=lambda: RECIPES["gpu"].train
    )
    """Optimisation: --steps, --batch-size, --learning-rate, --fraction, --no-confidence-weighting, ..."""
    threads: int | None = None
    """torch intra-op threads of this process (default: OMP_NUM_THREADS, else available cores / local processes)."""

    @classmethod
    def cli_default(cls, argv: Sequence[str]) -> Train:
        """The defaults the command line starts from: those of the ``--recipe`` named in ``argv``
        (required fields stay required)."""
        name = "gpu"
        for index, arg in enumerate(argv):
            if arg == "--recipe" and index + 1 < len(argv):
                name = argv[index + 1]
            elif arg.startswith("--recipe="):
                name = arg.split("=", 1)[1]
        chosen_name = name if name in RECIPES else "gpu"
        chosen = recipe(chosen_name)
        values = {field.name: field.default for field in dataclasses.fields(cls)
                  if field.default is not dataclasses.MISSING}
        values.update(root=tyro.MISSING, sequences=tyro.MISSING, labels=tyro.MISSING,
                      recipe=chosen_name, detector=chosen.detector, train=chosen.train)
        # tyro.MISSING marks the required flags; set without __init__, whose runtime type
        # check (beartype in the tests) would reject the placeholder.
        default = object.__new__(cls)
        for key, value in values.items():
            object.__setattr__(default, key, value)
        return default

    @classmethod
    def from_recipe(cls, name: str, root: Path, sequences: tuple[str, ...], labels: Path,
                    **fields: Any) -> Train:
        """The command with the named recipe's defaults (for Python callers)."""
        chosen = recipe(name)
        values: dict[str, Any] = {"recipe": name, "detector": chosen.detector, "train": chosen.train}
        values.update(fields)
        return cls(root=root, sequences=sequences, labels=labels, **values)

    def run(self) -> None:
        from vsrd.data.folder import open_sequence
        from vsrd.detector.train import train_detector
        from vsrd.threads import configure_threads
        from vsrd.validation import check_training_inputs, ensure_output_folder

        configure_threads(self.threads)
        sequences = [open_sequence(self.root, name) for name in self.sequences]
        check_training_inputs(sequences, self.labels)
        ensure_output_folder(self.out)
        path = train_detector(sequences, self.labels, self.out, self.detector, self.train, init=self.init)
        print(f"checkpoint: {path}")

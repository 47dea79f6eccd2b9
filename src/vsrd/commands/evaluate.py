"""``vsrd evaluate``: KITTI-style AP of prediction label files against ground-truth label files."""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

from vsrd.data.kitti_labels import write_text_atomic
from vsrd.evaluation import EvaluationConfig, evaluate_directories, format_table


@dataclass(frozen=True)
class Evaluate:
    """AP (R40 and R11) of Car for 3D, BEV and 2D overlaps 0.7 / 0.5 / 0.3, Easy / Moderate / Hard.

    Files pair by relative path (numeric stems compared as numbers, so 000012.txt pairs with
    0000000012.txt). A GT file without a prediction file has no detections; a prediction file
    without GT is an error.
    """

    gt: Path
    """Ground-truth label folder (e.g. written by ``vsrd export-gt``); subfolders allowed."""
    pred: Path
    """Prediction label folder (16 columns: the 16th is the score), same layout as --gt."""
    json: Path | None = None
    """Write the results here as JSON (AP in percent)."""
    min_frame_confidence: float | None = None
    """Keep only frames whose mean prediction score is at least this (the paper reports 0.0 and
    0.8); frames without predictions count as mean 0. Default: every frame."""
    objects: Literal["all", "static", "moving"] = "all"
    """Evaluate only static or only moving GT (flags from moving.json beside the GT files); the
    other kind is ignored (matched predictions are neither true nor false positives)."""
    calibration: bool = False
    """Also report whether the confidence ranks label quality: Spearman's rank correlation of
    each prediction's score with its BEV IoU (Hungarian-paired GT per frame, 0 if unpaired) and
    the mean IoU per score bin (JSON key ``calibration``; ``vsrd.calibration``)."""
    config: EvaluationConfig = field(default_factory=EvaluationConfig)
    """The protocol (class, overlaps, difficulties, recall sets, recall thresholds; default the
    KITTI devkit's), e.g. `--config.recall-sets AP40` for R40 only,
    `--config.recall-thresholds uncapped` for the variant without the small-set cap."""

    def run(self) -> None:
        config = self.config
        if self.json is not None:
            from vsrd.validation import ensure_output_folder

            ensure_output_folder(self.json.parent, "--json")
        results = evaluate_directories(
            self.gt,
            self.pred,
            objects=self.objects,
            min_frame_confidence=self.min_frame_confidence,
            config=config,
        )
        print(format_table(results))
        if self.calibration:
            from vsrd.calibration import calibrate_directories, format_calibration

            results["calibration"] = calibrate_directories(self.gt, self.pred)
            print(format_calibration(results["calibration"]))
        if self.json is not None:
            write_text_atomic(self.json, json.dumps(results, indent=2) + "\n")
            print(f"wrote {self.json}")

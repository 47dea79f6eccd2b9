"""``vsrd visualize``: pictures of the 3D labels of a sequence and one static HTML page."""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path

from vsrd.data.sequence import DataError
from vsrd.report.build import ReportConfig

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Visualize:
    """Draw pseudo labels, predictions and ground truth of a sequence's targets into an HTML report."""

    root: Path
    """KITTI-360 root folder, or a plain sequence folder."""

    labels: Path
    """The auto-labeler's output folder (holding labels/<sequence>/ and targets/<sequence>/)."""

    out: Path
    """Folder for index.html and its images/ (created)."""

    sequence: str | None = None
    """KITTI-360 sequence name, e.g. 2013_05_28_drive_0003_sync (not needed for a plain folder)."""

    predictions: Path | None = None
    """Detector predictions folder holding <sequence>/<frame:010d>.txt."""

    evaluation: Path | None = None
    """Evaluation JSON written by `vsrd evaluate`, shown as tables."""

    max_targets: int | None = None
    """Show at most this many targets, spread evenly over the sequence; None shows all."""

    ground_truth: bool = True
    """Draw KITTI-360 ground-truth boxes when the 3D box file exists (for viewing only)."""

    config: ReportConfig = field(default_factory=ReportConfig)
    """Report settings, e.g. `--config.masks.downsample 8` (coarser rendered masks),
    `--config.mask-renderer scene` (the auto-labeler's NeuS renderer: soft, slow on CPU),
    `--config.animation.no-enabled` (no animated overview)."""

    def run(self) -> None:
        from vsrd.data.folder import open_sequence
        from vsrd.report.build import build_report
        from vsrd.validation import ensure_output_folder

        sequence = open_sequence(self.root, self.sequence)
        ensure_output_folder(self.out)
        ground_truth = self._ground_truth(sequence.name)
        page = build_report(
            sequence,
            self.labels,
            self.out,
            predictions_dir=self.predictions,
            ground_truth=ground_truth,
            ground_truth_poses=self._true_poses(sequence.name) if ground_truth is not None else None,
            evaluation=self.evaluation,
            max_targets=self.max_targets,
            config=self.config,
        )
        print(page)

    def _true_poses(self, name: str) -> dict:
        """Noise-free poses of a synthetic sequence (cam0_to_world_true.txt), else none."""
        from vsrd.data.export_gt import read_true_poses

        return read_true_poses(Path(self.root), name)

    def _ground_truth(self, name: str):  # noqa: ANN202 - GroundTruth | None, imported lazily
        if not self.ground_truth or self.sequence is None:
            return None
        from vsrd.data.kitti360 import boxes_xml_path, read_kitti360_ground_truth

        if not boxes_xml_path(Path(self.root), name).is_file():
            log.info("no 3D box file for %s: ground truth not drawn", name)
            return None
        try:
            return read_kitti360_ground_truth(self.root, name)
        except DataError as error:
            log.warning("ground truth not drawn: %s", error)
            return None

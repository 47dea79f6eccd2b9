"""``vsrd export-gt``: KITTI ground-truth labels of a KITTI-360 sequence."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from vsrd.data.export_gt import export_ground_truth


@dataclass(frozen=True)
class ExportGt:
    """Write per-frame KITTI ground-truth labels (cars with a mask in the frame) for evaluation."""

    root: Path
    """KITTI-360 root folder (holds calibration/, data_poses/, data_2d_semantics/, data_3d_bboxes/)."""
    sequence: str
    """Sequence name, e.g. 2013_05_28_drive_0000_sync."""
    out: Path
    """Output folder; labels go to OUT/SEQUENCE/<frame>.txt, moving flags to OUT/SEQUENCE/moving.json."""
    progress: bool = True
    """Show a progress bar (--no-progress: none)."""

    def run(self) -> None:
        summary = export_ground_truth(  # checks every frame before writing
            self.root, self.sequence, self.out, progress=self.progress
        )
        print(
            f"wrote {summary.boxes} boxes in {summary.frames} frames to {summary.directory}"
            + (f" ({summary.masks_without_box} car masks without a 3D box left out)"
               if summary.masks_without_box else "")
        )

"""``vsrd view``: an interactive Rerun recording of a sequence and its 3D labels."""

from __future__ import annotations

import sys
from dataclasses import dataclass
from pathlib import Path

from vsrd.data.sequence import DataError


@dataclass(frozen=True)
class View:
    """Write a Rerun recording (.rrd): the camera trajectory, every frame's image with its instance
    masks, the pseudo-label boxes (colour = confidence), ground truth when given, and each car's
    track over time. Open it with `rerun FILE.rrd` (needs `pip install "vsrd[view]"`)."""

    root: Path
    """Dataset root: a KITTI-360 root (with --sequence) or a plain sequence folder."""
    out: Path
    """The .rrd file to write."""
    labels: Path | None = None
    """The auto-labeler's output folder (labels/SEQUENCE/ and targets/SEQUENCE/); none: data only."""
    sequence: str | None = None
    """KITTI-360 sequence name (not needed for a plain folder)."""
    ground_truth: Path | None = None
    """Ground-truth KITTI label folder (e.g. `vsrd export-gt` output, GT/SEQUENCE/ or the folder itself), drawn for viewing only."""
    frames: str | None = None
    """Only frames a <= index < b, written a:b (either side may be empty)."""
    downsample: int = 1
    """Keep every k-th pixel of images and masks (smaller files)."""
    jpeg_quality: int | None = 85
    """JPEG quality of the stored images; None stores them uncompressed."""
    progress: bool = True
    """Show a progress bar (--no-progress: none)."""

    def run(self) -> None:
        from vsrd.autolabel.run import restrict_frames
        from vsrd.commands.autolabel import parse_frames
        from vsrd.data.folder import open_sequence
        from vsrd.report.recording import write_recording
        from vsrd.report.records import target_records

        try:
            sequence = restrict_frames(open_sequence(self.root, self.sequence), parse_frames(self.frames))
            labels_dir = records = None
            if self.labels is not None:
                labels_dir = self.labels / "labels" / sequence.name
                records = target_records(self.labels / "targets" / sequence.name)
                if not labels_dir.is_dir():
                    raise DataError(f"{self.labels}: no labels/{sequence.name}/ folder")
            truth = None
            if self.ground_truth is not None:
                nested = self.ground_truth / sequence.name
                truth = nested if nested.is_dir() else self.ground_truth
            summary = write_recording(sequence, self.out, labels_dir, records, truth,
                                      downsample=self.downsample, jpeg_quality=self.jpeg_quality,
                                      progress=self.progress)
        except (DataError, ValueError) as error:
            print(f"vsrd view: error: {error}", file=sys.stderr)
            raise SystemExit(2) from None
        print(f"{sequence.name}: {summary.frames} frames, {summary.label_boxes} label boxes, "
              f"{summary.ground_truth_boxes} ground-truth boxes, {summary.tracks} tracks -> "
              f"{summary.path}\nopen it with: rerun {summary.path}")

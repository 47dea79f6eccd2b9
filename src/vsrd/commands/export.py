"""``vsrd export``: pseudo labels (or detector predictions) as an Omni3D-style JSON file."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from vsrd.data.sequence import DataError


def label_folder(labels: Path, sequence: str) -> Path:
    """The label files of a sequence: ``LABELS/labels/SEQ`` (autolabel output), else ``LABELS/SEQ``
    (``vsrd detect`` output, ground truth), else ``LABELS`` itself."""
    for candidate in (labels / "labels" / sequence, labels / sequence, labels):
        if candidate.is_dir() and any(candidate.glob("*.txt")):
            return candidate
    raise DataError(f"{labels}: no label files for {sequence} (looked in labels/{sequence}/, "
                    f"{sequence}/ and the folder itself)")


@dataclass(frozen=True)
class Export:
    """Write the labels of a sequence as Omni3D JSON (images with intrinsics; per object the 3D
    centre, dimensions, rotation matrix R_cam and corners in the camera frame, 2D boxes, score),
    the format Cube R-CNN and other Omni3D detectors read. Fields: docs/omni3d_export.md."""

    root: Path
    """Dataset root: a KITTI-360 root (with --sequence) or a plain sequence folder."""
    labels: Path
    """The auto-labeler's output folder (holding labels/SEQUENCE/), or a folder of <frame>.txt files."""
    out: Path
    """The JSON file to write."""
    sequence: str | None = None
    """KITTI-360 sequence name (not needed for a plain folder)."""

    def run(self) -> None:
        import sys

        from vsrd.data.folder import open_sequence
        from vsrd.data.omni3d import export_labels

        try:
            sequence = open_sequence(self.root, self.sequence)
            folder = label_folder(self.labels, sequence.name)
            document = export_labels(sequence, folder, self.out, relative_to=self.root)
        except DataError as error:
            print(f"vsrd export: error: {error}", file=sys.stderr)
            raise SystemExit(2) from None
        print(f"{sequence.name}: {len(document['images'])} images, "
              f"{len(document['annotations'])} boxes -> {self.out}")

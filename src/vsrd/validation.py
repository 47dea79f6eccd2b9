"""Input checks shared by the commands, and the one error type the CLI turns into one line.

Commands raise :class:`~vsrd.data.sequence.DataError` (bad files: the message names the file and
line or frame) or :class:`UsageError` (bad option values); ``vsrd.cli.main`` prints either as
``vsrd <command>: error: <message>`` and exits with status 2, as it does for an output folder
that cannot be written (an ``OSError`` naming the path).
"""

from __future__ import annotations

import os
from collections.abc import Iterable
from pathlib import Path

import numpy as np

from vsrd.data.sequence import DataError

RIGID_TOLERANCE = 1e-3
"""Largest |R^T R - I| entry and |det R - 1| accepted for a rigid pose (text files round)."""


class UsageError(ValueError):
    """An option value that cannot work (e.g. ``--frames 0``); the message names the option."""


def require(condition: bool, message: str) -> None:
    """Raise :class:`UsageError` with ``message`` unless ``condition``."""
    if not condition:
        raise UsageError(message)


def check_rigid_pose(matrix: np.ndarray, where: str) -> None:
    """A (4, 4) pose must be a rigid motion: orthonormal rotation with det +1, bottom row
    ``0 0 0 1``. ``where`` (``file:line (frame n)``) goes into the error.

    >>> check_rigid_pose(np.eye(4), "poses.txt:1")
    >>> check_rigid_pose(np.diag([1.5, 1.5, 1.5, 1.0]), "poses.txt:2 (frame 7)")
    Traceback (most recent call last):
    ...
    vsrd.data.sequence.DataError: poses.txt:2 (frame 7): rotation is not orthonormal (max |R^T R - I| = 1.25, tolerance 0.001)
    """
    if not np.allclose(matrix[3], [0.0, 0.0, 0.0, 1.0], rtol=0.0, atol=1e-9):
        row = " ".join(f"{value:g}" for value in matrix[3])
        raise DataError(f"{where}: bottom row is {row}, expected 0 0 0 1")
    rotation = matrix[:3, :3]
    orthogonality = float(np.abs(rotation.T @ rotation - np.eye(3)).max())
    if orthogonality > RIGID_TOLERANCE:
        raise DataError(
            f"{where}: rotation is not orthonormal (max |R^T R - I| = {orthogonality:.3g}, "
            f"tolerance {RIGID_TOLERANCE:g})"
        )
    determinant = float(np.linalg.det(rotation))
    if abs(determinant - 1.0) > RIGID_TOLERANCE:
        raise DataError(f"{where}: rotation has determinant {determinant:.3g}, expected 1 (a mirror?)")


def ensure_output_folder(path: Path, option: str = "--out") -> Path:
    """Create ``path`` (with parents) and check it is writable, before any work is done.

    Raises:
        DataError: the path is below a regular file, is a file, or cannot be written.
    """
    path = Path(path)
    for parent in [path, *path.parents]:
        if parent.exists() and not parent.is_dir():
            raise DataError(f"{option} {path}: {parent} is a file, not a folder")
        if parent.exists():
            break
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as error:
        raise DataError(f"{option} {path}: cannot create the folder ({error.strerror})") from None
    if not os.access(path, os.W_OK | os.X_OK):
        raise DataError(f"{option} {path}: folder is not writable")
    return path


def check_images(paths: Iterable[Path]) -> None:
    """Every image opens (header and size; pixels are decoded later, when used).

    Raises:
        DataError: naming the first missing or unreadable image.
    """
    from PIL import Image, UnidentifiedImageError

    for path in paths:
        if not Path(path).is_file():
            raise DataError(f"missing image: {path}")
        try:
            with Image.open(path) as image:
                image.size  # noqa: B018 - the header is read on open
        except (UnidentifiedImageError, OSError) as error:
            raise DataError(f"{path}: cannot read image ({error})") from None


def one_line(message: str) -> str:
    """A message on one line; an exception re-raised from a DataLoader worker keeps only its
    original message (the last line of the embedded traceback)."""
    text = str(message)
    if "Original Traceback" in text:
        last = text.strip().splitlines()[-1]
        text = last.split(": ", 1)[1] if ": " in last else last
    return " ".join(text.split())


def check_synth_options(options) -> None:  # noqa: ANN001 - a SynthConfig (no import cycle)
    """Counts of ``vsrd synth`` (its resolved ``SynthConfig``) that cannot make a sequence."""
    require(options.frames >= 1, f"--frames must be at least 1, got {options.frames}")
    for name in ("parked_cars", "moving_cars"):
        value = getattr(options, name)
        require(value >= 0, f"--{name.replace('_', '-')} must be >= 0, got {value}")


def check_training_inputs(sequences, labels_root: Path) -> None:  # noqa: ANN001 - Sequence list
    """``vsrd train`` needs labelled frames whose images open.

    Raises:
        DataError: no label file for any frame (naming the folder and the expected file names),
            or the first image that is missing or unreadable.
    """
    from vsrd.detector.dataset import find_labelled_frames

    frames = find_labelled_frames(sequences, Path(labels_root))
    if not frames:
        names = ", ".join(sequence.name for sequence in sequences)
        raise DataError(
            f"{labels_root}: no label file for any frame of {names} "
            "(expected LABELS/<sequence>/<frame:010d>.txt)"
        )
    check_images(sequences[frame.sequence].frame(frame.frame).image_path for frame in frames)

"""Atomic file writes: a temporary file beside the target, then a rename, so that a reader (or a
resumed run) never sees a half-written file and a killed run loses at most the file in flight."""

from __future__ import annotations

import os
import tempfile
from collections.abc import Callable
from pathlib import Path


def write_atomic(path: Path, write: Callable[[str], None]) -> None:
    """Call ``write(temporary_path)``, then move the result onto ``path``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    handle, temporary = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    os.close(handle)
    try:
        write(temporary)
        os.replace(temporary, path)
    except BaseException:
        Path(temporary).unlink(missing_ok=True)
        raise


def write_text_atomic(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` atomically."""
    write_atomic(path, lambda temporary: Path(temporary).write_text(text))


def save_torch_atomic(state: object, path: Path) -> None:
    """``torch.save`` to ``path`` atomically."""
    import torch

    write_atomic(path, lambda temporary: torch.save(state, temporary))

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


def write_bytes_atomic(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically."""
    write_atomic(path, lambda temporary: Path(temporary).write_bytes(data))


def save_torch_atomic(state: object, path: Path) -> None:
    """``torch.save`` to ``path`` atomically, byte-reproducibly.

    ``torch.save`` to a file name stores that name (here the temporary one) as the archive's
    folder inside the zip; saved to memory it stores the fixed name ``archive``, so the same
    state gives the same bytes.
    """
    import io

    import torch

    buffer = io.BytesIO()
    torch.save(state, buffer)
    write_bytes_atomic(path, buffer.getvalue())

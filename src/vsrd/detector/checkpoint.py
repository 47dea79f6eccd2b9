"""Checkpoints: written atomically, holding everything needed to resume or to run the detector."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import torch
from torch import nn

from vsrd.data.sequence import DataError
from vsrd.detector.config import DetectorConfig, config_to_dict, detector_config_from_dict
from vsrd.detector.model import MonocularDetector
from vsrd.files import save_torch_atomic

class CheckpointError(DataError):
    """A checkpoint file that exists but is not a readable vsrd detector checkpoint (a
    :class:`DataError`, so the command line reports it as one line)."""


CHECKPOINT_NAME = "last.pt"
"""File name of the latest checkpoint inside a training output folder."""


def save_checkpoint(path: Path, state: dict[str, Any]) -> None:
    """``torch.save`` to a temporary file beside ``path``, then rename (never half-written)."""
    save_torch_atomic(state, Path(path))


def checkpoint_state(
    model: nn.Module,
    config: DetectorConfig,
    step: int,
    optimizer: torch.optim.Optimizer | None = None,
    scheduler: Any = None,
    extra: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """The dictionary a checkpoint holds (``model`` weights, ``config``, ``step``, ...)."""
    state: dict[str, Any] = {
        "model": model.state_dict(),
        "config": config_to_dict(config),
        "step": step,
    }
    if optimizer is not None:
        state["optimizer"] = optimizer.state_dict()
    if scheduler is not None:
        state["scheduler"] = scheduler.state_dict()
    if extra:
        state.update(extra)
    return state


def read_checkpoint(path: Path) -> dict[str, Any]:
    """Load a checkpoint on the CPU; a clear error for a missing or foreign file."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"checkpoint not found: {path}")
    try:
        state = torch.load(path, map_location="cpu", weights_only=False)
    except Exception as error:  # torch raises many types for corrupt files
        first_line = str(error).strip().splitlines()[0] if str(error).strip() else type(error).__name__
        raise CheckpointError(f"{path}: cannot read checkpoint ({first_line})") from None
    if not isinstance(state, dict) or "model" not in state or "config" not in state:
        raise CheckpointError(f"{path}: not a vsrd detector checkpoint (no 'model' and 'config')")
    return state


def load_detector(path: Path, device: torch.device | str = "cpu") -> tuple[MonocularDetector, DetectorConfig]:
    """The network of a checkpoint in eval mode, and its configuration."""
    state = read_checkpoint(path)
    try:
        config = detector_config_from_dict(state["config"])
        model = MonocularDetector(config.model)
        model.load_state_dict(state["model"])
    except (TypeError, RuntimeError, KeyError) as error:
        first_line = str(error).strip().splitlines()[0] if str(error).strip() else type(error).__name__
        raise CheckpointError(f"{path}: checkpoint does not match this detector ({first_line})") from None
    return model.to(device).eval(), config

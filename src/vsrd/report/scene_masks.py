"""Rendered instance masks from the auto-labeler's own silhouette renderer.

The scene rebuilt here holds the record's cuboids and, where the target's saved scene state
(``targets/<sequence>/<frame>.pt`` beside the JSON record, written by ``vsrd autolabel``) holds
a residual distance field, that field too: the optimised, residual-carved shapes. It is rendered
by :class:`vsrd.autolabel.scene.SilhouetteScene` (NeuS, hierarchical sampling) with the
schedule's final standard deviation and union temperature: soft labels as the optimiser saw the
scene at its last step. Without a saved residual field (the ``fast`` preset has none, or the
``.pt`` is missing) the scene is the cuboids alone.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from vsrd.data.sequence import DataError
from vsrd.report.masks import RenderLabels, scene_label_renderer
from vsrd.report.records import TargetRecord

RANGE_MARGIN = 1.0
"""Half-width (metres) of the decoding ranges put around the record's boxes: the ranges only
need to contain the values, not bound an optimisation."""


@dataclass(frozen=True)
class SceneRenderOptions:
    """Rendering settings; None = the value in the record's ``config["render"]``, else the
    ``paper`` preset's.

    Attributes:
        near, far: ray segment, metres.
        coarse_samples, fine_samples: samples per ray.
        std: NeuS standard deviation, metres (default: the schedule's end, ``std_end``).
        temperature: soft-union temperature, metres (default: ``temperature_end``).
    """

    near: float | None = None
    far: float | None = None
    coarse_samples: int | None = None
    fine_samples: int | None = None
    std: float | None = None
    temperature: float | None = None


PAPER_RENDER = {"near": 0.0, "far": 100.0, "coarse_samples": 100, "fine_samples": 100,
                "std_end": 0.1, "temperature_end": 0.1, "soft_union": True}
"""The ``paper`` preset's rendering values (DESIGN.md), used when a record carries no config."""


RESIDUAL_PREFIX = "residual."
"""Key prefix of the residual field's tensors in a saved scene ``state_dict``."""


def saved_scene_state(record: TargetRecord) -> dict[str, torch.Tensor] | None:
    """The scene ``state_dict`` saved beside a record (same stem, ``.pt``), None if absent."""
    path = Path(record.path).with_suffix(".pt")
    if not path.is_file():
        return None
    try:
        return torch.load(path, map_location="cpu", weights_only=True)
    except Exception as error:  # torch raises many types for a corrupt file
        raise DataError(f"{path}: cannot read the saved scene state ({error})") from None


def saved_residual_field(record: TargetRecord) -> Any:
    """The record's optimised residual distance field (eval mode, no gradients), or None when
    the saved state has none. Its architecture comes from the record's ``config["residual"]``."""
    from vsrd.autolabel.config import ResidualConfig
    from vsrd.autolabel.fields import ResidualDistanceField

    state = saved_scene_state(record)
    if state is None:
        return None
    residual_state = {key[len(RESIDUAL_PREFIX):]: value for key, value in state.items()
                      if key.startswith(RESIDUAL_PREFIX)}
    if not residual_state:
        return None
    r = {**dataclasses.asdict(ResidualConfig()), **(record.config.get("residual") or {})}
    field = ResidualDistanceField(
        len(record.boxes), embedding_dim=r["embedding_dim"], hidden_dim=r["hidden_dim"],
        hidden_layers=r["hidden_layers"], field_hidden_dim=r["field_hidden_dim"],
        field_hidden_layers=r["field_hidden_layers"], octaves=r["octaves"],
        distance_scale=r["distance_scale"], output_offset=r["output_offset"],
        distinct_embeddings=r["distinct_embeddings"],
    )
    try:
        field.load_state_dict(residual_state)
    except RuntimeError as error:
        raise DataError(f"{Path(record.path).with_suffix('.pt')}: the saved residual field does "
                        f"not fit the record's configuration ({error})") from None
    field.requires_grad_(False)
    return field.eval()


def render_settings(
    record: TargetRecord, options: SceneRenderOptions, use_residual: bool = False
) -> dict[str, Any]:
    """Keyword arguments of ``SilhouetteScene.render`` for a record's scene (``use_residual``:
    the scene holds the record's residual field)."""
    saved = {**PAPER_RENDER, **(record.config.get("render") or {})}
    pick = lambda mine, key: saved[key] if mine is None else mine  # noqa: E731
    return {
        "near": float(pick(options.near, "near")),
        "far": float(pick(options.far, "far")),
        "coarse_samples": int(pick(options.coarse_samples, "coarse_samples")),
        "fine_samples": int(pick(options.fine_samples, "fine_samples")),
        "std": float(pick(options.std, "std_end")),
        "temperature": float(pick(options.temperature, "temperature_end")),
        "use_residual": use_residual,
        "eikonal": False,
        "cos_anneal_ratio": 1.0,
        "soft": bool(saved["soft_union"]),
        "residual_margin": saved.get("residual_margin"),
        "perturb": False,
    }


def record_scene(record: TargetRecord, residual: Any = None) -> Any:
    """A ``SilhouetteScene`` holding the record's boxes (aligned frame) and ``residual`` (a
    residual distance field with one instance per box, or None)."""
    from vsrd.autolabel.fields import BoxParameters
    from vsrd.autolabel.scene import SilhouetteScene

    centres = np.array([box.centre for box in record.boxes], dtype=np.float64).reshape(-1, 3)
    sizes = np.array([box.size_lhw for box in record.boxes], dtype=np.float64).reshape(-1, 3)
    yaws = np.array([box.yaw for box in record.boxes], dtype=np.float64)
    location_range = tuple(
        (float(low) - RANGE_MARGIN, float(high) + RANGE_MARGIN)
        for low, high in zip(centres.min(axis=0), centres.max(axis=0))
    )
    half_size_range = tuple(
        (max(float(low) / 2 - RANGE_MARGIN, 1e-3), float(high) / 2 + RANGE_MARGIN)
        for low, high in zip(sizes.min(axis=0), sizes.max(axis=0))
    )
    boxes = BoxParameters(
        len(record.boxes),
        location_range=location_range,
        half_size_range=half_size_range,
        initial_location=torch.tensor(centres, dtype=torch.float32),
        initial_size=torch.tensor(sizes, dtype=torch.float32),
        initial_yaw=torch.tensor(yaws, dtype=torch.float32),
    )
    scene = SilhouetteScene(boxes, residual)
    scene.requires_grad_(False)
    return scene


def record_scene_renderer(
    record: TargetRecord, options: SceneRenderOptions = SceneRenderOptions()
) -> tuple[RenderLabels, list[int]]:
    """Label renderer of a record's scene (cuboids, carved by the saved residual field when
    there is one) and the instance id of each label column."""
    residual = saved_residual_field(record)
    settings = render_settings(record, options, use_residual=residual is not None)
    return (
        scene_label_renderer(record_scene(record, residual), **settings),
        [box.instance_id for box in record.boxes],
    )

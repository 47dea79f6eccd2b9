"""Rendered instance masks from the auto-labeler's own silhouette renderer.

A target record keeps the optimised boxes but not the residual distance field's weights, so the
scene rebuilt here is the record's cuboids alone (``use_residual=False``), rendered by
:class:`vsrd.autolabel.scene.SilhouetteScene` (NeuS, hierarchical sampling) with the schedule's
final standard deviation and union temperature: soft labels exactly as the optimiser saw the
boxes at its last step, minus the residual carving.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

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


def render_settings(record: TargetRecord, options: SceneRenderOptions) -> dict[str, Any]:
    """Keyword arguments of ``SilhouetteScene.render`` for a record's cuboid scene."""
    saved = {**PAPER_RENDER, **(record.config.get("render") or {})}
    pick = lambda mine, key: saved[key] if mine is None else mine  # noqa: E731
    return {
        "near": float(pick(options.near, "near")),
        "far": float(pick(options.far, "far")),
        "coarse_samples": int(pick(options.coarse_samples, "coarse_samples")),
        "fine_samples": int(pick(options.fine_samples, "fine_samples")),
        "std": float(pick(options.std, "std_end")),
        "temperature": float(pick(options.temperature, "temperature_end")),
        "use_residual": False,
        "eikonal": False,
        "cos_anneal_ratio": 1.0,
        "soft": bool(saved["soft_union"]),
        "perturb": False,
    }


def record_scene(record: TargetRecord) -> Any:
    """A ``SilhouetteScene`` holding the record's boxes (aligned frame), no residual field."""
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
    scene = SilhouetteScene(boxes, None)
    scene.requires_grad_(False)
    return scene


def record_scene_renderer(
    record: TargetRecord, options: SceneRenderOptions = SceneRenderOptions()
) -> tuple[RenderLabels, list[int]]:
    """Label renderer of a record's cuboid scene and the instance id of each label column."""
    return (
        scene_label_renderer(record_scene(record), **render_settings(record, options)),
        [box.instance_id for box in record.boxes],
    )

"""Per-target diagnostics: loss curves over the optimisation steps and confidence per instance."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vsrd.report.figures import figure_to_rgb, new_figure
from vsrd.report.palette import instance_colour, to_unit_rgb
from vsrd.report.records import LOSS_TERMS, TargetRecord


@dataclass(frozen=True)
class DiagnosticsStyle:
    """Diagnostics plot settings.

    Attributes:
        size_inches: figure (width, height), inches (two panels side by side).
        dpi: dots per inch; the picture is ``size_inches * dpi`` pixels.
        confidence_threshold: dashed reference line on the confidence panel (the paper's
            high-confidence subset uses 0.8).
    """

    size_inches: tuple[float, float] = (10.0, 3.5)
    dpi: int = 100
    confidence_threshold: float = 0.8


def loss_series(history: list[dict[str, float]]) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Per loss term present in the history: (steps, values), finite values only."""
    series = {}
    for term in LOSS_TERMS:
        pairs = [
            (entry.get("step", index), entry[term])
            for index, entry in enumerate(history)
            if term in entry and np.isfinite(entry[term])
        ]
        if pairs:
            steps, values = zip(*pairs)
            series[term] = (np.asarray(steps, dtype=np.float64), np.asarray(values, dtype=np.float64))
    return series


def draw_diagnostics(record: TargetRecord, style: DiagnosticsStyle = DiagnosticsStyle()) -> np.ndarray:
    """Loss curves (left, log scale when all values are positive) and confidence per instance
    (right, bars in the instance colours).

    Returns:
        (H, W, 3) uint8 RGB with ``(W, H) = size_inches * dpi``.
    """
    figure = new_figure(style.size_inches, style.dpi)
    losses, confidences = figure.subplots(1, 2, gridspec_kw={"width_ratios": [3, 2]})
    series = loss_series(record.loss_history)
    for term, (steps, values) in series.items():
        losses.plot(steps, values, label=term, linewidth=1.8 if term == "total" else 1.1)
    if series:
        if all((values > 0).all() for _, values in series.values()):
            losses.set_yscale("log")
        losses.legend(fontsize=8)
    else:
        losses.text(0.5, 0.5, "no loss history", ha="center", va="center", transform=losses.transAxes)
    losses.set_xlabel("step")
    losses.set_ylabel("loss")
    losses.set_title(f"losses, target frame {record.target_frame}", fontsize=10)
    losses.grid(True, linewidth=0.4, alpha=0.5)

    names = [str(box.instance_id) for box in record.boxes]
    values = [box.confidence for box in record.boxes]
    colours = [to_unit_rgb(instance_colour(box.instance_id)) for box in record.boxes]
    positions = np.arange(len(names))
    confidences.bar(positions, values, color=colours, edgecolor="black", linewidth=0.6)
    for position, value in zip(positions, values):
        confidences.text(position, value + 0.02, f"{value:.2f}", ha="center", fontsize=8)
    confidences.axhline(style.confidence_threshold, color="grey", linestyle="--", linewidth=0.8)
    confidences.set_xticks(positions, names)
    confidences.set_ylim(0.0, 1.1)
    confidences.set_xlabel("instance id")
    confidences.set_ylabel("confidence")
    confidences.set_title("confidence per instance", fontsize=10)
    figure.tight_layout()
    return figure_to_rgb(figure)

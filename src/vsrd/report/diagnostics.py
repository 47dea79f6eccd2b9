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


def loss_curves(history: list[dict[str, float]]) -> list[tuple[str, np.ndarray, np.ndarray]]:
    """What the log-scale loss panel plots: (legend label, steps, values) per term, positive
    values only; a term is 0 while switched off (e.g. eikonal before the warm-up), and a term
    that never switched on is labelled ``"<term> (off)"`` with no points."""
    curves = []
    for term, (steps, values) in loss_series(history).items():
        active = values > 0
        curves.append((term if active.any() else f"{term} (off)", steps[active], values[active]))
    return curves


def draw_diagnostics(record: TargetRecord, style: DiagnosticsStyle = DiagnosticsStyle()) -> np.ndarray:
    """Loss curves (left, log scale; zero values, i.e. terms switched off, are left out) and
    confidence per instance (right, bars in the instance colours).

    Returns:
        (H, W, 3) uint8 RGB with ``(W, H) = size_inches * dpi``.
    """
    figure = new_figure(style.size_inches, style.dpi)
    losses, confidences = figure.subplots(1, 2, gridspec_kw={"width_ratios": [3, 2]})
    curves = loss_curves(record.loss_history)
    for label, steps, values in curves:
        losses.plot(steps, values, label=label, linewidth=1.8 if label == "total" else 1.1)
    if curves:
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

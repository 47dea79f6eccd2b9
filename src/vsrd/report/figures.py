"""Matplotlib plumbing shared by the plots: Agg canvases rendered to RGB arrays."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")

import numpy as np  # noqa: E402
from matplotlib.backends.backend_agg import FigureCanvasAgg  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402


def new_figure(size_inches: tuple[float, float], dpi: int) -> Figure:
    """A figure on its own Agg canvas (no pyplot state, safe in threads and tests)."""
    figure = Figure(figsize=size_inches, dpi=dpi)
    FigureCanvasAgg(figure)
    return figure


def figure_to_rgb(figure: Figure) -> np.ndarray:
    """Render a figure to (H, W, 3) uint8 RGB with ``H, W = size_inches * dpi`` (rounded)."""
    canvas = figure.canvas
    canvas.draw()
    rgba = np.asarray(canvas.buffer_rgba())
    return np.ascontiguousarray(rgba[..., :3])

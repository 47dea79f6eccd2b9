"""Bird's-eye view of a frame or a target's group: ground truth vs pseudo boxes, the ego path,
confidence as colour.

Convention: the plot's frame is one camera's frame (normally the target camera): horizontal axis
= camera x (right), vertical axis = camera z (forward), metres. Boxes are drawn by their bottom
face (x-z footprint) with a line from the centre to the front face marking the heading.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from matplotlib import colormaps
from matplotlib.axes import Axes
from matplotlib.cm import ScalarMappable
from matplotlib.colors import Colormap, Normalize
from matplotlib.patches import Polygon

from vsrd.report.boxes import DrawnBox
from vsrd.report.figures import figure_to_rgb, new_figure
from vsrd.report.overlay import BoxLayer
from vsrd.report.palette import to_unit_rgb


@dataclass(frozen=True)
class BevStyle:
    """Bird's-eye-view plot settings.

    Attributes:
        size_inches: figure (width, height), inches.
        dpi: dots per inch; the picture is ``size_inches * dpi`` pixels.
        margin: free space around the drawn content, metres.
        max_extent: plotted half-width / depth never exceed this, metres (far boxes are cut).
        confidence_colormap: matplotlib colormap of scored boxes' fill, over [0, 1].
        fill_alpha: opacity of the scored fill.
        line_width: box outline width, points.
    """

    size_inches: tuple[float, float] = (6.0, 6.0)
    dpi: int = 100
    margin: float = 4.0
    max_extent: float = 80.0
    confidence_colormap: str = "viridis"
    fill_alpha: float = 0.55
    line_width: float = 1.6


def footprint(box: DrawnBox) -> np.ndarray:
    """(4, 2) bottom-face corners (x, z) of a box, in corner order 0..3."""
    return box.corners()[:4][:, [0, 2]]


def heading_segment(box: DrawnBox) -> np.ndarray:
    """(2, 2) from the box centre to the middle of its front face, (x, z)."""
    corners = box.corners()
    front = corners[[0, 1]].mean(axis=0)
    return np.array([[box.centre[0], box.centre[2]], [front[0], front[2]]])


def draw_bev(
    layers: list[BoxLayer],
    ego_path: np.ndarray | None = None,
    title: str = "",
    style: BevStyle = BevStyle(),
    tracks: list[np.ndarray] | None = None,
) -> np.ndarray:
    """Plot box layers, the ego path and moving cars' tracks from above.

    Boxes with a score are filled by the confidence colormap (a colour bar shows the scale) and
    outlined in the layer colour; boxes without one (ground truth) are outlined only.

    Args:
        layers: boxes per kind, all in the plot's camera frame.
        ego_path: (P, 3) camera centres in the same frame, in time order; the target camera is
            marked as the origin.
        title: plot title.
        tracks: per moving car, (P, 3) box centres over time in the same frame (drawn as a
            dotted line with dots).

    Returns:
        (H, W, 3) uint8 RGB with ``(W, H) = size_inches * dpi``.
    """
    figure = new_figure(style.size_inches, style.dpi)
    axes = figure.add_subplot(1, 1, 1)
    colormap = colormaps[style.confidence_colormap]
    normalise = Normalize(0.0, 1.0)
    points = [np.zeros((1, 2))]
    any_scored = False
    for layer in layers:
        colour = to_unit_rgb(layer.colour)
        for index, box in enumerate(layer.boxes):
            corners = footprint(box)
            fill = box.score is not None and layer.fill_by_score
            any_scored |= fill
            face = (*colormap(normalise(box.score))[:3], style.fill_alpha) if fill else "none"
            axes.add_patch(
                Polygon(
                    corners,
                    closed=True,
                    facecolor=face,
                    edgecolor=colour,
                    linewidth=style.line_width,
                    linestyle="solid" if fill or box.score is None else "dashed",
                    label=layer.name if index == 0 else None,
                )
            )
            heading = heading_segment(box)
            axes.plot(heading[:, 0], heading[:, 1], color=colour, linewidth=style.line_width)
            points.append(corners)
    if ego_path is not None and len(ego_path):
        path = np.asarray(ego_path)[:, [0, 2]]
        axes.plot(path[:, 0], path[:, 1], "-o", color="black", markersize=2.5, linewidth=1.0,
                  label="ego path")
        points.append(path)
    for index, track in enumerate(tracks or []):
        track = np.asarray(track)[:, [0, 2]]
        axes.plot(track[:, 0], track[:, 1], ":o", color="tab:red", markersize=2.0,
                  linewidth=1.0, label="moving-car track" if index == 0 else None)
        points.append(track)
    axes.plot([0.0], [0.0], marker="^", color="black", markersize=9, linestyle="none",
              label="camera")
    _set_limits(axes, np.concatenate(points, axis=0), style)
    axes.set_aspect("equal", adjustable="box")
    axes.set_xlabel("x (m, right)")
    axes.set_ylabel("z (m, forward)")
    axes.grid(True, linewidth=0.4, alpha=0.5)
    if title:
        axes.set_title(title, fontsize=10)
    axes.legend(loc="best", fontsize=8, framealpha=0.8)
    if any_scored:
        mappable = figure.colorbar(
            _scalar_mappable(colormap, normalise), ax=axes, fraction=0.046, pad=0.04
        )
        mappable.set_label("confidence")
    figure.tight_layout()
    return figure_to_rgb(figure)


def _scalar_mappable(colormap: Colormap, normalise: Normalize) -> ScalarMappable:
    return ScalarMappable(norm=normalise, cmap=colormap)


def _set_limits(axes: Axes, points: np.ndarray, style: BevStyle) -> None:
    """Square limits around the content (equal scales on both axes), within ``max_extent``."""
    low = np.clip(points.min(axis=0) - style.margin, -style.max_extent, style.max_extent)
    high = np.clip(points.max(axis=0) + style.margin, -style.max_extent, style.max_extent)
    centre = (low + high) / 2
    half_span = max(float((high - low).max()) / 2, 1.0)
    axes.set_xlim(centre[0] - half_span, centre[0] + half_span)
    axes.set_ylim(centre[1] - half_span, centre[1] + half_span)

"""3D boxes projected on a frame: pseudo labels, predictions and ground truth in distinct colours.

Each box is drawn as its 12 edges, clipped at the near plane before projection and then to the
image; the front (heading) face carries a cross; the score is written beside the box. Drawn with
OpenCV (anti-aliased, sub-pixel end points). Convention: camera frame, pixels.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from vsrd.report.boxes import DrawnBox, clip_segment_to_rectangle, projected_segments
from vsrd.report.palette import RGB

SUBPIXEL_BITS = 4
"""OpenCV's ``shift``: end points are drawn with 1/16 pixel precision."""


@dataclass(frozen=True)
class OverlayStyle:
    """How boxes are drawn on a frame.

    Attributes:
        line_thickness: edge thickness, pixels.
        near: near-plane depth at which edges are clipped, metres.
        font_scale: OpenCV Hershey font scale of the score text.
        text_thickness: stroke of the score text, pixels.
        text_background: colour of the box behind the score text.
        score_digits: decimals of the written score.
        legend: whether to write a legend of the layers in the top-left corner.
        legend_margin: distance of the legend from the image corner, pixels.
    """

    line_thickness: int = 2
    near: float = 0.1
    font_scale: float = 0.45
    text_thickness: int = 1
    text_background: RGB = (0, 0, 0)
    score_digits: int = 2
    legend: bool = True
    legend_margin: int = 6


@dataclass(frozen=True)
class BoxLayer:
    """Boxes of one kind (e.g. pseudo labels) drawn in one colour.

    Attributes:
        name: legend text, e.g. ``"pseudo labels"``.
        colour: RGB 0..255.
        boxes: the boxes, camera frame of the frame drawn on.
        score_below: write scores under the box instead of above it (keeps two scored layers'
            numbers apart).
        fill_by_score: in the bird's-eye view, fill scored boxes by the confidence colormap.
    """

    name: str
    colour: RGB
    boxes: list[DrawnBox] = field(default_factory=list)
    score_below: bool = False
    fill_by_score: bool = True


def draw_overlay(
    image: np.ndarray,
    intrinsics: np.ndarray,
    layers: list[BoxLayer],
    style: OverlayStyle = OverlayStyle(),
) -> np.ndarray:
    """Draw box layers on a copy of an image.

    Args:
        image: (H, W, 3) uint8 RGB.
        intrinsics: (3, 3) pinhole matrix of the image's camera, pixels.
        layers: drawn in order (later layers on top).
        style: line, text and legend settings.

    Returns:
        (H, W, 3) uint8 RGB, same size as ``image``.
    """
    if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
        raise ValueError(f"expected an (H, W, 3) uint8 image, got {image.shape} {image.dtype}")
    canvas = np.ascontiguousarray(image.copy())
    scores = []
    for layer in layers:
        for box in layer.boxes:
            extent = _draw_box(canvas, intrinsics, box, layer, style)
            if box.score is not None and extent is not None:
                scores.append((f"{box.score:.{style.score_digits}f}", extent, layer))
    occupied: list[tuple[int, int, int, int]] = []
    for text, extent, layer in scores:
        occupied.append(_draw_text(canvas, text, extent, layer, style, occupied))
    if style.legend and layers:
        _draw_legend(canvas, layers, style)
    return canvas


def _draw_box(
    canvas: np.ndarray, intrinsics: np.ndarray, box: DrawnBox, layer: BoxLayer, style: OverlayStyle
) -> tuple[float, float, float, float] | None:
    """Draw one box's visible edges; returns the extent (x1, y1, x2, y2) of what was drawn."""
    edges, diagonals = projected_segments(box, intrinsics, style.near)
    height, width = canvas.shape[:2]
    drawn = []
    for start, end in np.concatenate([edges, diagonals], axis=0):
        clipped = clip_segment_to_rectangle(start, end, (0.0, 0.0), (width - 1.0, height - 1.0))
        if clipped is None:
            continue
        drawn.extend(clipped)
        cv2.line(
            canvas,
            _fixed_point(clipped[0]),
            _fixed_point(clipped[1]),
            layer.colour,
            style.line_thickness,
            cv2.LINE_AA,
            SUBPIXEL_BITS,
        )
    if not drawn:
        return None
    points = np.array(drawn)
    return (points[:, 0].min(), points[:, 1].min(), points[:, 0].max(), points[:, 1].max())


def _fixed_point(point: np.ndarray) -> tuple[int, int]:
    scale = 1 << SUBPIXEL_BITS
    return (int(round(point[0] * scale)), int(round(point[1] * scale)))


def place_label(
    size: tuple[int, int],
    anchor: tuple[float, float],
    step: int,
    image_size: tuple[int, int],
    occupied: list[tuple[int, int, int, int]],
    tries: int = 8,
) -> tuple[int, int, int, int]:
    """A label rectangle ``(x1, y1, x2, y2)`` of ``size`` (w, h) pixels, inside the image, whose
    top-left starts at ``anchor`` and moves by ``step`` rows (negative = up) until it overlaps no
    ``occupied`` rectangle (after ``tries`` moves it stays where it is)."""
    width, height = image_size
    label_width, label_height = size
    x = int(np.clip(anchor[0], 0, max(width - label_width, 0)))
    y = int(anchor[1])
    for _ in range(tries + 1):
        top = int(np.clip(y, 0, max(height - label_height, 0)))
        rectangle = (x, top, x + label_width, top + label_height)
        if not any(_overlap(rectangle, other) for other in occupied):
            return rectangle
        y += step
    return rectangle


def _overlap(a: tuple[int, int, int, int], b: tuple[int, int, int, int]) -> bool:
    return a[0] < b[2] and b[0] < a[2] and a[1] < b[3] and b[1] < a[3]


def _draw_text(
    canvas: np.ndarray,
    text: str,
    extent: tuple[float, float, float, float],
    layer: BoxLayer,
    style: OverlayStyle,
    occupied: list[tuple[int, int, int, int]],
) -> tuple[int, int, int, int]:
    """Write ``text`` at the box's left edge just above its top (or below its bottom when the
    layer says so), moved away from labels already written; returns the label's rectangle."""
    font = cv2.FONT_HERSHEY_SIMPLEX
    (text_width, text_height), baseline = cv2.getTextSize(
        text, font, style.font_scale, style.text_thickness
    )
    size = (text_width + 2, text_height + baseline + 3)
    below = layer.score_below
    anchor = (extent[0], extent[3] + 2 if below else extent[1] - size[1] - 1)
    step = size[1] if below else -size[1]
    height, width = canvas.shape[:2]
    x1, y1, x2, y2 = place_label(size, anchor, step, (width, height), occupied)
    cv2.rectangle(canvas, (x1, y1), (x2, y2), style.text_background, -1)
    cv2.putText(canvas, text, (x1 + 1, y1 + text_height + 1), font, style.font_scale, layer.colour,
                style.text_thickness, cv2.LINE_AA)
    return (x1, y1, x2, y2)


def _draw_legend(canvas: np.ndarray, layers: list[BoxLayer], style: OverlayStyle) -> None:
    font = cv2.FONT_HERSHEY_SIMPLEX
    y = style.legend_margin
    for layer in layers:
        (text_width, text_height), baseline = cv2.getTextSize(
            layer.name, font, style.font_scale, style.text_thickness
        )
        y += text_height + baseline + 2
        x = style.legend_margin
        cv2.rectangle(
            canvas,
            (x, y - text_height - baseline),
            (x + text_width + 18, y + 2),
            style.text_background,
            -1,
        )
        cv2.rectangle(canvas, (x + 2, y - text_height), (x + 12, y - 2), layer.colour, -1)
        cv2.putText(
            canvas, layer.name, (x + 16, y - 1), font, style.font_scale, layer.colour,
            style.text_thickness, cv2.LINE_AA,
        )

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
    for layer in layers:
        for box in layer.boxes:
            _draw_box(canvas, intrinsics, box, layer, style)
    if style.legend and layers:
        _draw_legend(canvas, layers, style)
    return canvas


def _draw_box(
    canvas: np.ndarray, intrinsics: np.ndarray, box: DrawnBox, layer: BoxLayer, style: OverlayStyle
) -> None:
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
    if box.score is not None and drawn:
        points = np.array(drawn)
        text = f"{box.score:.{style.score_digits}f}"
        _draw_text(canvas, text, points[:, 0].min(), points[:, 1], layer, style)


def _fixed_point(point: np.ndarray) -> tuple[int, int]:
    scale = 1 << SUBPIXEL_BITS
    return (int(round(point[0] * scale)), int(round(point[1] * scale)))


def _draw_text(
    canvas: np.ndarray, text: str, left: float, rows: np.ndarray, layer: BoxLayer, style: OverlayStyle
) -> None:
    """Write ``text`` at the box's left edge, just above its top (or below its bottom when the
    layer says so), kept inside the image."""
    font = cv2.FONT_HERSHEY_SIMPLEX
    colour = layer.colour
    (text_width, text_height), baseline = cv2.getTextSize(
        text, font, style.font_scale, style.text_thickness
    )
    height, width = canvas.shape[:2]
    baseline_row = rows.max() + text_height + 4 if layer.score_below else rows.min() - 3
    x = int(np.clip(left, 0, max(width - text_width - 2, 0)))
    y = int(np.clip(baseline_row, text_height + 2, max(height - baseline - 1, text_height + 2)))
    cv2.rectangle(
        canvas, (x, y - text_height - 2), (x + text_width + 2, y + baseline), style.text_background, -1
    )
    cv2.putText(canvas, text, (x + 1, y), font, style.font_scale, colour, style.text_thickness, cv2.LINE_AA)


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

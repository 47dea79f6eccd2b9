"""Colours of the visual reports: one per box layer, one per instance (stable across pictures)."""

from __future__ import annotations

RGB = tuple[int, int, int]

PSEUDO_LABEL_COLOUR: RGB = (40, 200, 60)
"""Pseudo labels (auto-labeler output): green."""

PREDICTION_COLOUR: RGB = (40, 110, 255)
"""Detector predictions: blue (the paper's figures draw predictions in blue)."""

GROUND_TRUTH_COLOUR: RGB = (235, 40, 40)
"""Ground truth: red (as in the paper's figures)."""

MOVING_GROUND_TRUTH_COLOUR: RGB = (255, 150, 0)
"""Ground truth of cars that move during the sequence: orange (the static-world labeler cannot
fit them, so they explain low confidences)."""

INSTANCE_COLOURS: tuple[RGB, ...] = (
    (230, 25, 75), (60, 180, 75), (255, 225, 25), (0, 130, 200), (245, 130, 48),
    (145, 30, 180), (70, 240, 240), (240, 50, 230), (210, 245, 60), (250, 190, 212),
    (0, 128, 128), (220, 190, 255), (170, 110, 40), (255, 250, 200), (128, 0, 0),
    (170, 255, 195), (128, 128, 0), (255, 215, 180), (0, 0, 128), (255, 255, 255),
)
"""Twenty distinct instance colours (Sasha Trubetskoy's list), RGB 0..255."""


def instance_colour(instance_id: int) -> RGB:
    """The colour of an instance id; the same id gets the same colour in every picture."""
    return INSTANCE_COLOURS[instance_id % len(INSTANCE_COLOURS)]


def to_unit_rgb(colour: RGB) -> tuple[float, float, float]:
    """RGB 0..255 to matplotlib's 0..1."""
    return (colour[0] / 255.0, colour[1] / 255.0, colour[2] / 255.0)

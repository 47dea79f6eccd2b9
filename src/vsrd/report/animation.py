"""An animated picture of a sequence with its boxes (animated WebP: plays in any browser's
``<img>``, no video codec needed)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from PIL import Image


@dataclass(frozen=True)
class AnimationConfig:
    """Settings of the sequence animation.

    Attributes:
        enabled: write the animation at all.
        scale: frame size relative to the image (e.g. 0.5 = half width and height).
        frames_per_second: playback rate.
        max_frames: at most this many frames, spread evenly over the labelled frames.
        quality: WebP quality, 0..100 (lossy).
    """

    enabled: bool = True
    scale: float = 0.5
    frames_per_second: float = 5.0
    max_frames: int = 300
    quality: int = 70


def write_animation(pictures: list[np.ndarray], path: Path, config: AnimationConfig) -> Path:
    """Write (H, W, 3) uint8 RGB pictures, all of one size, as a looping animated WebP.

    Each picture is resized by ``config.scale`` (area filter); the result has
    ``len(pictures)`` frames of ``round(W * scale) x round(H * scale)`` pixels.
    """
    if not pictures:
        raise ValueError("an animation needs at least one picture")
    shapes = {picture.shape for picture in pictures}
    if len(shapes) != 1:
        raise ValueError(f"animation pictures differ in size: {sorted(shapes)}")
    height, width = pictures[0].shape[:2]
    size = (max(int(round(width * config.scale)), 1), max(int(round(height * config.scale)), 1))
    frames = [Image.fromarray(picture).resize(size, Image.Resampling.BOX) for picture in pictures]
    path.parent.mkdir(parents=True, exist_ok=True)
    frames[0].save(
        path,
        format="WEBP",
        save_all=True,
        append_images=frames[1:],
        duration=int(round(1000 / config.frames_per_second)),
        loop=0,
        quality=config.quality,
    )
    return path

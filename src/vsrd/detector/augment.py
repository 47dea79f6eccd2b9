"""Image transforms that keep 3D labels exact: resize, crop (or pad) and horizontal flip.

A transform maps original pixels ``u`` to network-input pixels
``u' = sx (u + 0.5) - 0.5 - x0`` (pixel centres at integers), then optionally mirrors
``u'' = W_out - 1 - u'``. The intrinsics follow, so a 3D point still projects where its pixel
went: ``fx' = sx fx``, ``cx' = sx (cx + 0.5) - 0.5 - x0``; a flip mirrors the scene
(``x -> -x``, ``yaw -> pi - yaw``) and sets ``cx'' = W_out - 1 - cx'``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from vsrd.detector.config import SIZE_MULTIPLE, AugmentConfig


def padded_size(image_size: tuple[int, int], scale: float) -> tuple[int, int]:
    """(W, H) of an image resized by ``scale`` and padded up to a multiple of 32."""
    width, height = image_size
    return (
        int(math.ceil(round(width * scale) / SIZE_MULTIPLE) * SIZE_MULTIPLE),
        int(math.ceil(round(height * scale) / SIZE_MULTIPLE) * SIZE_MULTIPLE),
    )


@dataclass(frozen=True)
class ImageTransform:
    """Resize by ``scale`` (to ``round(W s) x round(H s)``), take the ``out_size`` window at
    ``origin`` (may reach outside: padded with ``fill``), optionally mirror horizontally."""

    image_size: tuple[int, int]
    """Original (W, H), pixels."""
    scale: float
    out_size: tuple[int, int]
    """Output (W, H), pixels."""
    origin: tuple[int, int] = (0, 0)
    """Top-left corner (x0, y0) of the window in the resized image, pixels."""
    flip: bool = False

    @property
    def resized_size(self) -> tuple[int, int]:
        width, height = self.image_size
        return (max(1, round(width * self.scale)), max(1, round(height * self.scale)))

    @property
    def axis_scales(self) -> tuple[float, float]:
        """Exact (sx, sy) after rounding the resized size."""
        (width, height), (new_width, new_height) = self.image_size, self.resized_size
        return new_width / width, new_height / height

    def image(self, image: np.ndarray, fill: tuple[int, int, int]) -> np.ndarray:
        """(H, W, 3) uint8 original -> (H_out, W_out, 3) uint8 network input."""
        resized = cv2.resize(image, self.resized_size, interpolation=cv2.INTER_AREA
                             if self.scale < 1 else cv2.INTER_LINEAR)
        out_width, out_height = self.out_size
        canvas = np.empty((out_height, out_width, 3), dtype=np.uint8)
        canvas[:] = np.asarray(fill, dtype=np.uint8)
        x0, y0 = self.origin
        src_x = slice(max(x0, 0), min(x0 + out_width, resized.shape[1]))
        src_y = slice(max(y0, 0), min(y0 + out_height, resized.shape[0]))
        if src_x.stop > src_x.start and src_y.stop > src_y.start:
            dst_x = slice(src_x.start - x0, src_x.stop - x0)
            dst_y = slice(src_y.start - y0, src_y.stop - y0)
            canvas[dst_y, dst_x] = resized[src_y, src_x]
        return canvas[:, ::-1].copy() if self.flip else canvas

    def intrinsics(self, intrinsics: np.ndarray) -> np.ndarray:
        """(3, 3) intrinsics of the output image."""
        scale_x, scale_y = self.axis_scales
        x0, y0 = self.origin
        result = np.array(intrinsics, dtype=np.float64, copy=True)
        result[0, 0] *= scale_x
        result[0, 1] *= scale_x
        result[1, 1] *= scale_y
        result[0, 2] = scale_x * (intrinsics[0, 2] + 0.5) - 0.5 - x0
        result[1, 2] = scale_y * (intrinsics[1, 2] + 0.5) - 0.5 - y0
        if self.flip:
            result[0, 1] = -result[0, 1]
            result[0, 2] = self.out_size[0] - 1 - result[0, 2]
        return result

    def boxes2d(self, boxes: np.ndarray) -> np.ndarray:
        """(N, 4) original (x1, y1, x2, y2) -> output pixels, clipped to the output image."""
        scale_x, scale_y = self.axis_scales
        x0, y0 = self.origin
        boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 4)
        x = scale_x * (boxes[:, [0, 2]] + 0.5) - 0.5 - x0
        y = scale_y * (boxes[:, [1, 3]] + 0.5) - 0.5 - y0
        out_width, out_height = self.out_size
        if self.flip:
            x = out_width - 1 - x[:, ::-1]
        x = np.clip(x, 0, out_width - 1)
        y = np.clip(y, 0, out_height - 1)
        return np.stack([x[:, 0], y[:, 0], x[:, 1], y[:, 1]], axis=-1)

    def boxes2d_to_original(self, boxes: np.ndarray) -> np.ndarray:
        """Inverse of :meth:`boxes2d` (without the clipping), clipped to the original image."""
        scale_x, scale_y = self.axis_scales
        x0, y0 = self.origin
        boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 4)
        x = boxes[:, [0, 2]]
        if self.flip:
            x = self.out_size[0] - 1 - x[:, ::-1]
        x = (x + 0.5 + x0) / scale_x - 0.5
        y = (boxes[:, [1, 3]] + 0.5 + y0) / scale_y - 0.5
        width, height = self.image_size
        x = np.clip(x, 0, width - 1)
        y = np.clip(y, 0, height - 1)
        return np.stack([x[:, 0], y[:, 0], x[:, 1], y[:, 1]], axis=-1)

    def boxes3d(
        self, centre: np.ndarray, yaw: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Camera-frame boxes in the output camera: unchanged, or mirrored by a flip."""
        centre = np.array(centre, dtype=np.float64, copy=True).reshape(-1, 3)
        yaw = np.array(yaw, dtype=np.float64, copy=True).reshape(-1)
        if self.flip:
            centre[:, 0] = -centre[:, 0]
            yaw = np.arctan2(np.sin(np.pi - yaw), np.cos(np.pi - yaw))
        return centre, yaw


def inference_transform(image_size: tuple[int, int], scale: float) -> ImageTransform:
    """Resize by ``scale`` and pad right and bottom to a multiple of 32."""
    return ImageTransform(image_size, scale, padded_size(image_size, scale))


def random_transform(
    rng: np.random.Generator,
    image_size: tuple[int, int],
    scale: float,
    out_size: tuple[int, int],
    config: AugmentConfig,
) -> ImageTransform:
    """A random scale, window and flip around the inference transform (which it equals at zero
    jitter: the window's top-left at the image's, scaled about the image centre)."""
    factor = scale * rng.uniform(1 - config.scale_jitter, 1 + config.scale_jitter)
    width, height = image_size
    out_width, out_height = out_size
    centre_x = (round(width * factor) - round(width * scale)) / 2
    centre_y = (round(height * factor) - round(height * scale)) / 2
    shift_x = rng.uniform(-config.shift_jitter, config.shift_jitter) * out_width
    shift_y = rng.uniform(-config.shift_jitter, config.shift_jitter) * out_height
    origin = (int(round(centre_x + shift_x)), int(round(centre_y + shift_y)))
    flip = bool(rng.uniform() < config.flip_probability)
    return ImageTransform(image_size, factor, out_size, origin, flip)

"""Noise the synthetic generator puts on what a sequence records: poses and car masks.

Renders stay exact (from the true poses); only the recorded poses and the instance maps get
noise. Each option is off by default; same seed, same noise.
"""

from __future__ import annotations

import math

import cv2
import numpy as np
from jaxtyping import Float, Int
from scipy.spatial.transform import Rotation

from vsrd.conventions import INSTANCE_ID_FACTOR, KITTI360_CAR_SEMANTIC_ID
from vsrd.data.synthetic_config import SynthConfig
from vsrd.data.synthetic_road import rigid


def perturbed_poses(
    poses: Float[np.ndarray, "F 4 4"], translation_std: float, rotation_std_deg: float, rng: np.random.Generator
) -> Float[np.ndarray, "F 4 4"]:
    """(F, 4, 4) poses ``pose @ delta`` with a random small rigid ``delta`` in the camera frame."""
    noisy = poses.copy()
    for index in range(len(poses)):
        rotation = Rotation.from_rotvec(rng.normal(0.0, math.radians(rotation_std_deg), size=3)).as_matrix()
        delta = rigid(rotation, rng.normal(0.0, translation_std, size=3))
        noisy[index] = poses[index] @ delta
    return noisy



def noisy_instance_map(
    values: Int[np.ndarray, "H W"], distance: Float[np.ndarray, "H W"], config: SynthConfig, rng: np.random.Generator
) -> Int[np.ndarray, "H W"]:
    """Apply the mask-noise knobs to the car instances of an instance map.

    Cars are redrawn far to near, each eroded or dilated, blurred, or dropped; pixels a car loses
    become 0 (unlabelled). Other classes are untouched. ``values``: (H, W) int64; ``distance``:
    (H, W) metres, used for the drawing order.
    """
    car_low = KITTI360_CAR_SEMANTIC_ID * INSTANCE_ID_FACTOR
    is_car = (values > car_low) & (values < car_low + INSTANCE_ID_FACTOR)
    car_values = np.unique(values[is_car])
    noisy = np.where(is_car, 0, values)
    order = sorted(car_values, key=lambda value: -float(np.mean(distance[values == value])))
    for value in order:
        mask = (values == value).astype(np.uint8)
        if config.mask_morphology_px > 0:
            radius = int(rng.integers(-config.mask_morphology_px, config.mask_morphology_px + 1))
            if radius:
                kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * abs(radius) + 1, 2 * abs(radius) + 1))
                mask = cv2.dilate(mask, kernel) if radius > 0 else cv2.erode(mask, kernel)
        if config.mask_blur_px > 0:
            blurred = cv2.GaussianBlur(mask.astype(np.float32), (0, 0), config.mask_blur_px)
            mask = (blurred >= 0.5).astype(np.uint8)
        dropped = rng.uniform() < config.mask_drop_probability
        if dropped or int(mask.sum()) < max(config.mask_min_area_px, 1):
            continue
        noisy[mask.astype(bool)] = value
    return noisy


def _has_mask_noise(config: SynthConfig) -> bool:
    return (config.mask_morphology_px > 0 or config.mask_blur_px > 0 or config.mask_min_area_px > 0
            or config.mask_drop_probability > 0)



"""Noise the synthetic generator puts on what a sequence records: poses and car masks.

Renders stay exact (from the true poses); only the recorded poses and the instance maps get
noise. Each option is off by default; same seed, same noise.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
from jaxtyping import Float, Int
from scipy.spatial.transform import Rotation

from vsrd.conventions import INSTANCE_ID_FACTOR, KITTI360_CAR_SEMANTIC_ID
from vsrd.data.synthetic_config import SynthConfig
from vsrd.data.synthetic_road import rigid
from vsrd.data.synthetic_segmenter import (
    adjacent,
    jittered_boundary,
    low_resolution_head,
    miss_probability,
    paint_false_positives,
    split_mask,
)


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



def drifting_poses(
    poses: Float[np.ndarray, "F 4 4"], translation_step: float, rotation_step_deg: float, rng: np.random.Generator
) -> Float[np.ndarray, "F 4 4"]:
    """(F, 4, 4) poses ``pose @ drift_f`` with a random-walk drift in the camera frame, as
    odometry accumulates error: ``drift_0`` = identity and each frame adds a step with standard
    deviation ``translation_step`` (m, per axis) and ``rotation_step_deg`` (degrees, per
    rotation-vector axis), so the error's spread grows as the square root of the frame index."""
    drift = np.eye(4)
    drifted = poses.copy()
    for index in range(len(poses)):
        if index > 0:
            rotation = Rotation.from_rotvec(rng.normal(0.0, math.radians(rotation_step_deg), size=3)).as_matrix()
            drift = drift @ rigid(rotation, rng.normal(0.0, translation_step, size=3))
        drifted[index] = poses[index] @ drift
    return drifted


@dataclass(frozen=True)
class TrackNoise:
    """Sequence-level noise of one frame: written id per true car value (id switches) and the
    spare values this frame may give to splits and false positives."""

    written_ids: dict[int, int]
    spare_ids: list[int]


def noisy_instance_map(
    values: Int[np.ndarray, "H W"], distance: Float[np.ndarray, "H W"], config: SynthConfig, rng: np.random.Generator,
    segmenter_rng: np.random.Generator | None = None, track: TrackNoise | None = None,
) -> Int[np.ndarray, "H W"]:
    """Apply the mask-noise options to the car instances of an instance map.

    Neighbouring cars may first merge (the farther one's pixels take the nearer one's id). Cars
    are then redrawn far to near, each through the low-resolution head, boundary jitter,
    erosion or dilation, blur, and dropped at random, as missed (likelier when small) or under
    the minimum area; pixels a car loses become 0 (unlabelled). Then splits, id switches and
    false-positive blobs. Other classes are untouched. ``values``: (H, W) int64; ``distance``:
    (H, W) metres, used for the drawing order. ``rng`` drives the original options (morphology,
    drop), ``segmenter_rng`` the segmenter-like ones, so each leaves the other's draws alone.
    """
    segmenter_rng = segmenter_rng if segmenter_rng is not None else np.random.default_rng(0)
    car_low = KITTI360_CAR_SEMANTIC_ID * INSTANCE_ID_FACTOR
    is_car = (values > car_low) & (values < car_low + INSTANCE_ID_FACTOR)
    car_values = np.unique(values[is_car])
    noisy = np.where(is_car, 0, values)
    order = sorted(car_values, key=lambda value: -float(np.mean(distance[values == value])))
    masks = {value: values == value for value in order}
    if config.mask_merge_probability > 0:
        masks = _merged_neighbours(masks, order, config.mask_merge_probability, segmenter_rng)
    for value in order:
        if value not in masks:
            continue
        mask = masks[value]
        mask = low_resolution_head(mask, config.mask_head_resolution)
        mask = jittered_boundary(mask, config.mask_jitter_px, config.mask_jitter_scale_px, segmenter_rng)
        mask = mask.astype(np.uint8)
        if config.mask_morphology_px > 0:
            radius = int(rng.integers(-config.mask_morphology_px, config.mask_morphology_px + 1))
            if radius:
                kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * abs(radius) + 1, 2 * abs(radius) + 1))
                mask = cv2.dilate(mask, kernel) if radius > 0 else cv2.erode(mask, kernel)
        if config.mask_blur_px > 0:
            blurred = cv2.GaussianBlur(mask.astype(np.float32), (0, 0), config.mask_blur_px)
            mask = (blurred >= 0.5).astype(np.uint8)
        dropped = rng.uniform() < config.mask_drop_probability
        area = int(mask.sum())
        if config.mask_miss_area_px > 0:
            dropped |= segmenter_rng.uniform() < miss_probability(area, config.mask_miss_area_px)
        if dropped or area < max(config.mask_min_area_px, 1):
            continue
        noisy[mask.astype(bool)] = value
    spare = list(track.spare_ids) if track is not None else []
    if config.mask_split_probability > 0:
        for value in order:
            mask = noisy == value
            if mask.sum() >= 2 and spare and segmenter_rng.uniform() < config.mask_split_probability:
                _, right = split_mask(mask, segmenter_rng)
                noisy[right] = spare.pop(0)
    if track is not None and track.written_ids:
        switched = noisy.copy()
        for value, written in track.written_ids.items():
            if written != value:
                switched[noisy == value] = written
        noisy = switched
    if config.mask_false_positives > 0:
        count = int(segmenter_rng.poisson(config.mask_false_positives))
        noisy = paint_false_positives(noisy, count, config.mask_false_positive_area_px, spare, segmenter_rng)
    return noisy


def _merged_neighbours(masks: dict, order: list, probability: float, rng: np.random.Generator) -> dict:
    """Masks after merging: each touching pair (far to near) merges with ``probability``; the
    farther car's pixels join the nearer car's mask."""
    merged = dict(masks)
    for far_index, far in enumerate(order):
        for near in order[far_index + 1:]:
            if far in merged and near in merged and adjacent(merged[far], merged[near]):
                if rng.uniform() < probability:
                    merged[near] = merged[near] | merged.pop(far)
                    break
    return merged


def has_mask_noise(config: SynthConfig) -> bool:
    """Whether any mask-noise option is on (else the instance maps are written as rendered)."""
    return (config.mask_morphology_px > 0 or config.mask_blur_px > 0 or config.mask_min_area_px > 0
            or config.mask_drop_probability > 0 or has_segmenter_noise(config))


def has_segmenter_noise(config: SynthConfig) -> bool:
    return (config.mask_head_resolution > 0 or config.mask_jitter_px > 0 or config.mask_miss_area_px > 0
            or config.mask_id_switch_probability > 0 or config.mask_split_probability > 0
            or config.mask_false_positives > 0 or config.mask_merge_probability > 0)

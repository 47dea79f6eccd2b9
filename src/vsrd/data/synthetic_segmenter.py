"""Segmenter-like mask noise: what an off-the-shelf instance segmenter and tracker get wrong.

Pure functions on (H, W) masks and instance maps (pixels), each one option of
:class:`vsrd.data.synthetic_config.SynthConfig`, each off at its default and measurable (see
tests/test_synthetic_noise.py): a low-resolution mask head, smooth boundary jitter, missed masks
that get likelier as they shrink, id switches and splits along a track, false-positive blobs and
merged neighbours. Random draws come from the caller's generator (one stream per frame, or per
sequence for the track schedule), so the output is the same for the same seed.
"""

from __future__ import annotations

import math

import cv2
import numpy as np
from jaxtyping import Bool, Int

from vsrd.conventions import INSTANCE_ID_FACTOR, KITTI360_CAR_SEMANTIC_ID

CAR_VALUE_LOW = KITTI360_CAR_SEMANTIC_ID * INSTANCE_ID_FACTOR
"""Car instance-map values are CAR_VALUE_LOW + instanceId, instanceId in 1..999."""


def low_resolution_head(mask: Bool[np.ndarray, "H W"], resolution: int) -> Bool[np.ndarray, "H W"]:
    """The mask as a ``resolution`` x ``resolution`` mask head would give it: its tight box
    resampled to the grid (area average) and back (bilinear), thresholded at 0.5. Details finer
    than box / resolution pixels (wheel gaps, antennas) vanish and boundaries round off."""
    rows, cols = np.flatnonzero(mask.any(axis=1)), np.flatnonzero(mask.any(axis=0))
    if resolution <= 0 or rows.size == 0:
        return mask
    top, bottom, left, right = rows[0], rows[-1] + 1, cols[0], cols[-1] + 1
    crop = mask[top:bottom, left:right].astype(np.float32)
    coarse = cv2.resize(crop, (resolution, resolution), interpolation=cv2.INTER_AREA)
    fine = cv2.resize(coarse, (right - left, bottom - top), interpolation=cv2.INTER_LINEAR)
    result = np.zeros_like(mask)
    result[top:bottom, left:right] = fine >= 0.5
    return result


def jittered_boundary(
    mask: Bool[np.ndarray, "H W"], amplitude_px: float, scale_px: float, rng: np.random.Generator
) -> Bool[np.ndarray, "H W"]:
    """The mask with its boundary moved in or out by a smooth random field: white noise blurred
    with a Gaussian of sigma ``scale_px`` and scaled to standard deviation ``amplitude_px`` is
    added to the mask's signed distance (positive inside). Boundary points move by about
    ``amplitude_px`` (RMS), neighbours within ``scale_px`` alike."""
    if amplitude_px <= 0 or not mask.any():
        return mask
    margin = int(math.ceil(4 * amplitude_px)) + 2
    rows, cols = np.flatnonzero(mask.any(axis=1)), np.flatnonzero(mask.any(axis=0))
    top, left = max(rows[0] - margin, 0), max(cols[0] - margin, 0)
    bottom, right = min(rows[-1] + 1 + margin, mask.shape[0]), min(cols[-1] + 1 + margin, mask.shape[1])
    crop = mask[top:bottom, left:right].astype(np.uint8)
    inside = cv2.distanceTransform(crop, cv2.DIST_L2, 5)
    outside = cv2.distanceTransform(1 - crop, cv2.DIST_L2, 5)
    signed = np.where(crop > 0, inside - 0.5, 0.5 - outside)
    noise = cv2.GaussianBlur(rng.standard_normal(crop.shape).astype(np.float32), (0, 0), scale_px)
    noise *= amplitude_px / max(float(noise.std()), 1e-6)
    result = np.zeros_like(mask)
    result[top:bottom, left:right] = signed + noise > 0
    return result


def miss_probability(area_px: float, miss_area_px: float) -> float:
    """Probability that a mask of ``area_px`` pixels is missed: ``exp(-area / miss_area_px)``
    (1 for an empty mask, 0.37 at ``miss_area_px``, 0.05 at three times it); 0 when off."""
    return 0.0 if miss_area_px <= 0 else math.exp(-area_px / miss_area_px)


def split_mask(mask: Bool[np.ndarray, "H W"], rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """The mask cut in two at a random column in the middle 60 % of its box: (left, right)."""
    cols = np.flatnonzero(mask.any(axis=0))
    cut = int(round(cols[0] + rng.uniform(0.2, 0.8) * (cols[-1] - cols[0] + 1)))
    left = mask.copy()
    left[:, cut:] = False
    return left, mask & ~left


def adjacent(first: Bool[np.ndarray, "H W"], second: Bool[np.ndarray, "H W"], gap_px: int = 2) -> bool:
    """Whether two masks touch or come within ``gap_px`` pixels of each other."""
    kernel = np.ones((2 * gap_px + 1, 2 * gap_px + 1), dtype=np.uint8)
    return bool((cv2.dilate(first.astype(np.uint8), kernel).astype(bool) & second).any())


def false_positive_blob(
    image_size: tuple[int, int], area_px: float, rng: np.random.Generator
) -> Bool[np.ndarray, "H W"]:
    """A smooth blob of about ``area_px`` pixels (a jittered ellipse, aspect 1 to 2.5) at a random
    place of a (width, height) image."""
    width, height = image_size
    aspect = rng.uniform(1.0, 2.5)
    semi_minor = math.sqrt(area_px / (math.pi * aspect))
    centre = (int(rng.integers(0, width)), int(rng.integers(height // 3, height)))
    blob = np.zeros((height, width), dtype=np.uint8)
    axes = (max(int(round(semi_minor * aspect)), 1), max(int(round(semi_minor)), 1))
    cv2.ellipse(blob, centre, axes, 0.0, 0.0, 360.0, 1, thickness=-1)
    return jittered_boundary(blob.astype(bool), 0.15 * semi_minor, max(semi_minor / 2, 1.0), rng)


def track_id_schedule(
    car_values: list[int], frames: int, switch_probability: float, first_free_id: int, rng: np.random.Generator
) -> tuple[dict[int, dict[int, int]], int]:
    """Id switches along each track: per car and frame, with ``switch_probability`` the car's id
    changes to a new one from that frame on. Returns ({frame: {true value: written value}}, the
    next free instanceId)."""
    schedule: dict[int, dict[int, int]] = {frame: {} for frame in range(frames)}
    next_id = first_free_id
    for value in car_values:
        current = value
        for frame in range(frames):
            if frame > 0 and rng.uniform() < switch_probability and next_id < INSTANCE_ID_FACTOR:
                current, next_id = CAR_VALUE_LOW + next_id, next_id + 1
            schedule[frame][value] = current
    return schedule, next_id


def one_frame_ids(frame: int, first_free_id: int, per_frame: int = 16) -> list[int]:
    """Instance-map values reserved for a frame's splits and false positives (``per_frame`` of
    them, unique over frames while instanceIds last, then reused cyclically)."""
    span = max(INSTANCE_ID_FACTOR - first_free_id, 1)
    return [CAR_VALUE_LOW + first_free_id + (frame * per_frame + k) % span for k in range(per_frame)]


def paint_false_positives(
    values: Int[np.ndarray, "H W"], count: int, area_range: tuple[float, float], ids: list[int], rng: np.random.Generator
) -> Int[np.ndarray, "H W"]:
    """``count`` false-positive car blobs painted over non-car pixels only (cars stay whole)."""
    is_car = (values > CAR_VALUE_LOW) & (values < CAR_VALUE_LOW + INSTANCE_ID_FACTOR)
    result = values.copy()
    for index in range(min(count, len(ids))):
        area = math.exp(rng.uniform(math.log(area_range[0]), math.log(area_range[1])))
        blob = false_positive_blob((values.shape[1], values.shape[0]), area, rng) & ~is_car
        result[blob] = ids[index]
    return result

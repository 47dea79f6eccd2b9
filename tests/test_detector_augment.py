"""Augmentation keeps 3D labels exact: a 3D point still projects to where its pixel moved."""

import numpy as np
import pytest
import torch

from vsrd.detector.augment import ImageTransform, inference_transform, padded_size, random_transform
from vsrd.detector.config import AugmentConfig
from vsrd.geometry import box_corners, project_points

INTRINSICS = np.array([[552.5, 0.0, 682.0], [0.0, 552.5, 238.8], [0.0, 0.0, 1.0]])
IMAGE_SIZE = (1408, 376)
CENTRES = np.array([[2.0, 0.8, 12.0], [-5.0, 0.9, 25.0]])
SIZES = np.array([[4.0, 1.6, 1.8], [4.5, 1.5, 1.9]])
YAWS = np.array([0.3, -2.0])


def project(intrinsics: np.ndarray, centres: np.ndarray, yaws: np.ndarray) -> np.ndarray:
    corners = box_corners(torch.from_numpy(centres), torch.from_numpy(SIZES), torch.from_numpy(yaws))
    camera = torch.from_numpy(intrinsics).expand(len(centres), 3, 3)
    return project_points(corners, camera).numpy()


def tight_boxes(pixels: np.ndarray) -> np.ndarray:
    return np.concatenate([pixels.min(axis=1), pixels.max(axis=1)], axis=-1)


@pytest.mark.parametrize(
    "transform",
    [
        ImageTransform(IMAGE_SIZE, 0.5, (704, 192)),
        ImageTransform(IMAGE_SIZE, 0.61, (704, 192), origin=(60, 20)),
        ImageTransform(IMAGE_SIZE, 0.45, (704, 192), origin=(-30, -5), flip=True),
        ImageTransform(IMAGE_SIZE, 1.0, (1408, 384), flip=True),
    ],
)
def test_boxes_project_where_their_pixels_went(transform):
    before = tight_boxes(project(INTRINSICS, CENTRES, YAWS))
    centres, yaws = transform.boxes3d(CENTRES, YAWS)
    after = tight_boxes(project(transform.intrinsics(INTRINSICS), centres, yaws))
    width, height = transform.out_size
    expected = transform.boxes2d(before)
    clipped = np.stack([
        np.clip(after[:, 0], 0, width - 1), np.clip(after[:, 1], 0, height - 1),
        np.clip(after[:, 2], 0, width - 1), np.clip(after[:, 3], 0, height - 1)], axis=-1)
    assert np.allclose(clipped, expected, atol=1e-6)


def test_flip_mirrors_the_image_and_the_heading():
    transform = ImageTransform((8, 4), 1.0, (8, 4), flip=True)
    image = np.zeros((4, 8, 3), dtype=np.uint8)
    image[1, 1] = 255
    flipped = transform.image(image, (0, 0, 0))
    assert flipped[1, 6, 0] == 255 and flipped[1, 1, 0] == 0
    centre, yaw = transform.boxes3d(np.array([[1.0, 0.5, 10.0]]), np.array([0.0]))
    assert centre[0, 0] == -1.0
    assert abs(abs(yaw[0]) - np.pi) < 1e-12  # facing right becomes facing left


def test_a_pixel_moves_like_the_intrinsics_say():
    transform = ImageTransform((100, 40), 0.5, (64, 32), origin=(3, 2), flip=True)
    image = np.zeros((40, 100, 3), dtype=np.uint8)
    image[20:24, 60:64] = 200  # a 4x4 block centred at pixel (61.5, 21.5)
    out = transform.image(image, (0, 0, 0))
    rows, cols = np.nonzero(out[..., 0] > 100)
    moved = transform.boxes2d(np.array([[61.5, 21.5, 61.5, 21.5]]))[0]
    assert cols.mean() == pytest.approx(moved[0], abs=0.01)
    assert rows.mean() == pytest.approx(moved[1], abs=0.01)


def test_inference_transform_pads_to_a_multiple_of_32_and_inverts_2d_boxes():
    transform = inference_transform(IMAGE_SIZE, 0.5)
    assert padded_size(IMAGE_SIZE, 0.5) == (704, 192) == transform.out_size
    image = transform.image(np.full((376, 1408, 3), 7, dtype=np.uint8), (1, 2, 3))
    assert image.shape == (192, 704, 3)
    assert tuple(image[-1, 0]) == (1, 2, 3) and tuple(image[0, 0]) == (7, 7, 7)
    boxes = np.array([[100.0, 50.0, 400.0, 200.0]])
    assert np.allclose(transform.boxes2d_to_original(transform.boxes2d(boxes)), boxes)
    flipped = ImageTransform(IMAGE_SIZE, 0.7, (992, 288), origin=(5, 3), flip=True)
    assert np.allclose(flipped.boxes2d_to_original(flipped.boxes2d(boxes)), boxes)


def test_random_transform_is_reproducible_and_equals_inference_without_jitter():
    config = AugmentConfig()
    first = random_transform(np.random.default_rng(3), IMAGE_SIZE, 0.5, (704, 192), config)
    second = random_transform(np.random.default_rng(3), IMAGE_SIZE, 0.5, (704, 192), config)
    assert first == second
    still = random_transform(np.random.default_rng(3), IMAGE_SIZE, 0.5, (704, 192),
                             AugmentConfig(scale_jitter=0, shift_jitter=0, flip_probability=0))
    assert np.allclose(still.intrinsics(INTRINSICS), inference_transform(IMAGE_SIZE, 0.5).intrinsics(INTRINSICS))

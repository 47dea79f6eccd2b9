"""Ray sampling: polygon signed distances, soft masks, the sampling distribution, ray geometry."""

from __future__ import annotations

import math

import numpy as np
import torch

from vsrd.autolabel.rays import (
    RaySampler,
    pixel_directions,
    rays_in_frame,
    signed_distance,
    soft_mask,
    stack_instance_sdfs,
    visibility,
)


def _square_mask(size=32, low=10, high=20):
    mask = np.zeros((size, size), bool)
    mask[low:high, low:high] = True
    return mask


def test_signed_distance_matches_exact_distance_to_square():
    mask = _square_mask()
    sdf = signed_distance(mask)
    # The contour of pixels 10..19 runs along 9.5 and 19.5.
    assert sdf[15, 15] == -4.5 + 0.0  # 5 pixels to the first outside pixel, minus half a pixel
    assert sdf[15, 25] == 5.5  # 6 pixels from column 19, minus half
    assert abs(sdf[25, 25] - (math.hypot(6, 6) - 0.5)) < 1e-4  # diagonal, exact L2
    assert (sdf < 0).sum() == mask.sum() and ((sdf < 0) == mask).all()


def test_signed_distance_of_empty_and_full_masks():
    assert (signed_distance(np.zeros((4, 4), bool)) > 100).all()
    assert (signed_distance(np.ones((4, 4), bool)) < -100).all()


def test_soft_mask_is_half_on_contour():
    values = soft_mask(torch.tensor([0.0, -10.0, 10.0]), temperature=10.0)
    assert torch.allclose(values, torch.tensor([0.5, 1 / (1 + math.exp(-1)), 1 / (1 + math.exp(1))]))


def test_sampler_distribution_is_normalised_union_over_views():
    masks = [{1: _square_mask(), 2: _square_mask(low=12, high=28)}, {2: _square_mask(low=0, high=5)}]
    sdfs = stack_instance_sdfs(masks, (1, 2), image_size=(32, 32))
    assert sdfs.shape == (2, 2, 32, 32)
    sampler = RaySampler(sdfs, temperature=2.0)
    probabilities = sampler.probabilities()
    assert abs(float(probabilities.sum()) - 1) < 1e-5
    union = torch.maximum(soft_mask(sdfs[:, 0], 2.0), soft_mask(sdfs[:, 1], 2.0))
    assert torch.allclose(probabilities, union / union.sum(), atol=1e-6)
    assert visibility(masks, (1, 2)).tolist() == [[True, True], [False, True]]


def test_sampled_rays_follow_masks_and_carry_targets():
    masks = [{5: _square_mask()}, {5: _square_mask(low=2, high=8)}]
    sdfs = stack_instance_sdfs(masks, (5,), image_size=(32, 32))
    generator = torch.Generator().manual_seed(0)
    sampler = RaySampler(sdfs, temperature=0.5)
    batch = sampler.sample(4000, generator)
    assert batch.views.shape == (4000,) and batch.pixels.shape == (4000, 2)
    assert batch.targets.shape == (4000, 1)
    inside = torch.tensor(np.stack([m[5] for m in masks]))[
        batch.views, batch.pixels[:, 1].long(), batch.pixels[:, 0].long()
    ]
    # The empirical frequencies follow the distribution: inside share and view-0 share.
    probabilities = sampler.probabilities()
    inside_mass = float(probabilities[torch.tensor(np.stack([m[5] for m in masks]))].sum())
    assert inside_mass > 0.75  # tau = 0.5 px: most mass lies inside
    assert abs(float(inside.float().mean()) - inside_mass) < 0.03
    share_view0 = (batch.views == 0).float().mean()
    assert abs(float(share_view0) - float(probabilities[0].sum())) < 0.03
    assert float(probabilities[0].sum()) > 0.65  # 100 px against 36 px (plus their rims)
    expected = soft_mask(sdfs[batch.views, 0, batch.pixels[:, 1].long(), batch.pixels[:, 0].long()], 0.5)
    assert torch.allclose(batch.targets[:, 0], expected)
    hard = RaySampler(sdfs, temperature=0.5, hard_targets=True).sample(100, generator)
    assert set(hard.targets.unique().tolist()) <= {0.0, 1.0}


def test_pixel_directions_invert_projection():
    intrinsics = torch.tensor([[100.0, 0, 50], [0, 120.0, 40], [0, 0, 1]], dtype=torch.float64)
    pixels = torch.tensor([[50.0, 40.0], [150.0, 40.0], [0.0, 100.0]], dtype=torch.float64)
    directions = pixel_directions(pixels, intrinsics)
    assert torch.allclose(directions.norm(dim=-1), torch.ones(3, dtype=torch.float64))
    assert torch.allclose(directions[0], torch.tensor([0.0, 0, 1], dtype=torch.float64))
    reprojected = directions @ intrinsics.T
    assert torch.allclose(reprojected[:, :2] / reprojected[:, 2:], pixels)


def test_rays_in_frame_apply_each_views_transform():
    intrinsics = torch.tensor([[100.0, 0, 50], [0, 100.0, 50], [0, 0, 1]])
    shift = torch.eye(4).repeat(2, 1, 1)
    shift[1, :3, 3] = torch.tensor([1.0, 2.0, 3.0])
    quarter = torch.tensor([[0.0, 0, 1], [0, 1, 0], [-1, 0, 0]])  # R_y(pi/2)
    shift[1, :3, :3] = quarter
    origins, directions = rays_in_frame(shift, intrinsics, torch.tensor([0, 1]),
                                        torch.tensor([[50.0, 50.0], [50.0, 50.0]]))
    assert torch.allclose(origins, torch.tensor([[0.0, 0, 0], [1, 2, 3]]))
    assert torch.allclose(directions, torch.tensor([[0.0, 0, 1], [1, 0, 0]]), atol=1e-6)


def _dense_signed_distance(mask):
    """The full-image form (both transforms over the whole image), the reference."""
    import cv2

    inside = mask.astype(np.uint8)
    to_outside = cv2.distanceTransform(inside, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    to_inside = cv2.distanceTransform(1 - inside, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    return np.where(mask, 0.5 - to_outside, to_inside - 0.5).astype(np.float32)


def test_signed_distance_equals_the_full_image_transforms():
    import cv2

    rng = np.random.default_rng(0)
    height, width = 60, 150
    cases = []
    for _ in range(30):  # ellipses and unions, many cut by the image border
        mask = np.zeros((height, width), np.uint8)
        centre = (int(rng.integers(-10, width + 10)), int(rng.integers(-10, height + 10)))
        axes = (int(rng.integers(1, 60)), int(rng.integers(1, 30)))
        cv2.ellipse(mask, centre, axes, float(rng.uniform(0, 180)), 0, 360, 1, -1)
        cv2.rectangle(mask, centre, (centre[0] + 12, centre[1] - 7), 1, -1)
        cases.append(mask.astype(bool))
    cases.append(np.pad(np.ones((height - 2, width - 2), bool), 1))  # ring of one pixel outside
    cases.append(np.eye(height, width, dtype=bool))  # a thin diagonal line
    for mask in cases:
        if not mask.any() or mask.all():
            continue
        fast, dense = signed_distance(mask), _dense_signed_distance(mask)
        np.testing.assert_allclose(fast, dense, rtol=0, atol=1e-4)
        assert ((fast < 0) == mask).all()
        # what the sampler stores (float16) is identical
        assert (fast.astype(np.float16) == dense.astype(np.float16)).mean() > 0.9999

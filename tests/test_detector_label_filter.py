"""The label filter: which cars become targets, which become ignore regions, and what the
heatmap loss does with them."""

import numpy as np
import torch

from vsrd.detector.config import LossConfig, ModelConfig, TargetConfig
from vsrd.detector.label_filter import ignore_map, select_targets, unlabelled_mask_boxes, visible_fraction
from vsrd.detector.loss import focal_heatmap_loss
from vsrd.detector.targets import encode_targets
from vsrd.geometry import box_corners, projected_box_2d

MODEL = ModelConfig.tiny()
INTRINSICS = torch.tensor([[120.0, 0.0, 95.5], [0.0, 118.0, 30.0], [0.0, 0.0, 1.0]])
INPUT_SIZE = (192, 64)


def cars() -> tuple[torch.Tensor, ...]:
    """Four cars: a clear one, one whose centre projects right of the image (cut by the border,
    1.8 m away), a far one a few pixels tall, and one hidden but for a sliver."""
    centre = torch.tensor([[1.0, 0.7, 9.0], [3.5, 0.7, 1.8], [-2.0, 0.7, 70.0], [-3.0, 0.8, 14.0]])
    size = torch.tensor([[4.2, 1.6, 1.8], [4.2, 1.6, 1.8], [4.2, 1.6, 1.8], [3.6, 1.55, 1.7]])
    yaw = torch.tensor([0.4, 0.0, 1.0, -2.5])
    box2d, _ = projected_box_2d(box_corners(centre, size, yaw), INTRINSICS.expand(4, 3, 3), INPUT_SIZE)
    box2d[3, 2] = box2d[3, 0] + 3.0  # only a 3-px wide sliver of the last car is visible
    return centre, size, yaw, box2d


def test_default_filter_keeps_the_clear_car_and_ignores_the_rest():
    centre, size, yaw, box2d = cars()
    target, ignored = select_targets(centre, size, yaw, box2d, INTRINSICS, INPUT_SIZE, TargetConfig())
    assert target.tolist() == [True, False, False, False]  # the 1.8 m car is nearer than 2 m
    assert ignored.tolist() == [False, True, True, True]


def test_truncated_cars_stay_targets_unless_their_centre_must_be_in_the_image():
    centre, size, yaw, box2d = cars()
    kept, _ = select_targets(centre, size, yaw, box2d, INTRINSICS, INPUT_SIZE, TargetConfig(near=1.0))
    assert kept.tolist() == [True, True, False, False]
    strict = TargetConfig(near=1.0, centre_in_image=True)
    target, ignored = select_targets(centre, size, yaw, box2d, INTRINSICS, INPUT_SIZE, strict)
    assert target.tolist() == [True, False, False, False]
    assert ignored.tolist() == [False, True, True, True]


def test_visible_fraction_is_one_for_a_full_box_and_small_for_a_sliver():
    centre, size, yaw, box2d = cars()
    fraction = visible_fraction(centre, size, yaw, box2d, INTRINSICS, INPUT_SIZE)
    assert abs(float(fraction[0]) - 1.0) < 1e-4
    assert float(fraction[3]) < 0.25


def test_unfiltered_rule_keeps_every_car_and_ignores_nothing():
    centre, size, yaw, box2d = cars()
    box2d[3, 2] = box2d[3, 0] + 3.0
    target, ignored = select_targets(
        centre, size, yaw, box2d, INTRINSICS, INPUT_SIZE, TargetConfig.unfiltered()
    )
    assert target.tolist() == [True, True, True, True]
    assert not ignored.any()


def test_ignore_regions_cover_the_boxes_of_ignored_cars_but_never_a_target_peak():
    centre, size, yaw, box2d = cars()
    targets = encode_targets(centre, size, yaw, box2d, torch.ones(4), INTRINSICS, INPUT_SIZE, MODEL,
                             TargetConfig())
    assert int(targets["mask"].sum()) == 1
    ignore, heatmap = targets["ignore"][0], targets["heatmap"][0]
    sliver = ignore_map(box2d[3:4], ignore.shape)
    assert sliver.sum() > 0
    overlap = (sliver > 0) & (heatmap < 0.5)
    assert bool((ignore[overlap] == 1).all())
    assert float(ignore[heatmap == 1].sum()) == 0.0


def test_heatmap_loss_adds_nothing_for_confident_predictions_inside_ignore_regions():
    heatmap = torch.zeros(1, 1, 8, 8)
    heatmap[0, 0, 2, 2] = 1.0
    logits = torch.full((1, 1, 8, 8), -8.0)
    logits[0, 0, 2, 2] = 8.0
    clean = focal_heatmap_loss(logits, heatmap, LossConfig())
    logits[0, 0, 5:7, 5:7] = 6.0  # fires on an ignored car
    ignore = torch.zeros(1, 1, 8, 8)
    ignore[0, 0, 5:7, 5:7] = 1.0
    assert float(focal_heatmap_loss(logits, heatmap, LossConfig())) > float(clean) + 1.0
    assert abs(float(focal_heatmap_loss(logits, heatmap, LossConfig(), ignore)) - float(clean)) < 1e-6


def test_unlabelled_mask_boxes_are_the_masks_no_label_overlaps_enough():
    masks = np.array([[10.0, 10.0, 50.0, 40.0], [100.0, 20.0, 110.0, 28.0], [60.0, 10.0, 90.0, 40.0]])
    labels = np.array([[12.0, 8.0, 52.0, 42.0],   # the first mask's car (IoU ~0.85)
                       [58.0, 0.0, 130.0, 60.0]])  # a big box around the third (IoU ~0.21)
    assert np.allclose(unlabelled_mask_boxes(masks, labels, 0.3), masks[1:])
    assert np.allclose(unlabelled_mask_boxes(masks, labels, 0.2), masks[1:2])
    assert np.allclose(unlabelled_mask_boxes(masks, np.zeros((0, 4)), 0.3), masks)  # no labels
    assert unlabelled_mask_boxes(np.zeros((0, 4)), labels, 0.3).shape == (0, 4)


def test_extra_ignore_boxes_join_the_ignore_map_but_never_cover_a_target_peak():
    centre, size, yaw, box2d = cars()
    config = TargetConfig(ignore_regions=False)
    plain = encode_targets(centre, size, yaw, box2d, torch.ones(4), INTRINSICS, INPUT_SIZE, MODEL, config)
    assert float(plain["ignore"].sum()) == 0.0
    extra = torch.tensor([[150.0, 20.0, 170.0, 40.0], [0.0, 0.0, 191.0, 63.0]])  # the second: the whole image
    targets = encode_targets(centre, size, yaw, box2d, torch.ones(4), INTRINSICS, INPUT_SIZE, MODEL, config,
                             ignore_boxes=extra)
    ignore, heatmap = targets["ignore"][0], targets["heatmap"][0]
    assert bool((ignore[heatmap < 0.5] == 1).all())
    assert float(ignore[heatmap > 0.5].sum()) == 0.0
    assert torch.equal(targets["heatmap"], plain["heatmap"]) and torch.equal(targets["mask"], plain["mask"])

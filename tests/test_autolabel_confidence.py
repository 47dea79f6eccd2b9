"""Confidence: matching and scores on constructed multi-view cases."""

import pytest
import torch

from vsrd.autolabel.confidence import confidence_scores, mean_iou_matrix

BOXES = torch.tensor(
    [[0.0, 0.0, 10.0, 10.0], [20.0, 0.0, 30.0, 10.0], [40.0, 0.0, 50.0, 20.0]], dtype=torch.float64
)


def _views(boxes: torch.Tensor, views: int) -> torch.Tensor:
    return boxes.expand(views, -1, -1).clone()


def test_perfect_boxes_get_confidence_one_and_the_identity_match():
    projected = _views(BOXES, 4)
    match, confidence = confidence_scores(
        projected, torch.ones(4, 3, dtype=torch.bool), projected.clone(), torch.ones(4, 3, dtype=torch.bool)
    )
    assert match.tolist() == [0, 1, 2]
    torch.testing.assert_close(confidence, torch.ones(3, dtype=torch.float64))


def test_permuted_masks_are_matched_back():
    projected = _views(BOXES, 3)
    order = [2, 0, 1]
    masks = projected[:, order]
    match, confidence = confidence_scores(
        projected, torch.ones(3, 3, dtype=torch.bool), masks, torch.ones(3, 3, dtype=torch.bool)
    )
    # Box n sits at mask position m with order[m] == n.
    assert match.tolist() == [1, 2, 0]
    torch.testing.assert_close(confidence, torch.ones(3, dtype=torch.float64))


def test_a_box_outside_one_of_four_views_counts_iou_zero_there():
    projected = _views(BOXES[:1], 4)
    valid = torch.ones(4, 1, dtype=torch.bool)
    valid[2, 0] = False
    match, confidence = confidence_scores(projected, valid, projected.clone(), torch.ones(4, 1, dtype=torch.bool))
    assert match.tolist() == [0]
    assert float(confidence[0]) == pytest.approx(0.75)


def test_mean_iou_uses_only_the_views_where_the_mask_is_visible():
    projected = _views(BOXES[:1], 4)
    masks = projected.clone()
    masks[1, 0] = torch.tensor([0.0, 0.0, 5.0, 10.0])  # IoU 0.5 in view 1
    masks[3, 0] = torch.tensor([90.0, 90.0, 99.0, 99.0])  # garbage, but not visible in view 3
    visible = torch.tensor([[True], [True], [True], [False]])
    mean_iou = mean_iou_matrix(projected, torch.ones(4, 1, dtype=torch.bool), masks, visible)
    assert float(mean_iou[0, 0]) == pytest.approx((1 + 0.5 + 1) / 3)


def test_an_extra_box_stays_unmatched_with_confidence_zero():
    # Boxes 0 and 2 match masks (slightly shifted); box 1 has no mask.
    projected = _views(BOXES, 2)
    masks = projected[:, [0, 2]] + torch.tensor([1.0, 0.0, 1.0, 0.0], dtype=torch.float64)
    match, confidence = confidence_scores(
        projected, torch.ones(2, 3, dtype=torch.bool), masks, torch.ones(2, 2, dtype=torch.bool)
    )
    assert match.tolist() == [0, -1, 1]
    assert float(confidence[1]) == 0.0
    assert float(confidence[0]) == pytest.approx(9 / 11)  # overlap 9 x 10 of union 11 x 10
    assert float(confidence[2]) == pytest.approx(9 * 20 / (11 * 20))


def test_matching_maximises_the_total_mean_iou():
    # IoUs: box 0 - mask 0: 6/14, box 0 - mask 1: 0.5, box 1 - mask 0: 8/12, box 1 - mask 1: small.
    # The straight assignment totals ~0.46, the crossed one 0.5 + 2/3.
    projected = torch.tensor([[[0.0, 0.0, 10.0, 10.0], [6.0, 0.0, 16.0, 10.0]]], dtype=torch.float64)
    masks = torch.tensor([[[4.0, 0.0, 14.0, 10.0], [-10 / 3, 0.0, 20 / 3, 10.0]]], dtype=torch.float64)
    mean_iou = mean_iou_matrix(projected, torch.ones(1, 2, dtype=torch.bool), masks, torch.ones(1, 2, dtype=torch.bool))
    assert float(mean_iou[0, 0]) == pytest.approx(0.6 / 1.4)
    match, confidence = confidence_scores(
        projected, torch.ones(1, 2, dtype=torch.bool), masks, torch.ones(1, 2, dtype=torch.bool)
    )
    assert match.tolist() == [1, 0]
    torch.testing.assert_close(confidence, torch.tensor([0.5, 8 / 12], dtype=torch.float64))
    total = float(confidence.sum())
    swapped = float(mean_iou[0, 1] + mean_iou[1, 0])
    straight = float(mean_iou[0, 0] + mean_iou[1, 1])
    assert total == pytest.approx(max(swapped, straight))


def test_no_masks_means_no_match():
    match, confidence = confidence_scores(
        _views(BOXES, 2), torch.ones(2, 3, dtype=torch.bool),
        torch.zeros(2, 0, 4, dtype=torch.float64), torch.zeros(2, 0, dtype=torch.bool),
    )
    assert match.tolist() == [-1, -1, -1] and float(confidence.sum()) == 0.0

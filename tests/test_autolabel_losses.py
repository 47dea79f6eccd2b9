"""Losses: IoU/DIoU hand cases and properties, projection loss value, BCE, Hungarian matching
against brute force."""

import itertools
import math

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from vsrd.autolabel.losses import box_diou, box_iou, projection_loss, silhouette_loss
from vsrd.autolabel.matching import hungarian_match


def _t(values):
    return torch.tensor(values, dtype=torch.float64)


@pytest.mark.parametrize(
    "a, b, iou",
    [
        ([0, 0, 10, 10], [0, 0, 10, 10], 1.0),  # identical
        ([0, 0, 10, 10], [20, 0, 30, 10], 0.0),  # disjoint
        ([0, 0, 10, 10], [10, 0, 20, 10], 0.0),  # touching
        ([0, 0, 2, 2], [1, 0, 3, 2], 1 / 3),  # overlap 2 of union 6
        ([0, 0, 10, 10], [0, 0, 5, 5], 0.25),  # contained
    ],
)
def test_box_iou_hand_cases(a, b, iou):
    assert float(box_iou(_t(a), _t(b))) == pytest.approx(iou, abs=1e-9)


def test_box_diou_hand_cases():
    # Identical: IoU 1, no centre distance.
    assert float(box_diou(_t([0, 0, 4, 2]), _t([0, 0, 4, 2]))) == pytest.approx(1.0)
    # Unit squares 2 apart in x: IoU 0; centres (0.5, 0.5), (2.5, 0.5): rho^2 = 4; enclosing
    # box 3 x 1: c^2 = 10; DIoU = -0.4.
    assert float(box_diou(_t([0, 0, 1, 1]), _t([2, 0, 3, 1]))) == pytest.approx(-0.4)
    # [0,0,10,10] vs [2,0,10,10]: IoU 0.8; rho^2 = 1; c^2 = 200; DIoU = 0.795.
    assert float(box_diou(_t([0, 0, 10, 10]), _t([2, 0, 10, 10]))) == pytest.approx(0.795)


BOX = st.tuples(st.floats(0, 100), st.floats(0, 100), st.floats(0.5, 50), st.floats(0.5, 50)).map(
    lambda v: [v[0], v[1], v[0] + v[2], v[1] + v[3]]
)


@settings(max_examples=100, deadline=None)
@given(BOX, BOX, st.floats(-30, 30), st.floats(-30, 30))
def test_iou_and_diou_properties(a, b, dx, dy):
    a_t, b_t = _t(a), _t(b)
    iou, diou = float(box_iou(a_t, b_t)), float(box_diou(a_t, b_t))
    assert 0.0 <= iou <= 1.0 + 1e-12
    assert -1.0 <= diou <= iou + 1e-12
    assert iou == pytest.approx(float(box_iou(b_t, a_t)), abs=1e-12)
    assert diou == pytest.approx(float(box_diou(b_t, a_t)), abs=1e-12)
    assert float(box_iou(a_t, a_t)) == pytest.approx(1.0)
    shift = _t([dx, dy, dx, dy])
    assert float(box_diou(a_t + shift, b_t + shift)) == pytest.approx(diou, abs=1e-9)


def test_projection_loss_hand_value_and_visibility():
    projected = _t([[[2, 0, 10, 10], [50, 50, 60, 70]]])
    mask_boxes = _t([[[0, 0, 10, 10], [0, 0, 1, 1]]])
    visible = torch.tensor([[True, False]])
    # Visible pair: smooth-L1 of (2, 0, 0, 0) = (2 - 0.5) / 4 coordinates = 0.375;
    # DIoU = 0.795 -> 0.1 * 0.205. The invisible pair is ignored.
    assert float(projection_loss(projected, mask_boxes, visible)) == pytest.approx(0.375 + 0.0205)
    assert float(projection_loss(projected, mask_boxes, visible, huber_weight=0.0, diou_weight=1.0)) == pytest.approx(0.205)
    # Sub-pixel errors are quadratic (beta = 1 px): 0.5 * 0.5^2 / 4.
    small = _t([[[0.5, 0, 10, 10]]])
    expected = 0.5 * 0.25 / 4 + 0.1 * (1 - float(box_diou(small[0, 0], mask_boxes[0, 0])))
    assert float(projection_loss(small, mask_boxes[:, :1], visible[:, :1])) == pytest.approx(expected)


def test_projection_loss_with_nothing_visible_is_zero_and_differentiable():
    projected = _t([[[2, 0, 10, 10]]]).requires_grad_(True)
    loss = projection_loss(projected, _t([[[0, 0, 10, 10]]]), torch.tensor([[False]]))
    loss.backward()
    assert loss.item() == 0.0
    assert projected.grad is not None and float(projected.grad.abs().sum()) == 0.0


def test_projection_loss_gradient_moves_the_box_towards_the_target():
    projected = _t([[[2, 1, 12, 9]]]).requires_grad_(True)
    projection_loss(projected, _t([[[0, 0, 10, 10]]]), torch.tensor([[True]])).backward()
    # Gradient descent direction = -grad: x1, x2 must decrease, y1 decrease, y2 increase.
    step = -projected.grad[0, 0]
    assert step[0] < 0 and step[1] < 0 and step[2] < 0 and step[3] > 0


def test_silhouette_loss_is_the_mean_binary_cross_entropy():
    rendered = _t([[0.9, 0.1], [0.2, 0.0]])
    targets = _t([[1.0, 0.0], [0.5, 0.0]])
    expected = -(
        math.log(0.9) + math.log(0.9) + 0.5 * math.log(0.2) + 0.5 * math.log(0.8) + math.log(1 - 1e-6)
    ) / 4
    assert float(silhouette_loss(rendered, targets)) == pytest.approx(expected, rel=1e-6)
    assert float(silhouette_loss(_t([[1.0, 0.0]]), _t([[1.0, 0.0]]))) < 1e-5


def test_hungarian_match_recovers_a_permutation_and_handles_rectangles():
    cost = _t([[5, 1, 9], [0, 7, 8], [6, 6, 2]])
    rows, cols = hungarian_match(cost)
    assert rows.tolist() == [0, 1, 2] and cols.tolist() == [1, 0, 2]
    rows, cols = hungarian_match(_t([[3, 1, 2], [1, 5, 9]]))  # 2 rows, 3 columns
    assert rows.tolist() == [0, 1] and cols.tolist() == [1, 0]
    rows, cols = hungarian_match(_t([[3, 1], [1, 5], [0, 0]]))  # 3 rows, 2 columns
    assert len(rows) == 2 and float(_t([[3, 1], [1, 5], [0, 0]])[rows, cols].sum()) == 1.0


def test_hungarian_match_is_optimal_against_brute_force():
    generator = torch.Generator().manual_seed(0)
    for _ in range(10):
        cost = torch.rand(4, 4, generator=generator, dtype=torch.float64)
        rows, cols = hungarian_match(cost)
        best = min(sum(float(cost[i, p[i]]) for i in range(4)) for p in itertools.permutations(range(4)))
        assert float(cost[rows, cols].sum()) == pytest.approx(best)


def test_hungarian_match_rejects_nan():
    with pytest.raises(ValueError, match="NaN"):
        hungarian_match(_t([[float("nan"), 1.0], [0.0, 1.0]]))

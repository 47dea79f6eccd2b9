"""Detector losses: zero for perfect predictions, confidence weights scale them as stated."""

import math

import pytest
import torch

from detector_scene import INPUT_SIZE, INTRINSICS, MODEL, perfect_outputs, scene
from vsrd.detector.config import LossConfig, TargetConfig
from vsrd.detector.loss import (
    detector_loss,
    disentangled_box_loss,
    focal_heatmap_loss,
    weighted_mean,
)
from vsrd.detector.targets import encode_targets, head_channels

REGRESSION_TERMS = ("box", "depth", "offset", "box2d", "orientation_bin", "orientation_residual")


def batch_targets(confidence: torch.Tensor) -> dict[str, torch.Tensor]:
    centre, size, yaw, box2d = scene()
    targets = encode_targets(centre, size, yaw, box2d, confidence, INTRINSICS, INPUT_SIZE, MODEL, TargetConfig())
    return {name: value[None] for name, value in targets.items()}


def random_outputs(seed: int) -> dict[str, torch.Tensor]:
    generator = torch.Generator().manual_seed(seed)
    return {
        name: torch.randn(1, channels, 16, 48, generator=generator)
        for name, channels in head_channels(MODEL).items()
    }


def test_disentangled_loss_is_zero_for_a_perfect_box_and_separates_the_groups():
    centre, size, yaw, _ = scene()
    perfect = disentangled_box_loss(centre, size, yaw, centre, size, yaw)
    for term in perfect.values():
        assert torch.all(term == 0)
    wrong_size = disentangled_box_loss(centre, size + 0.2, yaw, centre, size, yaw)
    assert torch.all(wrong_size["size"] > 0)
    assert torch.all(wrong_size["location"] == 0) and torch.all(wrong_size["orientation"] == 0)
    # A shift by 0.5 m along x moves 8 corners by 0.5 in one of 3 coordinates:
    # Huber(0.5) = 0.125, averaged over 24 coordinates with 8 non-zero -> 0.125 / 3.
    shifted = centre + torch.tensor([0.5, 0.0, 0.0])
    moved = disentangled_box_loss(centre, size, yaw, shifted, size, yaw)
    assert torch.allclose(moved["location"], torch.full((3,), 0.125 / 3))
    # A yaw error of pi turns the box around: the heading corners swap, the loss is large.
    turned = disentangled_box_loss(centre, size, yaw + math.pi, centre, size, yaw)
    assert torch.all(turned["orientation"] > 0.5)


def test_perfect_outputs_give_zero_box_loss():
    targets = batch_targets(torch.ones(3))
    terms = detector_loss(perfect_outputs({k: v[0] for k, v in targets.items()}), targets,
                          INTRINSICS[None], MODEL, LossConfig())
    assert float(terms["box"]) < 1e-6
    assert float(terms["offset"]) < 1e-6 and float(terms["box2d"]) < 1e-6
    assert float(terms["orientation_residual"]) < 1e-6
    assert float(terms["positives"]) == 3


def test_uniform_confidence_scales_every_regression_term_but_not_the_heatmap():
    outputs = random_outputs(0)
    full = detector_loss(outputs, batch_targets(torch.ones(3)), INTRINSICS[None], MODEL, LossConfig())
    half = detector_loss(outputs, batch_targets(torch.full((3,), 0.5)), INTRINSICS[None], MODEL, LossConfig())
    for name in REGRESSION_TERMS:
        assert float(half[name]) == pytest.approx(0.5 * float(full[name]), rel=1e-5), name
    assert float(half["heatmap"]) == pytest.approx(float(full["heatmap"]))
    # The confidence head's BCE is not a regression loss: unweighted by default ...
    assert float(half["confidence"]) == pytest.approx(float(full["confidence"]))
    # ... and weighted when asked.
    weighted = detector_loss(outputs, batch_targets(torch.full((3,), 0.5)), INTRINSICS[None], MODEL,
                             LossConfig(weight_confidence_loss_by_label=True))
    assert float(weighted["confidence"]) == pytest.approx(0.5 * float(full["confidence"]), rel=1e-5)


def test_per_instance_weights_follow_sum_c_l_over_m():
    outputs = random_outputs(1)
    ones = detector_loss(outputs, batch_targets(torch.ones(3)), INTRINSICS[None], MODEL, LossConfig())
    per_object = []
    for keep in range(3):
        weights = torch.zeros(3)
        weights[keep] = 1.0
        per_object.append(detector_loss(outputs, batch_targets(weights), INTRINSICS[None], MODEL, LossConfig()))
    confidence = torch.tensor([0.9, 0.2, 0.6])
    mixed = detector_loss(outputs, batch_targets(confidence), INTRINSICS[None], MODEL, LossConfig())
    for name in REGRESSION_TERMS:
        singles = [float(terms[name]) for terms in per_object]
        assert sum(singles) == pytest.approx(float(ones[name]), rel=1e-5)
        # objects are stored nearest first, which is the order of scene()
        expected = sum(float(c) * s for c, s in zip(confidence, singles))
        assert float(mixed[name]) == pytest.approx(expected, rel=1e-5), name


def test_switching_weighting_off_ignores_label_confidence():
    outputs = random_outputs(2)
    ones = detector_loss(outputs, batch_targets(torch.ones(3)), INTRINSICS[None], MODEL, LossConfig())
    off = detector_loss(outputs, batch_targets(torch.full((3,), 0.1)), INTRINSICS[None], MODEL, LossConfig(),
                        confidence_weighting=False)
    assert float(off["loss"]) == pytest.approx(float(ones["loss"]), rel=1e-6)


def test_weighted_mean_divides_by_the_number_of_instances():
    assert float(weighted_mean(torch.tensor([2.0, 4.0]), torch.tensor([1.0, 0.5]))) == pytest.approx(2.0)
    assert float(weighted_mean(torch.zeros(0), torch.zeros(0))) == 0.0


def test_confidence_target_is_exp_of_minus_the_detached_box_loss():
    targets = batch_targets(torch.ones(3))
    outputs = {k: v.clone().requires_grad_(True) for k, v in random_outputs(3).items()}
    terms = detector_loss(outputs, targets, INTRINSICS[None], MODEL, LossConfig())
    terms["confidence"].backward()
    # Only the confidence head receives gradient from the confidence loss (stop-gradient).
    for name, value in outputs.items():
        has_gradient = value.grad is not None and bool(value.grad.abs().sum() > 0)
        assert has_gradient == (name == "confidence"), name


def test_focal_loss_prefers_the_right_heatmap():
    heatmap = torch.zeros(1, 1, 8, 8)
    heatmap[0, 0, 3, 4] = 1.0
    right = torch.full((1, 1, 8, 8), -8.0)
    right[0, 0, 3, 4] = 8.0
    wrong = torch.full((1, 1, 8, 8), -8.0)
    wrong[0, 0, 6, 1] = 8.0
    config = LossConfig()
    assert float(focal_heatmap_loss(right, heatmap, config)) < 1e-3
    assert float(focal_heatmap_loss(wrong, heatmap, config)) > 5.0


def test_no_objects_gives_a_finite_loss():
    centre = torch.zeros(0, 3)
    targets = encode_targets(centre, torch.zeros(0, 3), torch.zeros(0), torch.zeros(0, 4), torch.zeros(0),
                             INTRINSICS, INPUT_SIZE, MODEL, TargetConfig())
    targets = {k: v[None] for k, v in targets.items()}
    terms = detector_loss(random_outputs(4), targets, INTRINSICS[None], MODEL, LossConfig())
    assert math.isfinite(float(terms["loss"])) and float(terms["box"]) == 0.0


NORMALISED = LossConfig(weight_normalisation="weights")


def test_normalised_weights_keep_the_unweighted_scale_when_all_confidences_are_equal():
    outputs = random_outputs(5)
    unweighted = detector_loss(outputs, batch_targets(torch.ones(3)), INTRINSICS[None], MODEL, LossConfig())
    for value in (0.3, 0.85):
        equal = detector_loss(outputs, batch_targets(torch.full((3,), value)), INTRINSICS[None], MODEL, NORMALISED)
        # the paper's /M shrinks by the mean confidence; /sum(C) does not
        shrunk = detector_loss(outputs, batch_targets(torch.full((3,), value)), INTRINSICS[None], MODEL, LossConfig())
        for name in REGRESSION_TERMS:
            assert float(equal[name]) == pytest.approx(float(unweighted[name]), rel=1e-5), name
            assert float(shrunk[name]) == pytest.approx(value * float(unweighted[name]), rel=1e-5), name
        assert float(equal["loss"]) == pytest.approx(float(unweighted["loss"]), rel=1e-5)


def test_normalised_weights_count_low_confidence_boxes_less():
    outputs = random_outputs(6)
    per_object = []
    for keep in range(3):
        weights = torch.zeros(3)
        weights[keep] = 1.0
        per_object.append(detector_loss(outputs, batch_targets(weights), INTRINSICS[None], MODEL, LossConfig()))
    confidence = torch.tensor([0.9, 0.2, 0.6])
    mixed = detector_loss(outputs, batch_targets(confidence), INTRINSICS[None], MODEL, NORMALISED)
    for name in REGRESSION_TERMS:
        # per-object loss L_m = 3 x (single-object term under /M with M = 3)
        losses = [3 * float(terms[name]) for terms in per_object]
        expected = sum(float(c) * loss for c, loss in zip(confidence, losses)) / float(confidence.sum())
        assert float(mixed[name]) == pytest.approx(expected, rel=1e-5), name
    # the weighted average leans to the confident box: moving weight from box 0 to box 1 moves
    # the result towards box 1's loss
    name = "box"
    losses = [3 * float(terms[name]) for terms in per_object]
    low_first = detector_loss(outputs, batch_targets(torch.tensor([0.1, 0.9, 0.6])), INTRINSICS[None], MODEL, NORMALISED)
    assert (float(low_first[name]) - float(mixed[name])) * (losses[1] - losses[0]) > 0


def test_weighted_mean_normalised_by_the_weights():
    assert float(weighted_mean(torch.tensor([2.0, 4.0]), torch.tensor([1.0, 0.5]), "weights")) == pytest.approx(8 / 3)
    assert float(weighted_mean(torch.tensor([2.0, 4.0]), torch.tensor([0.5, 0.5]), "weights")) == pytest.approx(3.0)
    assert float(weighted_mean(torch.zeros(0), torch.zeros(0), "weights")) == 0.0
    with pytest.raises(ValueError):
        weighted_mean(torch.tensor([1.0]), torch.tensor([1.0]), "mean")

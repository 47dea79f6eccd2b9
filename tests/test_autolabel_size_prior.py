"""The size prior (``LossConfig.size_prior_weight``): its penalty, its term in the loop's loss,
its pull on the projection-only start search, and that every preset leaves it off; the
view-weighted start search (``RobustConfig.weighted_start_search``). The scene
is the hand-made camera of ``test_autolabel_fast`` (mask boxes = projected true boxes); the
true lengths only evaluate."""

from __future__ import annotations

import dataclasses
import math

import pytest
import torch

import box_scene
from box_scene import one_thread, scene  # noqa: F401  (fixtures)
from test_autolabel_fast import IMAGE_SIZE, K, LOCATION_RANGE, _end_on_cars
from vsrd.autolabel.components import size_penalty_of, start_search_losses
from vsrd.autolabel.config import PRESETS, InitialisationConfig, LossConfig, RobustConfig, fast_preset
from vsrd.autolabel.initialisation import fit_yaw_hypotheses, refine_by_projection
from vsrd.autolabel.loop import optimise_target, step_schedule, total_loss
from vsrd.autolabel.losses import projection_loss_per_instance, size_prior_penalty
from vsrd.autolabel.robust import robust_projection_loss_per_instance
from vsrd.autolabel.views import load_views
from vsrd.geometry import project_boxes

PRIOR, SIGMA = (4.6, 1.6, 1.84), (0.1, 0.1, 0.1)
HALF_SIZES = ((1.5, 2.5), (0.75, 1.0), (0.75, 1.0))


def test_penalty_is_zero_at_the_prior_and_grows_with_the_log_ratio():
    at = torch.tensor([PRIOR], dtype=torch.float64)
    assert float(size_prior_penalty(at, PRIOR, SIGMA)) == pytest.approx(0.0, abs=1e-12)
    longer, shorter = at.clone(), at.clone()
    longer[0, 0], shorter[0, 0] = PRIOR[0] * 1.2, PRIOR[0] / 1.2  # the same log ratio
    expected = 0.5 * (math.log(1.2) / 0.1) ** 2
    assert float(size_prior_penalty(longer, PRIOR, SIGMA)) == pytest.approx(expected)
    assert float(size_prior_penalty(shorter, PRIOR, SIGMA)) == pytest.approx(expected)
    # A wider sigma on the length makes the same error cheaper; other axes count too.
    assert float(size_prior_penalty(longer, PRIOR, (0.2, 0.1, 0.1))) == pytest.approx(expected / 4)
    taller = at.clone()
    taller[0, 1] = PRIOR[1] * 1.2
    assert float(size_prior_penalty(taller, PRIOR, SIGMA)) == pytest.approx(expected)


def test_off_in_every_preset_and_no_penalty_when_off():
    for make in PRESETS.values():
        assert make().losses.size_prior_weight == 0.0
        assert not make().robust.weighted_start_search
    assert size_penalty_of(fast_preset()) is None
    config = dataclasses.replace(fast_preset(), losses=LossConfig(size_prior_weight=2.0))
    size = torch.tensor([[4.0, 1.5, 1.8]], dtype=torch.float64)
    assert float(size_penalty_of(config)(size)[0]) == pytest.approx(
        2.0 * float(size_prior_penalty(size, config.losses.size_prior, config.losses.size_prior_sigma)[0]))


def test_total_loss_adds_the_weighted_size_term_only_when_present():
    terms = {"projection": torch.tensor(1.0), "silhouette": torch.tensor(0.5),
             "eikonal": torch.tensor(0.0)}
    config = dataclasses.replace(fast_preset(), losses=LossConfig(size_prior_weight=0.5))
    schedule = step_schedule(0, config)
    plain = float(total_loss(terms, config, schedule, rendered=True))
    with_prior = float(total_loss({**terms, "size_prior": torch.tensor(3.0)}, config, schedule, True))
    assert with_prior == pytest.approx(plain + 0.5 * 3.0)


def test_the_prior_pulls_the_start_search_towards_its_length():
    start, masks, valid, aligned_to_view, lengths = _end_on_cars()
    config = InitialisationConfig(car_size=(4.0, 1.6, 1.8), search_steps=60)

    def searched(penalty):
        return refine_by_projection(*start, masks, valid, aligned_to_view, K, IMAGE_SIZE,
                                    LOCATION_RANGE, HALF_SIZES, config=config,
                                    size_penalty=penalty)

    plain = searched(None)
    prior = searched(lambda size: size_prior_penalty(size, PRIOR, SIGMA))
    # Every box longer than without the prior, none beyond it, and nearer the true lengths.
    assert (prior[1][:, 0] > plain[1][:, 0] + 0.05).all()
    assert (prior[1][:, 0] < PRIOR[0] + 0.05).all()
    assert (prior[1][:, 0] - lengths).abs().mean() < (plain[1][:, 0] - lengths).abs().mean() - 0.1


def test_the_loop_records_and_adds_the_size_term(scene):  # noqa: F811
    sequence, _, targets = scene
    target = targets[0]
    fast = fast_preset()
    config = dataclasses.replace(box_scene.scene_config(), fast=fast.fast,
                                 losses=LossConfig(use_residual=False, size_prior_weight=1.0))
    config = config.with_steps(5)
    views = load_views(sequence, target, target.view_frames, config.targets, with_sdfs=True)
    history = optimise_target(views, config).loss_history
    assert all(record["size_prior"] > 0 for record in history)
    for record in history:
        assert record["total"] == pytest.approx(
            record["projection"] + record["silhouette"] + record["size_prior"], rel=1e-5)
    off = dataclasses.replace(config, losses=LossConfig(use_residual=False))
    assert "size_prior" not in optimise_target(views, off).loss_history[0]


def test_weighted_per_instance_loss_is_the_plain_one_without_weighting():
    torch.manual_seed(0)
    projected = torch.rand(6, 3, 4, dtype=torch.float64) * 100
    masks = projected + torch.randn(6, 3, 4, dtype=torch.float64) * 3
    visible = torch.rand(6, 3) > 0.3
    visible[:, 2] = False
    plain = projection_loss_per_instance(projected, masks, visible)
    torch.testing.assert_close(robust_projection_loss_per_instance(
        projected, masks, visible, RobustConfig(view_weighting="none")), plain)
    assert float(plain[2]) == 0.0


def test_the_weighted_start_search_minimises_the_view_weighted_loss():
    """With ``RobustConfig.weighted_start_search`` the search's per-box loss is the loop's
    view-weighted one (here with one source mask box of the first car merged with a neighbour,
    twice as wide), with the size prior added; off, it is the plain mean."""
    start, masks, valid, aligned_to_view, _ = _end_on_cars()
    merged = masks.clone()
    merged[3, 0, 2] = merged[3, 0, 2] + (merged[3, 0, 2] - merged[3, 0, 0])
    robust = RobustConfig(view_weighting="cauchy", weighted_start_search=True)
    config = dataclasses.replace(fast_preset(), robust=robust,
                                 losses=LossConfig(use_residual=False, size_prior_weight=1.0))
    init = InitialisationConfig(car_size=(4.0, 1.6, 1.8), search_steps=20)
    centre, size, yaw, loss = fit_yaw_hypotheses(
        *start, merged, valid, aligned_to_view, K, IMAGE_SIZE, LOCATION_RANGE, HALF_SIZES,
        config=init, **start_search_losses(config))
    projected, _ = project_boxes(centre[0], size[0], yaw[0], aligned_to_view, K, IMAGE_SIZE, 0.1)
    expected = robust_projection_loss_per_instance(projected, merged, valid, robust) + \
        size_prior_penalty(size[0], config.losses.size_prior, config.losses.size_prior_sigma)
    torch.testing.assert_close(loss[0], expected)
    plain = projection_loss_per_instance(projected, merged, valid)
    assert not torch.allclose(plain, expected)
    off = dataclasses.replace(config, robust=RobustConfig(view_weighting="cauchy"))
    assert start_search_losses(off)["instance_loss"] is None
    assert start_search_losses(dataclasses.replace(config, robust=RobustConfig(
        weighted_start_search=True)))["instance_loss"] is None  # no weighting to reuse

"""Robust fitting pieces: view weights, robust projection loss, unknown silhouettes, ground
clearance, under-body fill."""

from __future__ import annotations


import numpy as np
import pytest
import torch

from vsrd.autolabel.fields import BoxParameters
from vsrd.autolabel.losses import projection_loss
from vsrd.autolabel.robust import (
    RobustConfig,
    clearance_projected_boxes,
    fill_under_body,
    robust_projection_loss,
    robust_view_weights,
    silhouette_known,
)
from vsrd.geometry import project_boxes

K = torch.tensor([[552.55, 0.0, 682.05], [0.0, 552.55, 238.77], [0.0, 0.0, 1.0]])
IMAGE = (1408, 376)
LOCATION_RANGE = ((-20.0, 20.0), (-5.0, 5.0), (0.0, 60.0))
HALF_SIZE_RANGE = ((1.5, 2.5), (0.5, 1.0), (0.5, 1.0))
TRUE_BOX = (torch.tensor([[3.0, 0.75, 12.0]]), torch.tensor([[4.2, 1.5, 1.8]]), torch.tensor([0.4]))


def driving_views(count: int = 9) -> torch.Tensor:
    """Views of a camera driving 1 m per frame along +z (aligned frame = camera 0's)."""
    transforms = torch.eye(4).repeat(count, 1, 1)
    transforms[:, 2, 3] = -torch.arange(count, dtype=torch.float32) * 0.8
    return transforms


def fit(loss_of, views: torch.Tensor, masks: torch.Tensor, visible: torch.Tensor, steps=300):
    """Adam on one box from a start 0.8 m off, against ``loss_of(projected, masks, visible)``."""
    centre, size, yaw = TRUE_BOX
    boxes = BoxParameters(1, LOCATION_RANGE, HALF_SIZE_RANGE, centre + torch.tensor([0.5, 0.0, 0.6]),
                          torch.tensor([[4.0, 1.6, 1.8]]), yaw + 0.1)
    optimizer = torch.optim.Adam(boxes.parameters(), lr=0.03)
    for _ in range(steps):
        projected, _ = project_boxes(*boxes.decode(), views, K, IMAGE, 0.1)
        loss = loss_of(projected, masks, visible)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
    return [value.detach() for value in boxes.decode()]


def test_cauchy_weights_downweight_the_outlier_view():
    residual = torch.tensor([[1.0, 0.5], [1.5, 0.7], [1.2, 0.6], [40.0, 9.0], [0.8, 0.4]])
    visible = torch.ones(5, 2, dtype=torch.bool)
    visible[4, 1] = False
    weights = robust_view_weights(residual, visible, RobustConfig(view_weighting="cauchy"))
    # Instance 0: median 1.2 -> scale 2.4; r = 40 -> 1 / (1 + (40 / 2.4)^2) = 0.0036.
    assert float(weights[3, 0]) == pytest.approx(1 / (1 + (40 / 2.4) ** 2), rel=1e-5)
    assert weights[[0, 1, 2, 4], 0].min() > 0.7
    # Instance 1: scale = min_scale 2 (2 x median 0.6 < 2); r = 9 -> 1 / (1 + 20.25).
    assert float(weights[3, 1]) == pytest.approx(1 / (1 + 4.5**2), rel=1e-5)
    assert weights[4, 1] == 0.0, "an invisible pair has no weight"
    gm = robust_view_weights(residual, visible, RobustConfig(view_weighting="geman-mcclure"))
    assert float(gm[3, 0]) == pytest.approx(float(weights[3, 0]) ** 2, rel=1e-5)
    trimmed = robust_view_weights(residual, visible, RobustConfig(view_weighting="trimmed",
                                                                  trim_fraction=0.25))
    # 5 views of instance 0: floor(1.25) = 1 dropped, the worst; 4 of instance 1: 1 dropped.
    assert trimmed[:, 0].tolist() == [1.0, 1.0, 1.0, 0.0, 1.0]
    assert trimmed[:, 1].tolist() == [1.0, 1.0, 1.0, 0.0, 0.0]
    none = robust_view_weights(residual, visible, RobustConfig())
    assert torch.equal(none, visible.float())


def test_robust_loss_equals_the_plain_loss_without_weighting():
    views = driving_views(5)
    projected, _ = project_boxes(*TRUE_BOX, views, K, IMAGE, 0.1)
    masks = projected + torch.randn(projected.shape, generator=torch.Generator().manual_seed(0)) * 3
    visible = torch.ones(5, 1, dtype=torch.bool)
    visible[2] = False
    plain = projection_loss(projected, masks, visible)
    assert float(robust_projection_loss(projected, masks, visible, RobustConfig())) == pytest.approx(
        float(plain), rel=1e-6)


@pytest.mark.parametrize("bad_views", [(4,), (2, 4, 6)])
def test_bad_masks_do_not_pull_the_box_with_either_projection_loss(bad_views):
    """Nine views; in some the mask box is a merged neighbour (60 px wider to the right, 30 px
    taller). The plain projection loss is smooth-L1 (L1 beyond 1 px): already a robust,
    median-like fit of the box corners, so one or three such views move the box by < 0.1 m;
    the Cauchy-weighted loss must stay as good (measured: 0.07 / 0.03 m plain, 0.09 / 0.07 m
    Cauchy). The weights matter where a bad mask has a quadratic pull: the silhouette BCE."""
    views = driving_views(9)
    truth, _ = project_boxes(*TRUE_BOX, views, K, IMAGE, 0.1)
    masks = truth.clone()
    for view in bad_views:
        masks[view] = masks[view] + torch.tensor([0.0, -30.0, 60.0, 0.0])
    visible = torch.ones(9, 1, dtype=torch.bool)
    robust = RobustConfig(view_weighting="cauchy")
    residual_weights = robust_view_weights(
        (project_boxes(*TRUE_BOX, views, K, IMAGE, 0.1)[0] - masks).abs().mean(-1), visible, robust)
    assert residual_weights[list(bad_views), 0].max() < 0.05
    plain_fit = fit(projection_loss, views, masks, visible)
    robust_fit = fit(lambda p, m, v: robust_projection_loss(p, m, v, robust), views, masks, visible)
    error = lambda result: float((result[0] - TRUE_BOX[0]).norm())  # noqa: E731
    assert error(plain_fit) < 0.15
    assert error(robust_fit) < 0.15


def test_missing_mask_is_unknown_near_the_border_or_behind_another_car():
    projected = torch.tensor([[[100.0, 100.0, 300.0, 250.0],    # well inside, alone
                               [2.0, 100.0, 200.0, 250.0],      # cut by the left border
                               [600.0, 120.0, 700.0, 250.0],    # behind car 3's mask
                               [590.0, 100.0, 720.0, 260.0]]])
    mask_boxes = projected.clone()
    mask_visible = torch.tensor([[False, False, False, True]])
    valid = torch.ones(1, 4, dtype=torch.bool)
    config = RobustConfig(missing_mask_unknown=True)
    known = silhouette_known(mask_visible, mask_boxes, projected, valid, IMAGE, config)
    assert known.tolist() == [[True, False, False, True]]
    plain = silhouette_known(mask_visible, mask_boxes, projected, valid, IMAGE, RobustConfig())
    assert plain.all(), "the released rule treats every missing mask as background"


def test_clearance_raises_only_the_bottom_edge_and_keeps_the_plain_box_at_zero():
    views = driving_views(3)
    plain, plain_valid = project_boxes(*TRUE_BOX, views, K, IMAGE, 0.1)
    same, _ = clearance_projected_boxes(*TRUE_BOX, views, K, IMAGE, 0.1, RobustConfig())
    assert torch.equal(same, plain)
    raised, valid = clearance_projected_boxes(*TRUE_BOX, views, K, IMAGE, 0.1,
                                              RobustConfig(ground_clearance=0.3))
    assert torch.equal(valid, plain_valid)
    torch.testing.assert_close(raised[..., 1], plain[..., 1])
    assert (raised[..., 3] < plain[..., 3] - 1.0).all(), "the mask bottom sits above the corner"
    # The sides may come in a little (the wheel rectangle is inset), never go out.
    assert (raised[..., 0] >= plain[..., 0] - 1e-3).all() and (raised[..., 2] <= plain[..., 2] + 1e-3).all()


def test_fill_under_body_fills_the_wheel_gap_not_the_sky():
    mask = np.zeros((20, 30), bool)
    mask[4:12, 3:27] = True          # body
    mask[12:16, 5:9] = True          # rear wheel
    mask[12:16, 21:25] = True        # front wheel
    mask[2:4, 10:20] = True          # cabin
    filled = fill_under_body(mask)
    assert filled[13, 15], "road between the wheels is under the body"
    assert not filled[2, 5], "beside the cabin is sky: nothing above it"
    assert not filled[17, 15], "below the wheels stays background"
    assert (filled | ~mask).all() and (filled >= mask).all()


def test_view_consistency_confidence_ranks_a_box_seen_in_few_views_lower():
    from vsrd.autolabel.view_confidence import view_consistency_confidence

    views = driving_views(8)
    truth, valid = project_boxes(*TRUE_BOX, views, K, IMAGE, 0.1)
    # Instance 0 fits everywhere and is seen in all 8 views; instance 1 (same geometry) fits as
    # well but is seen in 2; instance 2 is seen in all but its box is off by 12 px.
    projected = truth.repeat(1, 3, 1)
    masks = projected.clone()
    masks[:, 2] += torch.tensor([12.0, 0.0, 12.0, 0.0])
    seen = torch.ones(8, 3, dtype=torch.bool)
    seen[2:, 1] = False
    confidence = view_consistency_confidence(projected, valid.repeat(1, 3), masks, seen)
    assert float(confidence[0]) == pytest.approx(1.0)
    assert float(confidence[1]) == pytest.approx(0.5)  # IoU 1 x (2 / 8) ** 0.5
    assert 0.5 < float(confidence[2]) < float(confidence[0])
    quarter = view_consistency_confidence(projected, valid.repeat(1, 3), masks, seen, visible_power=0.25)
    assert float(quarter[1]) == pytest.approx(0.25**0.25), "IoU 1 x (2 / 8) ** 0.25"
    assert RobustConfig().confidence_visible_power == 0.25
    never = view_consistency_confidence(projected, valid.repeat(1, 3), masks,
                                        torch.zeros(8, 3, dtype=torch.bool))
    assert never.tolist() == [0.0, 0.0, 0.0]


def test_median_view_consistency_ignores_a_few_disagreeing_views():
    from vsrd.autolabel.view_confidence import view_consistency_confidence

    box = torch.tensor([0.0, 0.0, 10.0, 10.0])
    projected = box.repeat(8, 2, 1)
    masks = projected.clone()
    masks[:2, 0] = torch.tensor([5.0, 0.0, 15.0, 10.0])  # instance 0: 2 of 8 views off (IoU 1/3)
    masks[:, 1] = torch.tensor([5.0, 0.0, 15.0, 10.0])   # instance 1: off in every view
    valid, seen = torch.ones(8, 2, dtype=torch.bool), torch.ones(8, 2, dtype=torch.bool)
    mean = view_consistency_confidence(projected, valid, masks, seen)
    median = view_consistency_confidence(projected, valid, masks, seen, reduction="median")
    assert float(mean[0]) == pytest.approx((6 + 2 / 3) / 8)
    assert float(median[0]) == pytest.approx(1.0)
    assert float(median[1]) == pytest.approx(1 / 3) == pytest.approx(float(mean[1]))
    unseen = view_consistency_confidence(projected, valid, masks, torch.zeros(8, 2, dtype=torch.bool),
                                         reduction="median")
    assert unseen.tolist() == [0.0, 0.0]
    with pytest.raises(ValueError, match="reduction"):
        view_consistency_confidence(projected, valid, masks, seen, reduction="max")


def test_paper_preset_keeps_every_robust_piece_off():
    from vsrd.autolabel.config import paper_preset, quick_preset

    for config in (paper_preset(), quick_preset()):
        robust = config.robust
        assert robust == RobustConfig()
        assert robust.view_weighting == "none" and not robust.missing_mask_unknown
        assert robust.ground_clearance == 0.0 and not robust.fill_under_body
        assert robust.min_track_frames == 1 and robust.confidence == "paper"
        assert robust.max_mask_gap == 0


def test_robust_preset_is_fast_plus_the_robust_pieces():
    import dataclasses

    from vsrd.autolabel.config import fast_preset, preset

    robust, fast = preset("robust"), fast_preset()
    assert dataclasses.replace(robust, robust=fast.robust, preset="fast") == fast
    assert fast.robust == RobustConfig(confidence="view-consistency"), (
        "fast takes only the pieces the per-piece bench kept (docs/decisions.md)")
    assert robust.robust.ground_clearance > 0 and robust.robust.min_track_frames == 3
    assert robust.robust.confidence == "view-consistency" and robust.robust.max_mask_gap == 2
    assert robust.robust.relink_max_gap == 3 and robust.robust.split_max_gap == 2
    assert robust.robust.merge_max_gap == 0, "merge splitting measured no gain (bench)"
    assert robust.robust.cut_edge_px == 3 and robust.robust.confidence_cut_edges
    assert not robust.robust.edge_weights, "per-edge weights measured a loss (bench)"
    assert robust.robust.mask_piece_fraction == 0.2 and robust.robust.merge_overlap == 0.5
    assert robust.robust.mask_upright_piece_fraction == 0.02, "trunk-cut ends kept (bench)"
    assert robust.robust.track_fill_any_frame and robust.robust.track_fill_window == 4
    assert robust.robust.confidence_view_reduction == "median"
    assert robust.losses.size_prior_weight == 0.0, "the size prior measured no Easy gain (bench)"

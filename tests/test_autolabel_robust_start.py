"""The start's projection-only search compared with the masks as the loop does
(``RobustConfig.robust_start``, :func:`vsrd.autolabel.robust.robust_start_loss`)."""

from __future__ import annotations

import torch

from vsrd.autolabel.config import InitialisationConfig, RobustConfig
from vsrd.autolabel.initialisation import refine_by_projection
from vsrd.autolabel.losses import projection_loss_per_instance
from vsrd.autolabel.robust import robust_start_loss
from vsrd.geometry import project_boxes

from test_autolabel_robust import HALF_SIZE_RANGE, IMAGE, K, LOCATION_RANGE, TRUE_BOX, driving_views


def test_without_cuts_or_weights_it_is_the_plain_per_box_loss():
    projected = torch.tensor([[[0.0, 0.0, 10.0, 10.0], [5.0, 5.0, 20.0, 30.0]]]).repeat(3, 1, 1)
    masks = projected + torch.tensor([1.0, -2.0, 0.5, 3.0])
    visible = torch.ones(3, 2, dtype=torch.bool)
    loss = robust_start_loss(None, RobustConfig())(projected, masks, visible)
    assert torch.allclose(loss, projection_loss_per_instance(projected, masks, visible))


def test_cut_edges_repeat_with_the_stacked_hypotheses():
    """Two instances, three hypotheses each (hypothesis-major): instance 1's right edge is cut,
    so every copy of instance 1 reaching beyond it costs nothing there; instance 0's copies pay."""
    box = torch.tensor([0.0, 0.0, 10.0, 10.0])
    projected = (box + torch.tensor([0.0, 0.0, 5.0, 0.0])).expand(1, 6, 4)
    masks = box.expand(1, 6, 4)
    cuts = torch.tensor([[[False] * 4, [False, False, True, False]]])
    loss = robust_start_loss(cuts, RobustConfig())(projected, masks, torch.ones(1, 6, dtype=torch.bool))
    assert (loss[[1, 3, 5]] == 0).all() and (loss[[0, 2, 4]] > 0).all()


def test_a_car_seen_in_part_behind_an_occluder_does_not_start_farther():
    """Nine views of the true box; in six of them a nearer car hides its left part (mask box
    left edge 60 px in, flagged cut). The plain search moves the box to fit the narrow boxes;
    the robust one keeps the true box."""
    views = driving_views(9)
    truth, _ = project_boxes(*TRUE_BOX, views, K, IMAGE, 0.1)
    masks = truth.clone()
    cuts = torch.zeros(9, 1, 4, dtype=torch.bool)
    for view in (1, 2, 3, 5, 6, 7):
        masks[view, 0, 0] += 60.0
        cuts[view, 0, 0] = True
    visible = torch.ones(9, 1, dtype=torch.bool)
    start = (TRUE_BOX[0] + torch.tensor([0.0, 0.0, 1.0]), torch.tensor([[4.0, 1.6, 1.8]]), TRUE_BOX[2])
    config = InitialisationConfig(yaw_hypotheses=1, search_steps=150)

    def centre_error(loss) -> float:
        centre, _, _ = refine_by_projection(*start, masks, visible, views, K, IMAGE, LOCATION_RANGE,
                                            HALF_SIZE_RANGE, config=config, loss=loss)
        return float((centre[0, [0, 2]] - TRUE_BOX[0][0, [0, 2]]).norm())

    plain = centre_error(None)
    robust = centre_error(robust_start_loss(cuts, RobustConfig(view_weighting="cauchy")))
    assert plain > 0.3 and robust < 0.5 * plain  # 0.37 m and 0.13 m here

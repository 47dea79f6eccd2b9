"""The start's projection-only search with cut mask edges as bounds
(``RobustConfig.start_cut_bounds``, :func:`vsrd.autolabel.robust.with_cut_bounds`)."""

from __future__ import annotations

import functools

import torch

from vsrd.autolabel.config import InitialisationConfig
from vsrd.autolabel.initialisation import refine_by_projection
from vsrd.autolabel.losses import projection_loss_per_instance
from vsrd.autolabel.robust import with_cut_bounds
from vsrd.geometry import project_boxes

from test_autolabel_robust import HALF_SIZE_RANGE, IMAGE, K, LOCATION_RANGE, TRUE_BOX, driving_views


def test_cut_edges_repeat_with_the_stacked_hypotheses():
    """Two instances, three hypotheses each (hypothesis-major): instance 1's right edge is cut,
    so each copy of instance 1 reaching beyond it costs nothing; instance 0's copies pay."""
    box = torch.tensor([0.0, 0.0, 10.0, 10.0])
    projected = (box + torch.tensor([0.0, 0.0, 5.0, 0.0])).expand(1, 6, 4)
    cuts = torch.tensor([[[False] * 4, [False, False, True, False]]])
    loss = with_cut_bounds(projection_loss_per_instance, cuts)(
        projected, box.expand(1, 6, 4), torch.ones(1, 6, dtype=torch.bool))
    assert (loss[[1, 3, 5]] == 0).all() and (loss[[0, 2, 4]] > 0).all()


def test_a_car_seen_in_part_behind_an_occluder_does_not_start_off():
    """Nine views of the true box; in six of them a nearer car hides its left part (mask box
    left edge 60 px in, flagged cut). The plain search moves the box to fit the narrow boxes;
    with the cuts as bounds it stays at the truth."""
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

    def centre_error(instance_loss) -> float:
        centre, _, _ = refine_by_projection(*start, masks, visible, views, K, IMAGE, LOCATION_RANGE,
                                            HALF_SIZE_RANGE, config=config, instance_loss=instance_loss)
        return float((centre[0, [0, 2]] - TRUE_BOX[0][0, [0, 2]]).norm())

    plain = centre_error(None)
    bounded = centre_error(with_cut_bounds(functools.partial(projection_loss_per_instance), cuts))
    assert plain > 0.3 and bounded < 0.5 * plain, (plain, bounded)

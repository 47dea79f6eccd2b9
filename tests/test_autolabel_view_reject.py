"""``RobustConfig.view_reject_factor``: a view far outside the robust scale gets weight 0."""
import torch

from vsrd.autolabel.config import RobustConfig
from vsrd.autolabel.robust import robust_view_weights


def _weights(**options):
    residual = torch.tensor([[1.0, 1.0], [1.5, 1.2], [1.2, 0.8], [12.0, 1.1]])
    visible = torch.ones(4, 2, dtype=torch.bool)
    return robust_view_weights(residual, visible, RobustConfig(view_weighting="cauchy", **options))


def test_off_keeps_a_small_cauchy_weight():
    w = _weights()
    assert 0 < float(w[3, 0]) < 0.2


def test_reject_zeroes_the_far_view_only():
    off, on = _weights(), _weights(view_reject_factor=1.5)
    # instance 0: scale max(2, 2 x median 1.35) = 2.7; 12 > 1.5 x 2.7 -> rejected
    assert float(on[3, 0]) == 0.0
    # every other view keeps its Cauchy weight
    keep = torch.ones(4, 2, dtype=torch.bool)
    keep[3, 0] = False
    assert torch.equal(on[keep], off[keep])


def test_reject_keeps_views_not_visible_at_zero():
    residual = torch.tensor([[1.0], [30.0]])
    visible = torch.tensor([[True], [False]])
    w = robust_view_weights(residual, visible,
                            RobustConfig(view_weighting="cauchy", view_reject_factor=1.5))
    assert float(w[1, 0]) == 0.0 and float(w[0, 0]) > 0.5

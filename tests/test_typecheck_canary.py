"""Proves that the test run checks jaxtyping annotations (a wrong shape must raise)."""

import pytest
import torch

from vsrd import geometry


def test_shape_checking_is_on():
    with pytest.raises(Exception, match="(?i)type-check|shape|dimension|violat"):
        geometry.box_corners(torch.zeros(2, 3), torch.ones(2, 4), torch.zeros(2))


def test_int_is_accepted_where_float_is_annotated():
    from vsrd.data.kitti_labels import kitti_object_from_box
    import numpy as np

    label = kitti_object_from_box(np.array([0.0, 1.0, 10.0]), np.array([4.0, 1.5, 1.8]), 0, (1, 2, 3, 4))
    assert label.box2d == (1.0, 2.0, 3.0, 4.0)

"""Parked cars labeled where their masks were merged into a nearer car's (``merged_fill``)."""

from __future__ import annotations

import numpy as np

from vsrd.autolabel.merged_fill import merged_fill_labels, merged_share
from vsrd.data.kitti_labels import KittiObject


def _label(box2d, depth):
    return KittiObject("Car", 0.0, 0, 0.0, box2d, (1.5, 1.8, 4.0), (0.0, 1.5, depth), 0.0, 0.5)


NEAR = _label((10.0, 20.0, 60.0, 60.0), 10.0)
"""Car 1, labeled, 10 m away: its 2D box."""


def _fill(far_box, ids, min_covered=0.5, min_height=0.0):
    labels = {0: [(1, NEAR)]}
    far = _label(far_box, 20.0)
    added = merged_fill_labels(labels, [1, 2], lambda instance, frame: far if instance == 2 else None,
                               lambda frame: ids, min_covered, min_height)
    return added, labels


def test_a_car_merged_into_the_nearer_ones_mask_is_filled():
    ids = np.zeros((80, 120), np.int64)
    ids[20:60, 10:60] = 1
    ids[30:55, 60:90] = 1  # the far car's visible part, under the near car's id
    added, labels = _fill((40.0, 30.0, 90.0, 55.0), ids)
    assert added == {0: [2]}
    assert [i for i, _ in labels[0]] == [1, 2]


def test_a_car_hidden_behind_the_nearer_one_or_missed_is_not():
    ids = np.zeros((80, 120), np.int64)
    ids[20:60, 10:60] = 1
    assert _fill((20.0, 30.0, 55.0, 55.0), ids)[0] == {}  # hidden: within the near car's box
    assert _fill((40.0, 30.0, 90.0, 55.0), ids)[0] == {}  # missed: no car pixels where it is
    ids[30:55, 60:90] = 3  # a car of its own there (not the nearer labeled one): not a merge
    assert _fill((40.0, 30.0, 90.0, 55.0), ids)[0] == {}


def test_a_car_with_its_own_mask_or_too_small_is_not_filled():
    ids = np.zeros((80, 120), np.int64)
    ids[20:60, 10:60] = 1
    ids[30:55, 60:90] = 1
    ids[40:45, 80:85] = 2  # a scrap of its own mask: it is not merged, only unlabeled
    assert _fill((40.0, 30.0, 90.0, 55.0), ids)[0] == {}
    ids[ids == 2] = 1
    assert _fill((40.0, 30.0, 90.0, 55.0), ids, min_height=30.0)[0] == {}  # 25 px high
    ids[50:55, 60:90] = 0  # a fifth of its visible part not car: enough for 0.5, not for 0.9
    assert _fill((40.0, 30.0, 90.0, 55.0), ids)[0] == {0: [2]}
    assert _fill((40.0, 30.0, 90.0, 55.0), ids, min_covered=0.9)[0] == {}


def test_merged_share_counts_the_part_outside_nearer_boxes():
    ids = np.zeros((10, 20), np.int64)
    ids[0:10, 10:15] = 1
    unexplained, covered = merged_share((0, 0, 20, 10), [(0, 0, 10, 10)], ids, [1], margin_px=0)
    assert unexplained == 0.5 and covered == 0.5
    assert merged_share((25, 0, 30, 10), [], ids, [1]) == (0.0, 0.0)  # outside the image

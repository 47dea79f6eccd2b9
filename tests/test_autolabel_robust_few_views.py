"""Extra source views for cars the target's evenly spread sources barely see
(``RobustConfig.few_view_min_sources``): a near car seen only in the frames around the target gets
those frames as extra source views; the groups, targets and instances do not change."""

from __future__ import annotations

import logging

from vsrd.autolabel.config import RobustConfig, TargetConfig, fast_preset, paper_preset
from vsrd.autolabel.targets import find_targets, few_view_sources


def _near_car_ids():
    """Car 1 seen in frames 0..40 (far), car 2 (near) only in frames 18..22; target frame 20."""
    return {f: (1, 2) if 18 <= f <= 22 else (1,) for f in range(41)}


def test_few_view_sources_add_the_frames_nearest_the_target_where_the_car_has_a_mask():
    visible = _near_car_ids()
    window = [f for f in range(41) if f != 20]
    sources = (0, 5, 10, 15, 19, 25, 30, 35)
    assert few_view_sources(visible, (1, 2), sources, window, 3, 4, target_frame=20) == (18, 21)
    assert few_view_sources(visible, (1, 2), sources, window, 9, 4, target_frame=20) == (18, 21, 22)
    assert few_view_sources(visible, (1, 2), sources, window, 9, 2, target_frame=20) == (18, 21), \
        "at most max_extra frames"
    assert few_view_sources(visible, (1, 2), sources, window, 0, 4, target_frame=20) == ()
    assert few_view_sources(visible, (1,), sources, window, 3, 4, target_frame=20) == (), \
        "a car the sources see enough gets nothing"
    assert few_view_sources(visible, (1, 2), sources, [0, 5, 10], 3, 4, target_frame=20) == (), \
        "only frames of the window"


def test_find_targets_extends_the_sources_of_a_target_with_a_near_car_only(caplog):
    ids = {f: (1, 2) for f in range(41)}
    ids.update({f: (1, 2, 3) for f in range(18, 23)})
    config = TargetConfig(num_sources=8)
    plain, _ = find_targets(ids, config, "seq")
    with caplog.at_level(logging.INFO, logger="vsrd.autolabel.targets"):
        extended, _ = find_targets(ids, config, "seq", few_view_min_sources=4, few_view_max_extra=4)
    assert [t.target_frame for t in plain] == [t.target_frame for t in extended]
    assert [t.instance_ids for t in plain] == [t.instance_ids for t in extended]
    assert any(3 in t.instance_ids for t in plain) and any(3 not in t.instance_ids for t in plain)
    for before, after in zip(plain, extended):
        assert set(before.source_frames) <= set(after.source_frames)
        assert list(after.source_frames) == sorted(after.source_frames)
        if 3 in before.instance_ids:  # the near car's group
            sees = [f for f in after.source_frames if 3 in ids[f]]
            assert len(sees) >= 4 > len([f for f in before.source_frames if 3 in ids[f]])
            assert "extra source frames" in caplog.text
        else:
            assert after.source_frames == before.source_frames


def test_few_view_sources_are_off_by_default_in_paper_and_fast():
    assert RobustConfig().few_view_min_sources == 0
    assert paper_preset().robust.few_view_min_sources == 0
    assert fast_preset().robust.few_view_min_sources == 0

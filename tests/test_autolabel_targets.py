"""Target selection: mask refinement, thresholds, grouping, co-visibility window, spreading."""

from __future__ import annotations

import numpy as np
import pytest

from vsrd.autolabel.config import TargetConfig
from vsrd.autolabel.targets import (
    covisibility_window,
    find_targets,
    group_frames,
    is_large_enough,
    middle,
    refine_mask,
    spread_evenly,
    tight_box,
)
from vsrd.data.sequence import Instance


def test_refine_mask_keeps_largest_component_and_fills_holes():
    mask = np.zeros((40, 40), bool)
    mask[5:25, 5:25] = True
    mask[10:15, 10:15] = False  # a hole
    mask[30:33, 30:33] = True  # a speck
    refined = refine_mask(mask)
    assert refined[12, 12], "hole must be filled"
    assert not refined[31, 31], "smaller component must be dropped"
    assert refined.sum() == 20 * 20


def test_refine_mask_of_empty_mask_is_empty():
    assert not refine_mask(np.zeros((8, 8), bool)).any()


def test_tight_box_uses_pixel_centres():
    mask = np.zeros((10, 12), bool)
    mask[2:5, 3:9] = True
    assert tight_box(mask) == (3.0, 2.0, 8.0, 4.0)
    assert tight_box(np.zeros((3, 3), bool)) is None


@pytest.mark.parametrize(
    ("height", "width", "expected"),
    [(16, 16, True), (15, 40, False), (40, 15, False), (11, 11, False)],
)
def test_size_thresholds(height, width, expected):
    mask = np.zeros((64, 64), bool)
    mask[:height, :width] = True
    instance = Instance(1, "Car", mask, tight_box(mask))
    # 16 x 16 = 256 >= 128 px; 11 x 11 = 121 < 128 fails on area alone.
    assert is_large_enough(instance, TargetConfig()) is expected


def test_group_frames_splits_runs_and_drops_empty_frames():
    ids = {0: (1,), 1: (1,), 2: (), 3: (1, 2), 4: (1, 2), 5: (1, 2), 6: (1,)}
    assert group_frames(ids) == [(0, 1), (3, 4, 5), (6,)]
    assert middle((3, 4, 5)) == 4
    assert middle((0, 1)) == 0


def test_covisibility_window_stops_at_first_frame_below_eta():
    # target 5 sees (1, 2); frame 8 sees nothing of it, so the forward walk stops at 7 even though
    # frame 9 would qualify again; backward walk stops at frame 1 (sees 1 of 2 = 0.5 -> kept) and 0.
    ids = {0: (3,), 1: (2, 7), 2: (1,), 3: (1, 2), 4: (1, 2), 5: (1, 2), 6: (2,), 7: (1, 2),
           8: (4,), 9: (1, 2)}
    assert covisibility_window(ids, 5, 0.5) == [1, 2, 3, 4, 6, 7]
    assert covisibility_window(ids, 5, 1.0) == [3, 4]


def test_spread_evenly_takes_chunk_middles():
    assert spread_evenly(list(range(10)), 3) == [1, 5, 8]
    assert spread_evenly(list(range(16)), 16) == list(range(16))
    frames = list(range(100, 148))
    picked = spread_evenly(frames, 16)
    assert len(picked) == 16 and picked == sorted(set(picked))
    assert picked[0] == 101 and picked[-1] == 146
    with pytest.raises(ValueError):
        spread_evenly([1, 2], 3)


def test_find_targets_needs_enough_sources():
    ids = {frame: (7,) for frame in range(30)}
    ids.update({frame: (7, 8) for frame in range(30, 35)})
    config = TargetConfig(num_sources=16)
    targets, skipped = find_targets(ids, config, "seq")
    # Group (0..29): target 14, window = the 34 other frames (all show 7; (7, 8) sees 1/1).
    # Group (30..34): target 32, 2 ids; frames 0..29 show 1/2 = 0.5 >= eta, so the window is all.
    assert [t.target_frame for t in targets] == [14, 32]
    first = targets[0]
    assert first.group_frames == tuple(range(30))
    assert len(first.source_frames) == 16 and 14 not in first.source_frames
    assert first.view_frames[0] == 14
    assert first.instance_ids == (7,)
    assert skipped == []
    strict = TargetConfig(num_sources=16, covisibility=1.0)
    targets, skipped = find_targets(ids, strict, "seq")
    assert [t.target_frame for t in targets] == [14]
    assert skipped[0].target_frame == 32 and "4 co-visible" in skipped[0].reason


def test_min_sources_labels_a_group_a_few_frames_short(caplog):
    ids = {frame: (7,) for frame in range(30)}
    ids.update({frame: (7, 8) for frame in range(30, 35)})
    strict = TargetConfig(num_sources=16, covisibility=1.0)  # group 30..34: 4 co-visible frames
    with caplog.at_level("WARNING", logger="vsrd.autolabel.targets"):
        targets, skipped = find_targets(ids, strict, "seq", min_sources=4)
    assert [t.target_frame for t in targets] == [14, 32] and skipped == []
    assert targets[1].source_frames == (30, 31, 33, 34)  # every co-visible frame
    assert "only 4 co-visible source frames" in caplog.text and "min_sources=4" in caplog.text
    targets, skipped = find_targets(ids, strict, "seq", min_sources=5)  # one short of 5
    assert [t.target_frame for t in targets] == [14] and "(need 5)" in skipped[0].reason


def _spurious_id_frames():
    """Cars 7 and 8 in frames 0..29; a one-frame false positive 99 in frame 12."""
    ids = {frame: (7, 8) for frame in range(30)}
    ids[12] = (7, 8, 99)
    return ids


def test_one_frame_spurious_id_splits_the_group_in_the_released_rule():
    # eta = 0.75: frame 12's own group (7, 8, 99) sees only 2/3 of its ids anywhere else, so it
    # gets no source and no label, and the groups around it are cut at 12.
    config = TargetConfig(num_sources=8, covisibility=0.75)
    targets, skipped = find_targets(_spurious_id_frames(), config, "seq")
    assert [t.group_frames for t in targets] == [tuple(range(12)), tuple(range(13, 30))]
    assert [s.target_frame for s in skipped] == [12]
    assert "only 0 co-visible" in skipped[0].reason


def test_one_frame_spurious_id_keeps_the_group_and_its_labels(caplog):
    with caplog.at_level("WARNING", logger="vsrd.autolabel.targets"):
        targets, skipped = find_targets(
            _spurious_id_frames(), TargetConfig(num_sources=8, covisibility=0.75), "seq",
            min_track_frames=3,
        )
    assert skipped == []
    assert len(targets) == 1
    target = targets[0]
    assert target.group_frames == tuple(range(30)), "frame 12 must stay in the one group"
    assert target.instance_ids == (7, 8)
    assert target.dropped_ids == (99,)
    assert 99 not in target.instance_ids
    warning = [r for r in caplog.records if r.levelname == "WARNING"]
    assert len(warning) == 1 and "instance 99" in warning[0].getMessage()
    assert "1 frame(s) (12)" in warning[0].getMessage()


def test_drop_short_tracks_keeps_long_tracks_and_empties_frames_of_only_glitches():
    from vsrd.autolabel.targets import drop_short_tracks

    ids = {0: (5,), 1: (5, 6), 2: (6,), 3: (5,), 4: (), 5: (5,)}
    kept, dropped = drop_short_tracks(ids, 3)
    assert dropped == {6: [1, 2]}
    assert kept == {0: (5,), 1: (5,), 2: (), 3: (5,), 4: (), 5: (5,)}
    assert drop_short_tracks(ids, 1) == (ids, {})


def _flickering_car_frames():
    """Cars 7 and 8 in frames 0..29; a small car 5 whose mask flickers: missing in 9, 10 and 20."""
    ids = {frame: (5, 7, 8) for frame in range(30)}
    for frame in (9, 10, 20):
        ids[frame] = (7, 8)
    return ids


def test_fill_gaps_fills_short_gaps_only_between_visible_frames():
    from vsrd.autolabel.targets import fill_gaps

    ids = {0: (), 1: (1,), 2: (), 3: (), 4: (1,), 5: (), 6: (), 7: (), 8: (1,), 9: ()}
    filled, gaps = fill_gaps(ids, 2)
    assert filled == {0: (), 1: (1,), 2: (1,), 3: (1,), 4: (1,), 5: (), 6: (), 7: (), 8: (1,), 9: ()}
    assert gaps == {1: [2, 3]}, "a 3-frame gap stays, the track ends are not extended"
    assert fill_gaps(ids, 0) == (ids, {})


def test_a_flickering_small_car_splits_the_group_in_the_released_rule():
    targets, skipped = find_targets(_flickering_car_frames(), TargetConfig(num_sources=8), "seq")
    assert len(targets) + len(skipped) == 5, "groups 0-8, 9-10, 11-19, 20, 21-29"
    assert all(len(t.group_frames) <= 10 for t in targets)


def test_a_flickering_small_car_keeps_one_group_with_gaps_filled(caplog):
    with caplog.at_level("WARNING", logger="vsrd.autolabel.targets"):
        targets, skipped = find_targets(_flickering_car_frames(), TargetConfig(num_sources=8),
                                        "seq", max_mask_gap=2)
    assert skipped == [] and len(targets) == 1
    target = targets[0]
    assert target.group_frames == tuple(range(30))
    assert target.instance_ids == (5, 7, 8), "the flickering car is labeled too"
    assert target.gap_filled_ids == (5,) and target.dropped_ids == ()
    assert target.target_frame == 14
    assert set(target.source_frames) <= set(range(30)) - {14}
    warning = [r.getMessage() for r in caplog.records if r.levelname == "WARNING"]
    assert len(warning) == 1 and "instance 5" in warning[0] and "(9, 10, 20)" in warning[0]


def test_the_target_frame_is_one_where_every_key_id_has_a_mask():
    ids = _flickering_car_frames()
    ids[14] = ids[13] = (7, 8)  # the middle frames lose car 5
    targets, _ = find_targets(ids, TargetConfig(num_sources=8), "seq", max_mask_gap=2)
    assert [t.target_frame for t in targets] == [15], "nearest the middle (14) with car 5's mask"
    assert targets[0].instance_ids == (5, 7, 8)


def test_spurious_id_and_flicker_together_keep_the_group():
    ids = _flickering_car_frames()
    ids[12] = (5, 7, 8, 99)
    targets, skipped = find_targets(ids, TargetConfig(num_sources=8, covisibility=0.75), "seq",
                                    min_track_frames=3, max_mask_gap=2)
    assert skipped == [] and [t.group_frames for t in targets] == [tuple(range(30))]
    assert targets[0].dropped_ids == (99,) and targets[0].gap_filled_ids == (5,)


def test_a_key_id_without_a_mask_in_its_group_is_dropped_and_logged(caplog):
    # car 6 ends at frame 13, car 8 has no mask in frame 14 only, car 9 starts at frame 15
    ids = {frame: (6, 7, 8) for frame in range(14)}
    ids[14] = (7,)
    for frame in range(15, 30):
        ids[frame] = (7, 8, 9)
    with caplog.at_level("WARNING", logger="vsrd.autolabel.targets"):
        targets, _ = find_targets(ids, TargetConfig(num_sources=8, covisibility=0.5), "seq",
                                  max_mask_gap=2)
    lone = [t for t in targets if t.group_frames == (14,)]
    assert len(lone) == 1, "frame 14's key (7, 8) differs from both neighbours"
    assert lone[0].instance_ids == (7,) and lone[0].dropped_ids == (8,)
    assert any("lacks 8" in r.getMessage() for r in caplog.records if r.levelname == "WARNING")

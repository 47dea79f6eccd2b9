"""Target-frame track fill (``RobustConfig.track_fill_window``): a car with no mask of its own in
the target frame (merged into a neighbour's id there) but masks in the source frames around it
is labeled anyway, from its own views, with the target view unknown for it. The box scene has
no 3D ground truth on disk: labeling reads masks and poses only; the true boxes below come from
the scene's definition and only evaluate."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
import torch
from PIL import Image

import box_scene as scene
from box_scene import one_thread  # noqa: F401  (autouse fixture)
from vsrd.autolabel.config import (
    RobustConfig,
    TargetConfig,
    fast_preset,
    paper_preset,
    robust_preset,
)
from vsrd.autolabel.loop import match_target_view, with_track_fill
from vsrd.autolabel.run import label_path, label_sequence, plan_targets, target_record_path
from vsrd.autolabel.targets import find_targets, track_fill_ids
from vsrd.autolabel.views import load_views
from vsrd.data.kitti360 import read_kitti360
from vsrd.data.kitti_labels import read_kitti_labels

MERGED_FRAMES = (8, 9, 10)
"""Frames where car 3's pixels carry car 8's id (a merged neighbour), the target 9 among them."""


@pytest.fixture(scope="module")
def merged_scene(tmp_path_factory):
    root = scene.write_box_scene(tmp_path_factory.mktemp("track_fill"))
    masks = root / "data_2d_semantics" / "train" / scene.SEQUENCE / "image_00" / "instance"
    for frame in MERGED_FRAMES:
        path = masks / f"{frame:010d}.png"
        values = np.array(Image.open(path))
        values[values == 26 * 1000 + 3] = 26 * 1000 + 8
        Image.fromarray(values).save(path)
    return read_kitti360(root, scene.SEQUENCE)


def _config(window: int, steps: int = 150):
    """The box scene's settings with the fast loop's parts (mask start), static world."""
    base = scene.scene_config()
    fast = fast_preset()
    config = dataclasses.replace(base, fast=fast.fast, losses=fast.losses,
                                 robust=RobustConfig(track_fill_window=window,
                                                     track_fill_min_views=2))
    return config.with_steps(steps)


def _true_box_in_target(car_id: int, frame: int):
    car = next(c for c in scene.CARS if c[0] == car_id)
    return scene.car_in_camera(car, frame)


def test_track_fill_ids_need_masks_on_both_sides_and_enough_views():
    visible = {f: (1, 2) for f in range(10)}
    for f in (4, 5, 6):
        visible[f] = (1,)
    sources = (0, 2, 3, 7, 8, 9)
    assert track_fill_ids(visible, 5, sources, window=2, min_views=4) == (2,)
    assert track_fill_ids(visible, 5, sources, window=1, min_views=4) == (), "nearest 2 away"
    assert track_fill_ids(visible, 5, sources, window=2, min_views=7) == ()
    assert track_fill_ids(visible, 5, (0, 2, 3), window=2, min_views=1) == (), "one side only"
    assert track_fill_ids(visible, 5, sources, window=0, min_views=1) == ()


def test_track_fill_any_frame_brackets_with_the_targets_neighbours_not_only_its_sources():
    """Sources spread 4 frames apart (0, 4, 8, 12): car 2, without a mask in target frame 6
    only, has its nearest source masks 2 frames away; within a window of 1 only the target's
    neighbours 5 and 7 hold it, which are not sources."""
    visible = {f: (1, 2) for f in range(13)}
    visible[6] = (1,)
    sources = (0, 4, 8, 12)
    assert track_fill_ids(visible, 6, sources, window=1, min_views=3) == ()
    assert track_fill_ids(visible, 6, sources, window=1, min_views=3, any_frame=True) == (2,)
    # Still a mask on both sides: with frame 7 gone too, nothing after within the window.
    visible[7] = (1,)
    assert track_fill_ids(visible, 6, sources, window=1, min_views=3, any_frame=True) == ()
    # And still min_views counted over the sources.
    visible[7] = (1, 2)
    assert track_fill_ids(visible, 6, sources, window=1, min_views=5, any_frame=True) == ()


def test_a_key_id_without_a_target_mask_is_filled_not_dropped(caplog):
    """The targets test's scenario (car 8 missing in frame 14 only): with the fill car 8 is an
    instance of the lone target 14, listed as track-filled, not dropped, and logged."""
    ids = {frame: (6, 7, 8) for frame in range(14)}
    ids[14] = (7,)
    for frame in range(15, 30):
        ids[frame] = (7, 8, 9)
    config = TargetConfig(num_sources=8, covisibility=0.5)
    with caplog.at_level("WARNING", logger="vsrd.autolabel.targets"):
        targets, _ = find_targets(ids, config, "seq", max_mask_gap=2, track_fill_window=4,
                                  track_fill_min_views=2)
    (lone,) = [t for t in targets if t.group_frames == (14,)]
    assert lone.instance_ids == (7, 8) and lone.track_filled_ids == (8,)
    assert lone.dropped_ids == ()
    assert any("track_fill_window=4" in r.getMessage() and "8" in r.getMessage()
               for r in caplog.records if r.levelname == "WARNING")
    unchanged, _ = find_targets(ids, config, "seq", max_mask_gap=2)
    assert [t.group_frames for t in unchanged] == [t.group_frames for t in targets]
    assert [t.source_frames for t in unchanged] == [t.source_frames for t in targets]


def test_track_fill_is_off_in_paper_and_fast_and_on_in_robust():
    assert paper_preset().robust.track_fill_window == 0
    assert fast_preset().robust.track_fill_window == 0
    assert robust_preset().robust.track_fill_window > 0


def test_filled_views_start_from_the_track_and_leave_the_target_view_unknown(merged_scene):
    config = _config(window=4)
    (target,) = [t for t in plan_targets(merged_scene, config)[0] if t.target_frame == 9]
    assert target.track_filled_ids == (26003,) and target.instance_ids == (26003, 26008)
    views = load_views(merged_scene, target, target.view_frames, config.targets)
    assert not bool(views.mask_visible[0, 0]) and bool(views.mask_visible[0, 1])
    filled_views, filled = with_track_fill(views, config)
    assert filled.tolist() == [True, False]
    assert filled_views.unknown[0].tolist() == [True, False]
    assert not bool(filled_views.unknown[1:].any())
    assert torch.equal(filled_views.mask_visible, views.mask_visible), "no loss reads the start"
    # The start box lies between car 3's nearest mask boxes before and after frame 9.
    frames = torch.tensor(views.frames)
    before = int(torch.nonzero((frames < 9) & views.mask_visible[:, 0])[-1])
    after = int(torch.nonzero((frames > 9) & views.mask_visible[:, 0])[0])
    start = filled_views.mask_boxes[0, 0]
    low = torch.minimum(views.mask_boxes[before, 0], views.mask_boxes[after, 0])
    high = torch.maximum(views.mask_boxes[before, 0], views.mask_boxes[after, 0])
    assert bool(((start >= low - 1e-4) & (start <= high + 1e-4)).all())
    off, none = with_track_fill(views, _config(window=0))
    assert off is views and none is None


def test_match_target_view_keeps_the_filled_columns():
    boxes = torch.tensor([[0.0, 0, 10, 10], [50.0, 0, 60, 10], [100.0, 0, 110, 10]])
    masks = torch.tensor([[100.0, 0, 110, 10], [50.0, 0, 60, 10], [0.0, 0, 10, 10]])
    assert match_target_view(boxes, masks, None).tolist() == [2, 1, 0]
    # Column 0 has no target mask (its "box" is a start guess equal to box 2's place): box 0
    # keeps column 0; boxes 1 and 2 are matched among columns 1 and 2.
    fixed = torch.tensor([True, False, False])
    assert match_target_view(boxes, masks, fixed).tolist() == [0, 1, 2]


def test_a_car_merged_in_the_target_frame_gets_a_label(merged_scene, tmp_path):
    """Without the fill frame 9 (target of the group 8-10) labels car 8 only; with it car 3 gets
    a label too, near its true box (BEV IoU 0.79 when written), flagged in the record; car 8's
    box stays right."""
    off = tmp_path / "off"
    label_sequence(merged_scene, off, _config(window=0, steps=2), progress=False)
    record = json.loads(target_record_path(off, scene.SEQUENCE, 9).read_text())
    assert [b["instance_id"] for b in record["boxes"]] == [26008]
    assert len(read_kitti_labels(label_path(off, scene.SEQUENCE, 9))) == 1

    on = tmp_path / "on"
    label_sequence(merged_scene, on, _config(window=4), progress=False)
    record = json.loads(target_record_path(on, scene.SEQUENCE, 9).read_text())
    assert record["track_filled_ids"] == [26003] and record["dropped_ids"] == []
    assert "track_outlier_views" not in record
    boxes = {b["instance_id"]: b for b in record["boxes"]}
    assert sorted(boxes) == [26003, 26008]
    assert len(read_kitti_labels(label_path(on, scene.SEQUENCE, 9))) == 2
    for car_id in (26003, 26008):
        centre, size, yaw = _true_box_in_target(car_id - 26000, 9)
        box = boxes[car_id]
        iou = scene.bev_iou(np.array(box["centre_camera"]), np.array(box["size_lhw"]),
                            box["yaw_camera"], centre, size, yaw)
        assert iou > 0.5, (car_id, iou)


def test_track_fill_runs_with_the_motion_model(merged_scene, tmp_path):
    """With the motion model on (as in ``robust``) the filled car's start goes through the
    motion decision too; it gets a static or moving box and a label in the target frame."""
    config = dataclasses.replace(_config(window=4, steps=3), motion=robust_preset().motion)
    label_sequence(merged_scene, tmp_path, config, progress=False)
    record = json.loads(target_record_path(tmp_path, scene.SEQUENCE, 9).read_text())
    assert record["track_filled_ids"] == [26003]
    assert sorted(b["instance_id"] for b in record["boxes"]) == [26003, 26008]
    assert all(np.isfinite(b["centre"]).all() for b in record["boxes"])

"""The robust pieces inside the one loop and the route: a missing mask does not move a box, a
one-frame spurious id keeps its group's labels, the confidence and records carry what they say."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
import torch
from PIL import Image

import box_scene as scene
from box_scene import one_thread  # noqa: F401  (autouse fixture)
from vsrd.autolabel.config import RobustConfig, fast_preset
from vsrd.autolabel.rays import stack_instance_sdfs
from vsrd.autolabel.run import label_path, label_sequence, plan_targets, target_record_path
from vsrd.autolabel.views import load_views
from vsrd.data.kitti360 import read_kitti360
from vsrd.data.kitti_labels import read_kitti_labels

ROBUST = RobustConfig(missing_mask_unknown=True)


@pytest.fixture(scope="module")
def box_scene(tmp_path_factory):
    root = scene.write_box_scene(tmp_path_factory.mktemp("robust_boxes"))
    return root, read_kitti360(root, scene.SEQUENCE)


def _config(robust: RobustConfig):
    return dataclasses.replace(scene.scene_config().with_steps(30), robust=robust)


def _silhouette_gradient(views, view: int, config, true_mask_views):
    """Gradient (norm over the box parameters) of the silhouette loss of 256 rays drawn where
    the car's mask *was* in ``view`` (from ``true_mask_views``), targets from ``views``."""
    from vsrd.autolabel.components import RENDERERS, mask_start
    from vsrd.autolabel.loop import build_scene, loss_terms, project_for_masks, step_schedule
    from vsrd.autolabel.components import static_boxes
    from vsrd.autolabel.rays import RayBatch, rays_in_frame, soft_mask

    torch.manual_seed(0)
    fast = dataclasses.replace(config, fast=fast_preset().fast)
    scene_ = build_scene(mask_start(true_mask_views, fast), config)
    inside = torch.nonzero(true_mask_views.instance_sdfs[view, 0] < 0)
    rows = inside[torch.randperm(len(inside), generator=torch.Generator().manual_seed(0))[:256]]
    pixels = torch.stack([rows[:, 1], rows[:, 0]], dim=-1).float()
    ray_views = torch.full((len(rows),), view, dtype=torch.long)
    targets = soft_mask(views.instance_sdfs[ray_views, :, rows[:, 0], rows[:, 1]],
                        config.rays.soft_mask_temperature)
    batch = RayBatch(ray_views, pixels, targets)
    schedule = step_schedule(0, config)
    origins, directions = rays_in_frame(torch.linalg.inv(views.aligned_to_view), views.intrinsics,
                                        batch.views, batch.pixels)
    rendered = RENDERERS["dense"](scene_, origins, directions, schedule, config,
                                  torch.Generator().manual_seed(0))
    projected, _ = project_for_masks(static_boxes(scene_, views), views, config)
    terms = loss_terms(projected, views, torch.arange(1), rendered, batch, schedule, config)
    terms["silhouette"].backward()
    return float(torch.cat([p.grad.flatten() for p in scene_.boxes.parameters()]).norm())


def _one_car_views(sequence, config):
    (target,), _ = plan_targets(sequence, config)
    one = dataclasses.replace(target, instance_ids=target.instance_ids[:1])
    return load_views(sequence, one, one.view_frames, config.targets)


def _without_mask(views, view: int):
    """The views with the car's mask removed from ``view`` (a missed detection)."""
    visible = views.mask_visible.clone()
    visible[view, 0] = False
    boxes = views.mask_boxes.clone()
    boxes[view, 0] = 0
    sdfs = views.instance_sdfs.clone()
    sdfs[view, 0] = stack_instance_sdfs([{}], (0,), views.image_size)[0, 0]
    return dataclasses.replace(views, mask_visible=visible, mask_boxes=boxes, instance_sdfs=sdfs)


def _view_where(views, near_border: bool, margin: float = 20.0) -> int:
    width, height = views.image_size
    for view in range(1, len(views.frames)):
        x1, y1, x2, y2 = views.mask_boxes[view, 0].tolist()
        touches = x1 < margin or y1 < margin or x2 > width - 1 - margin or y2 > height - 1 - margin
        if views.mask_visible[view, 0] and touches == near_border:
            return view
    pytest.skip("no such view in this scene")


def test_a_missing_mask_in_one_view_does_not_move_the_box(box_scene):
    """A car missed in one view near the border: as background (released rule) its rays there
    pull the box; as unknown they give the box no gradient at all."""
    _, sequence = box_scene
    config = _config(ROBUST)
    views = _one_car_views(sequence, config)
    view = _view_where(views, near_border=True)
    damaged = _without_mask(views, view)
    plain = _silhouette_gradient(damaged, view, dataclasses.replace(config, robust=RobustConfig()),
                                 views)
    robust = _silhouette_gradient(damaged, view, config, views)
    assert plain > 1e-3
    assert robust == 0.0


def test_a_missing_mask_where_the_car_would_be_seen_stays_evidence(box_scene):
    """Well inside the image and unoccluded, a missing mask says the car is not there."""
    _, sequence = box_scene
    config = _config(dataclasses.replace(ROBUST, inside_margin_px=5.0))
    views = _one_car_views(sequence, config)
    view = _view_where(views, near_border=False, margin=5.0)
    damaged = _without_mask(views, view)
    assert _silhouette_gradient(damaged, view, config, views) > 1e-3


def test_one_frame_spurious_id_keeps_the_groups_labels(tmp_path):
    root = scene.write_box_scene(tmp_path / "kitti360")
    masks = root / "data_2d_semantics" / "train" / scene.SEQUENCE / "image_00" / "instance"
    frame_5 = masks / f"{5:010d}.png"
    values = np.array(Image.open(frame_5))
    values[5:25, 5:40] = 26 * 1000 + 99  # a one-frame false positive blob
    Image.fromarray(values).save(frame_5)
    sequence = read_kitti360(root, scene.SEQUENCE)
    released = dataclasses.replace(scene.scene_config().with_steps(2))
    targets, _ = plan_targets(sequence, released)
    assert all(len(t.group_frames) < 20 for t in targets), "the released rule splits the group"
    config = dataclasses.replace(released, robust=RobustConfig(min_track_frames=3))
    out = tmp_path / "out"
    summary = label_sequence(sequence, out, config, progress=False)
    assert summary.targets == 1 and summary.skipped == []
    record = json.loads(target_record_path(out, scene.SEQUENCE, 9).read_text())
    assert record["group_frames"] == list(range(20))
    assert record["dropped_ids"] == [26099]
    labels = read_kitti_labels(label_path(out, scene.SEQUENCE, 5))
    assert len(labels) == 2, "frame 5 keeps both cars' labels"


def test_a_flickering_mask_keeps_the_groups_labels(tmp_path):
    """Car 3's mask missing in frames 9 and 10 (the middle): with gaps filled, one group, the
    target moves to frame 8 (both masks), and frames 9 and 10 keep both cars' labels."""
    root = scene.write_box_scene(tmp_path / "kitti360")
    masks = root / "data_2d_semantics" / "train" / scene.SEQUENCE / "image_00" / "instance"
    for frame in (9, 10):
        path = masks / f"{frame:010d}.png"
        values = np.array(Image.open(path))
        values[values == 26 * 1000 + 3] = 7000
        Image.fromarray(values).save(path)
    sequence = read_kitti360(root, scene.SEQUENCE)
    released = dataclasses.replace(scene.scene_config().with_steps(2))
    targets, _ = plan_targets(sequence, released)
    assert all(len(t.group_frames) < 20 for t in targets), "the released rule splits the group"
    config = dataclasses.replace(released, robust=RobustConfig(max_mask_gap=2))
    out = tmp_path / "out"
    summary = label_sequence(sequence, out, config, progress=False)
    assert summary.targets == 1 and summary.skipped == []
    record = json.loads(target_record_path(out, scene.SEQUENCE, 8).read_text())
    assert record["group_frames"] == list(range(20))
    assert record["gap_filled_ids"] == [26003] and record["dropped_ids"] == []
    assert sorted(box["instance_id"] for box in record["boxes"]) == [26003, 26008]
    for frame in (9, 10):
        assert len(read_kitti_labels(label_path(out, scene.SEQUENCE, frame))) == 2


def test_view_consistency_confidence_in_the_record(box_scene, tmp_path):
    _, sequence = box_scene
    config = _config(RobustConfig(confidence="view-consistency", ground_clearance=0.2,
                                  view_weighting="cauchy", silhouette_view_weights=True,
                                  fill_under_body=True, missing_mask_unknown=True))
    label_sequence(sequence, tmp_path, config, progress=False)
    record = json.loads(target_record_path(tmp_path, scene.SEQUENCE, 9).read_text())
    for box in record["boxes"]:
        assert 0.0 <= box["confidence"] <= 1.0 and 0.0 <= box["confidence_paper"] <= 1.0
    assert any(b["confidence"] != b["confidence_paper"] for b in record["boxes"])
    scores = sorted(o.score for o in read_kitti_labels(label_path(tmp_path, scene.SEQUENCE, 9)))
    assert np.allclose(scores, sorted(b["confidence"] for b in record["boxes"]), atol=1e-6)

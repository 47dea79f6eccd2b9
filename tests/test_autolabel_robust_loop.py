"""The robust pieces inside the one loop and the route: a missing mask does not move a box, a
one-frame spurious id keeps its group's labels, the confidence and records carry what they say."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
import torch
from PIL import Image

import test_autolabel_optimize as scene
from test_autolabel_optimize import one_thread  # noqa: F401  (autouse fixture)
from vsrd.autolabel.config import RobustConfig
from vsrd.autolabel.loop import optimise_target
from vsrd.autolabel.rays import stack_instance_sdfs
from vsrd.autolabel.run import label_path, label_sequence, plan_targets, target_record_path
from vsrd.autolabel.views import load_views
from vsrd.data.kitti360 import read_kitti360
from vsrd.data.kitti_labels import read_kitti_labels
from vsrd.geometry import project_boxes

ROBUST = RobustConfig(missing_mask_unknown=True)


@pytest.fixture(scope="module")
def box_scene(tmp_path_factory):
    root = scene.write_box_scene(tmp_path_factory.mktemp("robust_boxes"))
    return root, read_kitti360(root, scene.SEQUENCE)


def _config(robust: RobustConfig):
    return dataclasses.replace(scene.scene_config().with_steps(30), robust=robust)


def _without_mask(views, view: int, column: int):
    """The views with instance ``column``'s mask removed from view ``view`` (a missed detection)."""
    visible = views.mask_visible.clone()
    visible[view, column] = False
    boxes = views.mask_boxes.clone()
    boxes[view, column] = 0
    sdfs = views.instance_sdfs.clone()
    sdfs[view, column] = stack_instance_sdfs([{}], (0,), views.image_size)[0, 0]
    return dataclasses.replace(views, mask_visible=visible, mask_boxes=boxes, instance_sdfs=sdfs)


def _border_view(views, column: int) -> int:
    """A source view where the instance's mask touches the image border (so a missing mask
    there is a plausible miss, not evidence of absence)."""
    width, height = views.image_size
    for view in range(1, len(views.frames)):
        x1, y1, x2, y2 = views.mask_boxes[view, column].tolist()
        if views.mask_visible[view, column] and (x1 < 20 or x2 > width - 21 or y2 > height - 21):
            return view
    pytest.skip("no view with the car near the border in this scene")


def test_a_missing_mask_in_one_view_does_not_move_the_box(box_scene):
    _, sequence = box_scene
    config = _config(ROBUST)
    (target,), _ = plan_targets(sequence, config)
    views = load_views(sequence, target, target.view_frames, config.targets)
    column = 0
    view = _border_view(views, column)
    damaged = _without_mask(views, view, column)
    full = optimise_target(views, config)
    robust = optimise_target(damaged, config)
    plain = optimise_target(damaged, dataclasses.replace(config, robust=RobustConfig()))
    moved = lambda result: float(np.abs(result.centre - full.centre).max())  # noqa: E731
    # Same rays, same seed: the unknown silhouette leaves the fit as it was with the mask, up
    # to the projection term of that one view (< 1 cm); as background it pulls the box.
    assert moved(robust) < 0.5 * moved(plain)
    assert moved(robust) < 0.05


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

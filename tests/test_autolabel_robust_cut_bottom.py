"""The start of a car whose target-view mask bottom is cut (``RobustConfig.cut_bottom_start_views``):
from its other views' single-view estimates, not from the cut target mask. The box scene has
no 3D ground truth on disk; the true centres come from its definition and only evaluate."""

from __future__ import annotations

import dataclasses

import torch

import box_scene
from box_scene import one_thread, scene  # noqa: F401  (fixtures)
from vsrd.autolabel.components import cut_bottom_start, mask_start
from vsrd.autolabel.config import RobustConfig, fast_preset, robust_preset
from vsrd.autolabel.views import load_views


def _config(views: int):
    fast = fast_preset()
    base = dataclasses.replace(box_scene.scene_config(), fast=fast.fast, losses=fast.losses)
    return dataclasses.replace(base, robust=RobustConfig(cut_bottom_start_views=views))


def _cut_target_bottom(views, column: int):
    """Views whose target-view mask of ``column`` lost its lower 60 % to a nearer car (flagged)."""
    boxes = views.mask_boxes.clone()
    x1, y1, x2, y2 = boxes[0, column].tolist()
    boxes[0, column, 3] = y1 + 0.4 * (y2 - y1)
    cuts = torch.zeros(boxes.shape, dtype=torch.bool)
    cuts[0, column, 3] = True
    return dataclasses.replace(views, mask_boxes=boxes, mask_edge_cuts=cuts)


def _distance_to_truth(centre, target) -> list[float]:
    truth = [box_scene.car_in_camera(car, target.target_frame)[0] for car in box_scene.CARS]
    return [float(torch.linalg.vector_norm(centre[n, [0, 2]] - torch.as_tensor(truth[n])[[0, 2]].to(centre)))
            for n in range(centre.shape[0])]


def test_a_cut_bottom_starts_from_the_other_views(scene):
    sequence, _, targets = scene
    target = next(t for t in targets if t.instance_ids == (26003, 26008))
    views = _cut_target_bottom(
        load_views(sequence, target, target.view_frames, _config(0).targets, with_sdfs=False), 0)
    without = _config(0)
    plain = mask_start(dataclasses.replace(views, mask_edge_cuts=None), without)
    cut = mask_start(views, _config(4))
    off = mask_start(views, without)
    assert torch.equal(off[0], plain[0]), "off: the cut flags change nothing"
    before, after = _distance_to_truth(plain[0], target), _distance_to_truth(cut[0], target)
    assert before[0] > 1.0 and after[0] < 0.4, (before, after)  # 1.2 m and 0.2 m here
    assert torch.equal(cut[0][1], plain[0][1]), "the uncut car keeps its start"


def test_no_cut_bottom_leaves_the_start(scene):
    sequence, _, targets = scene
    target = next(t for t in targets if t.instance_ids == (26003, 26008))
    config = _config(4)
    views = load_views(sequence, target, target.view_frames, config.targets, with_sdfs=False)
    views = dataclasses.replace(views, mask_edge_cuts=torch.zeros(views.mask_boxes.shape, dtype=torch.bool))
    centre = torch.zeros(len(views.instance_ids), 3)
    assert cut_bottom_start(centre, views, config) is centre


def test_cut_bottom_start_is_off_outside_robust():
    assert RobustConfig().cut_bottom_start_views == 0
    assert fast_preset().robust.cut_bottom_start_views == 0
    assert robust_preset().robust.cut_bottom_start_views in (0, 4)

"""Pieces of a mask split by a thin occluder (``RobustConfig.mask_piece_fraction``): with the
option the refined mask keeps every piece of at least that fraction of the largest piece's area,
so a car behind a pole keeps a mask box over its whole width, and its fitted box its length;
off (the released code), only the largest piece is kept. The box scene's true cars come from its
definition and only evaluate."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from PIL import Image

import box_scene
from box_scene import one_thread  # noqa: F401  (fixture)
from vsrd.autolabel.config import RobustConfig, fast_preset, paper_preset, robust_preset
from vsrd.autolabel.run import optimise_and_score
from vsrd.autolabel.targets import find_targets, refine_mask, visible_ids_by_frame
from vsrd.autolabel.views import RefinedMasks, load_views
from vsrd.data.kitti360 import read_kitti360

CAR = 26003
POLE_PX = 3


def test_refine_mask_keeps_the_pieces_of_a_split_mask_and_drops_specks():
    mask = np.zeros((30, 60), bool)
    mask[5:20, 5:25] = True  # left piece, 300 px
    mask[5:20, 28:50] = True  # right piece, 330 px, behind a 3-px pole gap
    mask[25:27, 55:57] = True  # a speck, 4 px
    largest = refine_mask(mask)
    assert largest[10, 40] and not largest[10, 10], "off: the largest piece only"
    pieces = refine_mask(mask, min_piece_fraction=0.2)
    assert pieces[10, 10] and pieces[10, 40], "both pieces kept"
    assert not pieces[26, 56], "a speck below the fraction is dropped"
    assert not pieces[10, 26], "the gap is not filled"
    assert refine_mask(mask, min_piece_fraction=0.95).sum() == largest.sum()


@pytest.fixture(scope="module")
def pole_scene(tmp_path_factory):
    """The box scene with a 3-px pole painted over the middle of car 3's mask in every frame."""
    root = box_scene.write_box_scene(tmp_path_factory.mktemp("pole"))
    folder = root / "data_2d_semantics" / "train" / box_scene.SEQUENCE / "image_00" / "instance"
    for path in sorted(folder.glob("*.png")):
        instance = np.array(Image.open(path))
        columns = np.flatnonzero((instance == CAR).any(axis=0))
        if columns.size > 20:
            middle = (columns[0] + columns[-1]) // 2
            pole = instance[:, middle - 1:middle - 1 + POLE_PX]
            pole[pole == CAR] = 7000
        Image.fromarray(instance).save(path)
    sequence = read_kitti360(root, box_scene.SEQUENCE)
    config = box_scene.scene_config()
    targets, _ = find_targets(visible_ids_by_frame(sequence, config.targets), config.targets,
                              sequence.name)
    target = next(t for t in targets if CAR in t.instance_ids)
    return sequence, config, target


def test_a_car_behind_a_pole_keeps_its_whole_mask_box(pole_scene):
    sequence, config, target = pole_scene
    column = target.instance_ids.index(CAR)
    widths = {}
    for fraction in (0.0, 0.2):
        masks = RefinedMasks(sequence, config.targets.class_name, fraction)
        views = load_views(sequence, target, target.view_frames, config.targets,
                           with_sdfs=False, masks=masks)
        box = views.mask_boxes[:, column]
        widths[fraction] = (box[:, 2] - box[:, 0] + 1)[views.mask_visible[:, column]]
    assert bool((widths[0.2] > 1.8 * widths[0.0]).all()), "off: about half the car's width"


def _fit(sequence, config, target, fraction):
    """BEV IoU with the true car 3 and length error (m) of its box, fast preset's start and
    losses (the aligned frame is the target camera here: the scene's cameras have no pitch)."""
    fast = fast_preset()
    config = dataclasses.replace(config, fast=fast.fast, losses=fast.losses,
                                 robust=RobustConfig(mask_piece_fraction=fraction))
    boxes = optimise_and_score(sequence, target, config).boxes
    n = boxes.instance_ids.index(CAR)
    centre, size, yaw = box_scene.car_in_camera(box_scene.CARS[0], target.target_frame)
    iou = box_scene.bev_iou(boxes.centre[n], boxes.size[n], boxes.yaw[n], centre, size, yaw)
    return iou, abs(float(boxes.size[n][0]) - float(size[0]))


def test_a_car_behind_a_pole_is_fitted_at_its_length_with_its_pieces_kept(pole_scene):
    sequence, config, target = pole_scene
    (iou_off, length_off), (iou_on, length_on) = (_fit(sequence, config, target, f)
                                                  for f in (0.0, 0.2))
    assert iou_on > 0.5 and length_on < 0.3, (iou_on, length_on)
    assert iou_off < 0.3 and length_off > 0.4, "off: fitted to the larger piece (short, off)"


def test_mask_pieces_are_on_in_robust_only():
    assert RobustConfig().mask_piece_fraction == 0.0
    for preset in (paper_preset, fast_preset):
        assert preset().robust.mask_piece_fraction == 0.0
    assert robust_preset().robust.mask_piece_fraction == 0.2

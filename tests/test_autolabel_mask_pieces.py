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
from vsrd.autolabel.targets import UprightPieces, find_targets, refine_mask, visible_ids_by_frame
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


def _paint_pole(root, at: float) -> None:
    """Paint a 3-px pole over car 3's mask in every frame, ``at`` (0..1) along its width."""
    folder = root / "data_2d_semantics" / "train" / box_scene.SEQUENCE / "image_00" / "instance"
    for path in sorted(folder.glob("*.png")):
        instance = np.array(Image.open(path))
        columns = np.flatnonzero((instance == CAR).any(axis=0))
        if columns.size > 20:
            column = int(round(columns[0] + at * (columns[-1] - columns[0])))
            pole = instance[:, column - 1:column - 1 + POLE_PX]
            pole[pole == CAR] = 7000
        Image.fromarray(instance).save(path)


def test_upright_pieces_are_the_cars_own_end_not_slivers_or_high_pieces():
    """``UprightPieces``: below ``mask_piece_fraction``, the end of a car behind a trunk (a
    vertical slice down to the wheels) is kept; a neighbour's thin sliver, a piece ending high
    above the car's bottom and a piece under the area floor are dropped, each by its own rule."""
    mask = np.zeros((40, 90), bool)
    mask[10:30, 20:60] = True  # the largest piece: rows 10-29 (20 rows)
    mask[16:30, 5:15] = True  # the car's end behind a trunk: 14 rows down to row 29
    mask[27:30, 66:86] = True  # a sliver along the bottom: 3 rows
    mask[0:12, 62:65] = True  # a tall piece ending at row 11, 18 rows above the bottom
    end, sliver, high = (20, 8), (28, 80), (5, 63)
    rule = UprightPieces(0.02, min_height=0.35, max_rise=0.25, min_area=0)
    kept = refine_mask(mask, 0.2, rule)
    assert kept[end] and not kept[sliver] and not kept[high]
    assert refine_mask(mask, 0.2, dataclasses.replace(rule, min_height=0))[sliver], "height rule"
    assert refine_mask(mask, 0.2, dataclasses.replace(rule, max_rise=1))[high], "rise rule"
    assert not refine_mask(mask, 0.2, dataclasses.replace(rule, min_area=150))[end], "117 px < 150"
    anything = refine_mask(mask, 0.02)
    assert anything[end] and anything[sliver] and anything[high], "no shape rule: all kept"
    assert not refine_mask(mask, 0.2)[end], "off: the 0.2 fraction drops the end piece"
    big = mask.copy()
    big[0:12, 62:90] = True  # the high piece now a third of the largest's area: any shape kept
    assert refine_mask(big, 0.2, rule)[high]


@pytest.fixture(scope="module")
def pole_scene(tmp_path_factory):
    """The box scene with a 3-px pole painted over the middle of car 3's mask in every frame."""
    root = box_scene.write_box_scene(tmp_path_factory.mktemp("pole"))
    _paint_pole(root, 0.5)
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


def test_robust_keeps_the_small_end_piece_a_trunk_cuts_off(tmp_path):
    """A trunk in front of one end of a car cuts off a piece of a few percent of the mask (the
    second street's parked cars behind its trees: 2-20 % of the largest piece); ``robust``'s
    upright-piece rule keeps it, so the mask box spans the whole car, where the 0.2 fraction
    alone drops it (and put the fitted box a metre deep on that street:
    bench/autolabel_robust.md)."""
    whole = read_kitti360(box_scene.write_box_scene(tmp_path / "whole"), box_scene.SEQUENCE)
    config = box_scene.scene_config()
    frames = [f for f in whole.frame_indices if CAR in whole.instances(f, config.targets.class_name)]
    widths_whole = {f: np.ptp(np.flatnonzero(whole.instances(f, config.targets.class_name)[CAR].mask.any(0)))
                    for f in frames}
    root = box_scene.write_box_scene(tmp_path / "cut")  # its own folder: reads are cached by path
    _paint_pole(root, 0.15)
    cut = read_kitti360(root, box_scene.SEQUENCE)
    fifth = RefinedMasks(cut, config.targets.class_name, 0.2)
    upright = RefinedMasks.of_config(cut, dataclasses.replace(config, robust=robust_preset().robust))
    whole_width = [f for f in frames if np.ptp(upright(f)[CAR].box2d[::2]) >= widths_whole[f] - 1]
    # Near frames: the piece is over the area floor and the car's near end reaches its bottom.
    assert len(whole_width) >= 5, whole_width
    assert all(np.ptp(fifth(f)[CAR].box2d[::2]) < 0.9 * widths_whole[f] for f in whole_width)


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
    assert RobustConfig().mask_upright_piece_fraction == 0.0
    for preset in (paper_preset, fast_preset):
        assert preset().robust.mask_upright_piece_fraction == 0.0
    robust = robust_preset().robust
    assert (robust.mask_upright_piece_fraction, robust.mask_upright_piece_min_height,
            robust.mask_upright_piece_max_rise, robust.mask_upright_piece_min_area) == (0.02, 0.35, 0.25, 100)

"""The sequence report end to end on the hand-made example scene, and `vsrd visualize`."""

import json
import shutil

import numpy as np
import pytest
from PIL import Image

import kitti360_fixture as fixture
from vsrd.cli import main
from vsrd.data.kitti_labels import kitti_object_from_box, write_kitti_labels
from vsrd.data.sequence import DataError
from vsrd.report.bev import BevStyle
from vsrd.report.build import ReportConfig, build_report, spread
from vsrd.report.diagnostics import DiagnosticsStyle
from vsrd.report.example import write_example
from vsrd.report.animation import AnimationConfig
from vsrd.report.html import referenced_files
from vsrd.report.overlay import OverlayStyle
from vsrd.report.masks import MaskRenderConfig

WIDTH, HEIGHT = 176, 47
SMALL = ReportConfig(
    masks=MaskRenderConfig(downsample=4),
    bev=BevStyle(size_inches=(3.0, 3.0), dpi=50),
    diagnostics=DiagnosticsStyle(size_inches=(4.0, 2.0), dpi=50),
)


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    return write_example(tmp_path_factory.mktemp("scene"), WIDTH, HEIGHT, frames=8)


def _sizes(page_path):
    page = page_path.read_text()
    return {link: Image.open(page_path.parent / link).size for link in referenced_files(page)}


def test_report_pictures_exist_and_have_their_sizes(scene, tmp_path):
    page_path = build_report(scene.sequence, scene.labels_dir, tmp_path / "report",
                             predictions_dir=scene.predictions_dir, ground_truth=scene.ground_truth,
                             evaluation=scene.evaluation_path, config=SMALL)
    assert page_path == tmp_path / "report" / "index.html"
    sizes = _sizes(page_path)
    assert len(sizes) == 6 * len(scene.target_frames) + 1  # 4 pictures + 2 group overlays each
    assert sizes["images/sequence.webp"] == (WIDTH // 2, round(HEIGHT / 2))
    assert Image.open(page_path.parent / "images" / "sequence.webp").n_frames == 8
    stem = f"{scene.target_frames[0]:010d}"
    assert sizes[f"images/{stem}_overlay.png"] == (WIDTH, HEIGHT)
    # Target 2's group is frames 0..4: the overlays of its ends.
    assert sizes[f"images/{stem}_group_{0:010d}.png"] == (WIDTH, HEIGHT)
    assert sizes[f"images/{stem}_group_{4:010d}.png"] == (WIDTH, HEIGHT)
    assert sizes[f"images/{stem}_masks.png"] == (WIDTH // 4 * 4, 2 * (HEIGHT // 4 * 4) + 4)
    assert sizes[f"images/{stem}_bev.png"] == (150, 150)
    assert sizes[f"images/{stem}_diagnostics.png"] == (200, 100)
    page = page_path.read_text()
    assert "Car AP40" in page and "Target frame 2" in page and "Target frame 6" in page
    assert page.count('<p class="note">') == 0


def test_overlay_shows_all_three_layers(scene, tmp_path):
    page_path = build_report(scene.sequence, scene.labels_dir, tmp_path, predictions_dir=scene.predictions_dir,
                             ground_truth=scene.ground_truth, config=SMALL)
    overlay = np.asarray(Image.open(page_path.parent / f"images/{scene.target_frames[0]:010d}_overlay.png"))
    image = scene.sequence.image(scene.target_frames[0])
    changed = (overlay != image).any(axis=2)
    assert changed.sum() > 100
    for colour in ((235, 40, 40), (40, 200, 60), (40, 110, 255)):
        assert (np.abs(overlay.astype(int) - colour).sum(axis=2) < 30).any(), colour


def test_max_targets_and_labels_without_records(scene, tmp_path):
    labels_only = tmp_path / "labels_only"
    shutil.copytree(scene.labels_dir / "labels", labels_only / "labels")
    page_path = build_report(scene.sequence, labels_only, tmp_path / "out", max_targets=3, config=SMALL)
    sizes = _sizes(page_path)
    # 8 label frames spread to 3 targets (0, 4, 7): an overlay and a bird's-eye view each.
    assert sorted(sizes) == sorted(
        [f"images/{f:010d}_{kind}.png" for f in (0, 4, 7) for kind in ("overlay", "bev")] + ["images/sequence.webp"]
    )


def test_a_target_with_a_broken_image_gets_a_note_and_the_rest_is_drawn(scene, tmp_path):
    broken = tmp_path / "scene"
    shutil.copytree(scene.sequence.frames[0].image_path.parent.parent, broken)
    from dataclasses import replace

    frames = [replace(f, image_path=broken / "images" / f.image_path.name) for f in scene.sequence.frames]
    (broken / "images" / f"{scene.target_frames[0]:010d}.png").write_bytes(b"not a png")
    sequence = replace(scene.sequence, frames=frames)
    page_path = build_report(sequence, scene.labels_dir, tmp_path / "out", config=SMALL)
    page = page_path.read_text()
    # One note on the target, one on the animation (7 of 8 frames drawn).
    assert page.count('<p class="note">') == 2 and f"{scene.target_frames[0]:010d}.png" in page
    assert Image.open(page_path.parent / "images" / "sequence.webp").n_frames == 7
    assert len(_sizes(page_path)) == 6 + 1  # the other target untouched, and the animation


def test_nothing_to_show_is_an_error(scene, tmp_path):
    with pytest.raises(DataError, match="no target records and no labels"):
        build_report(scene.sequence, tmp_path / "empty", tmp_path / "out", config=SMALL)


def test_spread_keeps_the_ends_and_never_repeats():
    assert spread([1, 2, 3], None) == [1, 2, 3]
    assert spread(list(range(10)), 3) == [0, 4, 9] or spread(list(range(10)), 3) == [0, 5, 9]
    assert spread([5, 6], 10) == [5, 6] and spread([5, 6], 0) == []


def test_visualize_command_on_a_kitti360_folder(tmp_path, capsys):
    root = fixture.write_sequence(tmp_path / "kitti360")
    labels = tmp_path / "autolabel"
    for frame in fixture.FRAMES:
        centre, size, yaw = fixture.car_in_camera(frame)
        write_kitti_labels(labels / "labels" / fixture.SEQUENCE / f"{frame:010d}.txt",
                           [kitti_object_from_box(centre + [-4.0, 0, 8.0], size, yaw, (0, 0, 1, 1), 0.9)])
    evaluation = tmp_path / "evaluation.json"
    evaluation.write_text(json.dumps({"Car": {"AP40": {"3d": {"0.7": {"easy": 1.0, "hard": 2.0}}}}}))
    main(["visualize", "--root", str(root), "--sequence", fixture.SEQUENCE, "--labels", str(labels),
          "--out", str(tmp_path / "report"), "--evaluation", str(evaluation), "--max-targets", "2"])
    printed = capsys.readouterr().out.strip().splitlines()[-1]
    assert printed == str(tmp_path / "report" / "index.html")
    page = (tmp_path / "report" / "index.html").read_text()
    assert "ground truth</th><td class=\"name\">drawn" in page
    overlay = np.asarray(Image.open(tmp_path / "report" / "images" / "0000000000_overlay.png"))
    assert overlay.shape == (fixture.HEIGHT, fixture.WIDTH, 3)
    # The ground-truth box is drawn in red where the fixture's projected box says.
    x1, y1, x2, y2 = np.round(fixture.projected_box(0)).astype(int)
    red = (overlay[..., 0] > 180) & (overlay[..., 1] < 90)
    legend_rows = 45  # the legend (two layers) sits in the top-left corner, above the car
    assert y1 > legend_rows
    red[:legend_rows] = False
    rows, cols = np.nonzero(red)
    assert abs(cols.min() - x1) <= 2 and abs(cols.max() - x2) <= 2
    assert abs(rows.min() - y1) <= 2 and abs(rows.max() - y2) <= 2


def test_moving_ground_truth_is_orange_and_true_poses_place_it(scene, tmp_path):
    from dataclasses import replace

    from vsrd.data.sequence import GroundTruth

    truth = GroundTruth([replace(box, moving=True) if box.instance_id == 26001 else box
                         for box in scene.ground_truth.boxes])
    frame = scene.target_frames[0]
    name = f"images/{frame:010d}_overlay.png"
    no_boxes = tmp_path / "no boxes"  # an empty label file: one target, nothing drawn over the GT
    write_kitti_labels(no_boxes / "labels" / scene.sequence.name / f"{frame:010d}.txt", [])

    def overlay(poses):
        no_legend = replace(SMALL, overlay=OverlayStyle(legend=False), animation=AnimationConfig(enabled=False))
        page = build_report(scene.sequence, no_boxes, tmp_path / str(len(poses)), ground_truth=truth,
                            ground_truth_poses=poses, config=no_legend)
        return np.asarray(Image.open(page.parent / name)).astype(int)

    plain = overlay({})
    orange = np.abs(plain - (255, 150, 0)).sum(axis=2) < 40
    assert orange.sum() > 10
    shifted_pose = scene.sequence.frame(frame).cam_to_world.copy()
    shifted_pose[:3, 3] += [0.0, 1.0, 0.0]  # true camera 1 m to the world's +y: GT moves right
    moved = overlay({frame: shifted_pose})
    red = lambda picture: np.abs(picture - (235, 40, 40)).sum(axis=2) < 40  # noqa: E731
    assert red(plain).any() and red(moved).any()
    assert np.nonzero(red(moved))[1].mean() > np.nonzero(red(plain))[1].mean() + 2


def test_an_unreadable_record_is_skipped_with_a_note(scene, tmp_path):
    labels = tmp_path / "autolabel"
    shutil.copytree(scene.labels_dir, labels)
    broken = labels / "targets" / scene.sequence.name / f"{scene.target_frames[1]:010d}.json"
    broken.write_text('{"sequence": "x", "target_frame": 6, "boxes": [{"centre": [0, 0]}]}')
    page_path = build_report(scene.sequence, labels, tmp_path / "out", config=SMALL)
    page = page_path.read_text()
    assert "Unreadable target records" in page and broken.name in page
    assert "Target frame 2" in page and "targets shown</th><td class=\"name\">1 of 1" in page

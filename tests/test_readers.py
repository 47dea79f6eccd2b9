"""KITTI-360 and folder readers, export-gt and their errors, on the hand-written fixture."""

import json
import logging
import shutil

import numpy as np
import pytest
from PIL import Image

import kitti360_fixture as fixture
from vsrd.data.export_gt import export_ground_truth
from vsrd.data.folder import open_sequence, read_folder
from vsrd.data.kitti360 import read_kitti360, read_kitti360_ground_truth
from vsrd.data.kitti_labels import read_kitti_labels
from vsrd.data.sequence import DataError


@pytest.fixture
def root(tmp_path):
    return fixture.write_sequence(tmp_path / "kitti360")


def test_reads_frames_intrinsics_and_instances(root):
    sequence = read_kitti360(root, fixture.SEQUENCE)
    assert sequence.frame_indices == list(fixture.FRAMES)
    assert sequence.image_size == (fixture.WIDTH, fixture.HEIGHT)
    np.testing.assert_allclose(sequence.intrinsics, fixture.INTRINSICS)
    np.testing.assert_allclose(sequence.frame(2).cam_to_world, fixture.camera_to_world(2))
    instances = sequence.instances(2)
    assert list(instances) == [26 * 1000 + fixture.CAR_INSTANCE]  # road pixels (7000) are stuff
    car = instances[26005]
    assert car.class_name == "Car"
    np.testing.assert_allclose(car.box2d, np.round(fixture.projected_box(2)))
    assert sequence.image(2).shape == (fixture.HEIGHT, fixture.WIDTH, 3)


def test_ground_truth_in_camera_matches_the_written_box(root):
    ground_truth = read_kitti360_ground_truth(root, fixture.SEQUENCE)
    (box,) = ground_truth.in_camera(3, fixture.camera_to_world(3))
    centre, size, yaw = fixture.car_in_camera(3)
    np.testing.assert_allclose(box.centre, centre, atol=1e-9)
    np.testing.assert_allclose(box.size_lhw, size, atol=1e-9)
    assert box.yaw == pytest.approx(yaw)
    assert box.instance_id == 26005 and not box.moving


def test_export_gt_reads_back_equal_to_the_boxes(root, tmp_path):
    summary = export_ground_truth(root, fixture.SEQUENCE, tmp_path / "gt")
    assert summary.frames == 5 and summary.boxes == 5
    for frame in fixture.FRAMES:
        (label,) = read_kitti_labels(tmp_path / "gt" / fixture.SEQUENCE / f"{frame:010d}.txt")
        centre, size, yaw = fixture.car_in_camera(frame)
        np.testing.assert_allclose(label.centre, centre, atol=1e-5)
        np.testing.assert_allclose(label.size_lhw, size, atol=1e-5)
        assert label.rotation_y == pytest.approx(yaw, abs=1e-5)
        assert label.truncation == 0 and label.occlusion == 0 and label.score is None
        np.testing.assert_allclose(label.box2d, np.round(fixture.projected_box(frame)), atol=0.01)
    moving = json.loads((tmp_path / "gt" / fixture.SEQUENCE / "moving.json").read_text())
    assert moving == {f"{frame:010d}": [0] for frame in fixture.FRAMES}


def test_frames_without_pose_or_mask_are_skipped_and_counted(root, caplog):
    poses = root / "data_poses" / fixture.SEQUENCE / "cam0_to_world.txt"
    lines = poses.read_text().splitlines()
    poses.write_text("\n".join(lines[:-1] + [lines[-1].replace("4 ", "9 ", 1)]) + "\n")
    mask_dir = root / "data_2d_semantics" / "train" / fixture.SEQUENCE / "image_00" / "instance"
    (mask_dir / "0000000000.png").unlink()
    with caplog.at_level(logging.INFO):
        sequence = read_kitti360(root, fixture.SEQUENCE)
    assert sequence.frame_indices == [1, 2, 3]
    assert "skipped 2 without mask, 1 without pose" in caplog.text


def test_missing_calibration_names_the_file(root):
    (root / "calibration" / "perspective.txt").unlink()
    with pytest.raises(DataError, match="perspective.txt"):
        read_kitti360(root, fixture.SEQUENCE)


def test_pose_line_with_wrong_count_names_file_and_line(root):
    poses = root / "data_poses" / fixture.SEQUENCE / "cam0_to_world.txt"
    lines = poses.read_text().splitlines()
    lines[2] = " ".join(lines[2].split()[:-1])
    poses.write_text("\n".join(lines) + "\n")
    with pytest.raises(DataError, match=r"cam0_to_world.txt:3: expected a frame index and 16 numbers, found 16"):
        read_kitti360(root, fixture.SEQUENCE)


def test_nan_pose_is_rejected(root):
    poses = root / "data_poses" / fixture.SEQUENCE / "cam0_to_world.txt"
    lines = poses.read_text().splitlines()
    fields = lines[1].split()
    fields[4] = "nan"
    lines[1] = " ".join(fields)
    poses.write_text("\n".join(lines) + "\n")
    with pytest.raises(DataError, match=r"cam0_to_world.txt:2: NaN"):
        read_kitti360(root, fixture.SEQUENCE)


def test_eight_bit_instance_png_is_rejected(root):
    path = root / "data_2d_semantics" / "train" / fixture.SEQUENCE / "image_00" / "instance" / "0000000001.png"
    Image.fromarray(np.zeros((fixture.HEIGHT, fixture.WIDTH), dtype=np.uint8)).save(path)
    sequence = read_kitti360(root, fixture.SEQUENCE)
    with pytest.raises(DataError, match=r"0000000001.png: instance maps must be 16-bit"):
        sequence.instances(1)


def test_xml_without_car_is_rejected(tmp_path):
    root = fixture.write_sequence(tmp_path / "k", xml_has_car=False)
    with pytest.raises(DataError, match=r"drive_0000_sync.xml: no car"):
        read_kitti360_ground_truth(root, fixture.SEQUENCE)


def test_image_size_disagreeing_with_calibration_is_rejected(root):
    path = root / "data_2d_raw" / fixture.SEQUENCE / "image_00" / "data_rect" / "0000000002.png"
    Image.fromarray(np.zeros((50, 60, 3), dtype=np.uint8)).save(path)
    sequence = read_kitti360(root, fixture.SEQUENCE)
    with pytest.raises(DataError, match=r"0000000002.png: image is 60x50 but the calibration says 200x100"):
        sequence.image(2)


def test_an_instance_map_rewritten_in_place_is_read_anew(root):
    """The decoded maps are cached by file version, not by path alone: a map rewritten inside
    one process (a repaired track, a rerun of a generator) is not read stale."""
    import os

    path = root / "data_2d_semantics" / "train" / fixture.SEQUENCE / "image_00" / "instance" / "0000000002.png"
    sequence = read_kitti360(root, fixture.SEQUENCE)
    assert list(sequence.instances(2)) == [26005]
    ids = np.asarray(Image.open(path)).astype(np.uint16)
    Image.fromarray(np.where(ids == 26005, 26009, ids).astype(np.uint16)).save(path)
    stamp = path.stat().st_mtime_ns + 1_000_000_000  # a clock too coarse to tell the writes apart
    os.utime(path, ns=(stamp, stamp))
    assert list(read_kitti360(root, fixture.SEQUENCE).instances(2)) == [26009]


def test_corrupt_instance_png_names_the_file(root):
    path = root / "data_2d_semantics" / "train" / fixture.SEQUENCE / "image_00" / "instance" / "0000000003.png"
    path.write_bytes(b"not a png")
    sequence = read_kitti360(root, fixture.SEQUENCE)
    with pytest.raises(DataError, match=r"0000000003.png: cannot read image"):
        sequence.instances(3)


def test_labeling_reader_never_needs_the_box_xml(root):
    shutil.rmtree(root / "data_3d_bboxes")
    sequence = read_kitti360(root, fixture.SEQUENCE)
    assert len(sequence.instances(0)) == 1


def _as_folder(root, target):
    """The fixture re-laid in the plain folder layout."""
    (target / "images").mkdir(parents=True)
    (target / "instances").mkdir()
    np.savetxt(target / "intrinsics.txt", fixture.INTRINSICS)
    shutil.copy(root / "data_poses" / fixture.SEQUENCE / "cam0_to_world.txt", target / "poses.txt")
    masks = root / "data_2d_semantics" / "train" / fixture.SEQUENCE / "image_00" / "instance"
    for frame in fixture.FRAMES:
        raw = np.asarray(Image.open(masks / f"{frame:010d}.png")).astype(np.uint16)
        Image.fromarray(np.where(raw == 26005, 3, 0).astype(np.uint16)).save(target / "instances" / f"{frame:06d}.png")
        Image.fromarray(np.zeros((fixture.HEIGHT, fixture.WIDTH, 3), np.uint8)).save(target / "images" / f"{frame:06d}.png")
    return target


def test_folder_layout_reads_the_same_sequence(root, tmp_path):
    folder = _as_folder(root, tmp_path / "mine")
    sequence = read_folder(folder)
    reference = read_kitti360(root, fixture.SEQUENCE)
    assert sequence.frame_indices == reference.frame_indices
    assert sequence.image_size == reference.image_size
    assert list(sequence.instances(1)) == [3]
    assert sequence.instances(1)[3].box2d == reference.instances(1)[26005].box2d
    assert open_sequence(folder).name == "mine"
    (folder / "classes.json").write_text('{"3": "Pedestrian"}')
    assert read_folder(folder).instances(1) == {}
    assert list(read_folder(folder).instances(1, class_name=None)) == [3]


def test_folder_layout_errors_name_the_file(root, tmp_path):
    folder = _as_folder(root, tmp_path / "mine")
    (folder / "intrinsics.txt").write_text("1 2 3\n")
    with pytest.raises(DataError, match=r"intrinsics.txt: expected 9 numbers"):
        read_folder(folder)
    with pytest.raises(DataError, match="sequence folder not found"):
        read_folder(tmp_path / "absent")


def test_export_gt_uses_true_poses_where_the_recorded_ones_are_noisy(root, tmp_path):
    poses = root / "data_poses" / fixture.SEQUENCE / "cam0_to_world.txt"
    true_poses = poses.with_name("cam0_to_world_true.txt")
    true_poses.write_text(poses.read_text())
    noisy = []
    for line in poses.read_text().splitlines():
        fields = line.split()
        fields[4] = str(float(fields[4]) + 0.5)  # shift the recorded camera 0.5 m along world x
        noisy.append(" ".join(fields))
    poses.write_text("\n".join(noisy) + "\n")
    export_ground_truth(root, fixture.SEQUENCE, tmp_path / "gt")
    (label,) = read_kitti_labels(tmp_path / "gt" / fixture.SEQUENCE / "0000000002.txt")
    centre, _, _ = fixture.car_in_camera(2)
    np.testing.assert_allclose(label.centre, centre, atol=1e-5)  # the true pose, not the noisy one


def test_timestamp_falls_back_to_frame_index_at_10_hz():
    import numpy as np

    from pathlib import Path

    from vsrd.data.sequence import Frame, Sequence

    frames = [Frame(4, Path("a"), Path("b"), np.eye(4)), Frame(7, Path("a"), Path("b"), np.eye(4), timestamp=12.25)]
    sequence = Sequence("s", np.eye(3), (8, 8), frames, lambda raw: (raw, {}))
    assert sequence.timestamp(4) == 0.4
    assert sequence.timestamp(7) == 12.25

"""Whole-sequence labeling: outputs, resume, sharding, frame ranges, CLI, no 3D ground truth."""

from __future__ import annotations

import json

import numpy as np
import pytest

import test_autolabel_optimize as scene
from test_autolabel_optimize import one_thread  # noqa: F401  (autouse fixture)
from vsrd.autolabel.run import label_path, label_sequence, restrict_frames, shard_of, target_record_path
from vsrd.cli import main
from vsrd.commands.autolabel import parse_frames, parse_shard
from vsrd.data.kitti360 import read_kitti360
from vsrd.data.kitti_labels import read_kitti_labels
from vsrd.data.sequence import DataError


def _config():
    return scene.scene_config().with_steps(4)


@pytest.fixture
def root(tmp_path):
    # The written layout has no data_3d_bboxes at all: labeling must never need it.
    root = scene.write_box_scene(tmp_path / "kitti360")
    assert not (root / "data_3d_bboxes").exists()
    return root


def test_label_sequence_writes_records_and_group_labels(root, tmp_path):
    sequence = read_kitti360(root, scene.SEQUENCE)
    out = tmp_path / "out"
    summary = label_sequence(sequence, out, _config(), progress=False)
    assert (summary.targets, summary.labeled, summary.existing) == (1, 1, 0)
    record = json.loads(target_record_path(out, scene.SEQUENCE, 9).read_text())
    assert record["target_frame"] == 9 and record["group_frames"] == list(range(20))
    assert record["preset"] == "quick" and record["steps"] == 4
    assert len(record["boxes"]) == 2 and len(record["source_frames"]) == 6
    assert {b["instance_id"] for b in record["boxes"]} == {26003, 26008}
    assert all(0 <= b["confidence"] <= 1 for b in record["boxes"])
    assert np.array(record["aligned_to_camera"]).shape == (3, 3)
    assert record["loss_history"][-1]["step"] == 3
    assert json.loads((out / "config.json").read_text())["optim"]["steps"] == 4
    for frame in range(20):
        objects = read_kitti_labels(label_path(out, scene.SEQUENCE, frame))
        assert all(o.type == "Car" and o.score is not None for o in objects)
    target_labels = read_kitti_labels(label_path(out, scene.SEQUENCE, 9))
    centres = np.array(sorted(o.centre for o in target_labels))
    expected = np.array(sorted(tuple(b["centre_camera"]) for b in record["boxes"]))
    assert centres.shape == expected.shape and np.allclose(centres, expected, atol=1e-5)
    # Static world: a box's world position is the same whichever frame it was written in.
    later = read_kitti_labels(label_path(out, scene.SEQUENCE, 15))
    shift = scene.FRAME_STEP * (15 - 9)
    zs_target = sorted(o.location[2] for o in target_labels)
    zs_later = sorted(o.location[2] + shift for o in later)
    assert np.allclose(zs_target[: len(zs_later)], zs_later[: len(zs_target)], atol=1e-4)


def test_rerun_skips_finished_targets(root, tmp_path):
    sequence = read_kitti360(root, scene.SEQUENCE)
    out = tmp_path / "out"
    label_sequence(sequence, out, _config(), progress=False)
    path = target_record_path(out, scene.SEQUENCE, 9)
    before = path.read_text()
    summary = label_sequence(sequence, out, _config(), progress=False)
    assert (summary.labeled, summary.existing) == (0, 1)
    assert path.read_text() == before


def test_shards_split_targets_by_index():
    assert shard_of(list(range(7)), 1, 3) == [1, 4]
    assert sorted(shard_of(list(range(7)), 0, 2) + shard_of(list(range(7)), 1, 2)) == list(range(7))
    with pytest.raises(ValueError):
        shard_of([1], 2, 2)
    assert parse_shard("1/4", {}) == (1, 4)
    assert parse_shard(None, {"RANK": "2", "WORLD_SIZE": "3"}) == (2, 3)
    assert parse_shard(None, {}) == (0, 1)
    for bad in ("4/4", "x/2", "3"):
        with pytest.raises(ValueError):
            parse_shard(bad, {})


def test_frame_range(root):
    sequence = read_kitti360(root, scene.SEQUENCE)
    assert parse_frames("3:10") == (3, 10) and parse_frames(":5")[0] == 0
    assert restrict_frames(sequence, (3, 10)).frame_indices == list(range(3, 10))
    with pytest.raises(DataError, match="no usable frame"):
        restrict_frames(sequence, (100, 200))
    with pytest.raises(ValueError):
        parse_frames("5")


def test_cli_labels_a_shard_and_reports_bad_data(root, tmp_path, capsys):
    out = tmp_path / "cli"
    # The preset subcommand with overrides of its fields: this scene's small-image thresholds.
    config = ["quick", "--config.optim.steps", "3", "--config.targets.min-mask-area", "50",
              "--config.targets.min-box-side", "8", "--config.targets.num-sources", "6"]
    main(["autolabel", "--root", str(root), "--sequence", scene.SEQUENCE, "--out", str(out),
          "--shard", "1/2", "--no-progress", *config])
    assert "0 targets labeled" in capsys.readouterr().out  # the only target has index 0
    main(["autolabel", "--root", str(root), "--sequence", scene.SEQUENCE, "--out", str(out),
          "--frames", "0:20", "--no-progress", *config])
    assert "1 targets labeled" in capsys.readouterr().out
    record = json.loads(target_record_path(out, scene.SEQUENCE, 9).read_text())
    assert record["steps"] == 3 and record["preset"] == "quick"
    assert record["config"]["targets"]["num_sources"] == 6
    (root / "data_poses" / scene.SEQUENCE / "cam0_to_world.txt").unlink()
    with pytest.raises(SystemExit) as raised:
        main(["autolabel", "--root", str(root), "--sequence", scene.SEQUENCE, "--out", str(out)])
    assert raised.value.code == 2
    assert "cam0_to_world.txt" in capsys.readouterr().err


def test_nan_pose_is_a_clear_error(root):
    poses = root / "data_poses" / scene.SEQUENCE / "cam0_to_world.txt"
    lines = poses.read_text().splitlines()
    lines[9] = "9 " + " ".join(["nan"] * 16)
    poses.write_text("\n".join(lines) + "\n")
    with pytest.raises(DataError, match=r"cam0_to_world\.txt:10: NaN or infinite pose \(frame 9\)"):
        read_kitti360(root, scene.SEQUENCE)


@pytest.fixture(scope="module")
def synthetic_root(tmp_path_factory):
    from vsrd.data.synthetic import SynthConfig, generate_sequence

    root = tmp_path_factory.mktemp("synthetic")
    config = SynthConfig(frames=12, parked_cars=3, moving_cars=1, half_resolution=True,
                         progress=False, workers=1)
    generate_sequence(root, config)
    return root, config.sequence_name


def test_labels_a_synthetic_sequence_without_its_3d_boxes(synthetic_root, tmp_path, monkeypatch):
    import shutil

    import vsrd.data.kitti360 as kitti360

    root, name = synthetic_root
    copy = tmp_path / "no_boxes"
    shutil.copytree(root, copy)
    shutil.rmtree(copy / "data_3d_bboxes")
    true_poses = copy / "data_poses" / name / "cam0_to_world_true.txt"
    visibility = copy / "synthetic" / name / "visibility.json"
    assert visibility.is_file()  # the generator writes it: deleting it must be a real deletion
    true_poses.unlink(missing_ok=True)
    visibility.unlink()

    def refuse(*args, **kwargs):
        raise AssertionError("labeling read 3D ground truth")

    monkeypatch.setattr(kitti360, "read_kitti360_ground_truth", refuse)
    out = tmp_path / "out"
    main(["autolabel", "--root", str(copy), "--sequence", name, "--out", str(out),
          "--max-targets", "1", "--no-progress",
          "quick", "--config.optim.steps", "2", "--config.targets.num-sources", "2"])
    records = list((out / "targets" / name).glob("*.json"))
    assert len(records) == 1
    record = json.loads(records[0].read_text())
    assert record["boxes"] and all(np.isfinite(b["centre_camera"]).all() for b in record["boxes"])
    for frame in record["group_frames"]:
        assert label_path(out, name, frame).is_file()


def test_select_targets_first_or_spread_within_a_shard():
    from vsrd.autolabel.run import select_targets

    targets = list(range(10))
    assert select_targets(targets, (0, 1), None) == targets
    assert select_targets(targets, (1, 2), None) == [1, 3, 5, 7, 9]
    assert select_targets(targets, (0, 1), 3) == [0, 1, 2]
    assert select_targets(targets, (0, 1), 3, spread=True) == [1, 5, 8]
    assert select_targets(targets, (1, 2), 2, spread=True) == [3, 7]
    assert select_targets(targets, (0, 1), 0, spread=True) == []
    assert select_targets(targets, (0, 1), 20, spread=True) == targets

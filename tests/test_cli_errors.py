"""Bad input in every command: one line ``vsrd <command>: error: ...`` naming the file (and line
or frame), exit status 2, no traceback, no half-way output."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import zipfile
from pathlib import Path

import kitti360_fixture as fixture
import numpy as np
import pytest

from vsrd.cli import main
from vsrd.data.kitti360 import read_cam0_to_world, read_kitti360
from vsrd.data.kitti_labels import KittiObject, write_kitti_labels
from vsrd.data.sequence import DataError

SEQUENCE = fixture.SEQUENCE


def error_line(capsys, command: str, *args: str) -> str:
    """Run ``vsrd command args``; assert exit 2 and exactly one error line; return it."""
    capsys.readouterr()
    with pytest.raises(SystemExit) as raised:
        main([command, *args])
    assert raised.value.code == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err
    lines = [line for line in err.splitlines() if line.startswith("vsrd")]
    assert len(lines) == 1, err
    assert lines[0].startswith(f"vsrd {command}: error: "), lines[0]
    return lines[0]


@pytest.fixture
def root(tmp_path):
    return fixture.write_sequence(tmp_path / "kitti360")


def poses_file(root: Path) -> Path:
    return root / "data_poses" / SEQUENCE / "cam0_to_world.txt"


def replace_pose(root: Path, frame: int, matrix: np.ndarray) -> None:
    path = poses_file(root)
    lines = path.read_text().splitlines()
    lines[frame] = f"{frame} " + " ".join(f"{v:.12e}" for v in matrix.ravel())
    path.write_text("\n".join(lines) + "\n")


# --- poses: rigid, with a 0 0 0 1 bottom row, each frame once ----------------------------------


def test_scaled_rotation_is_rejected_with_file_line_and_frame(root, capsys):
    scaled = fixture.camera_to_world(2)
    scaled[:3, :3] *= 1.5
    replace_pose(root, 2, scaled)
    with pytest.raises(DataError, match=r"cam0_to_world.txt:3 \(frame 2\): rotation is not orthonormal"):
        read_kitti360(root, SEQUENCE)
    line = error_line(capsys, "export-gt", "--root", str(root), "--sequence", SEQUENCE, "--out", str(root / "gt"))
    assert "cam0_to_world.txt:3 (frame 2)" in line


def test_bottom_row_and_mirror_are_rejected(root):
    bad_row = fixture.camera_to_world(1)
    bad_row[3] = [0.0, 0.0, 1.0, 1.0]
    replace_pose(root, 1, bad_row)
    with pytest.raises(DataError, match=r":2 \(frame 1\): bottom row is 0 0 1 1, expected 0 0 0 1"):
        read_kitti360(root, SEQUENCE)
    mirrored = fixture.camera_to_world(1)
    mirrored[:3, 0] *= -1
    replace_pose(root, 1, mirrored)
    with pytest.raises(DataError, match=r"\(frame 1\): rotation has determinant -1"):
        read_kitti360(root, SEQUENCE)


def test_rounded_rigid_pose_is_accepted(root):
    pose = fixture.camera_to_world(3)
    replace_pose(root, 3, np.round(pose, 5))
    assert read_kitti360(root, SEQUENCE).frame_indices == list(fixture.FRAMES)


def test_duplicated_frame_is_rejected_in_both_layouts(root, tmp_path):
    path = poses_file(root)
    path.write_text(path.read_text() + path.read_text().splitlines()[1] + "\n")
    with pytest.raises(DataError, match=r"cam0_to_world.txt:6: frame 1 repeated \(first on line 2\)"):
        read_kitti360(root, SEQUENCE)
    folder_poses = tmp_path / "poses.txt"  # the plain folder layout reads poses.txt the same way
    folder_poses.write_text(path.read_text())
    with pytest.raises(DataError, match=r"poses.txt:6: frame 1 repeated"):
        read_cam0_to_world(folder_poses)


# --- evaluate ----------------------------------------------------------------------------------


def car(slot: int, score: float | None = None) -> KittiObject:
    return KittiObject(type="Car", truncation=0.0, occlusion=0, alpha=0.0,
                       box2d=(200.0 * slot, 100.0, 200.0 * slot + 100.0, 200.0),
                       dimensions=(1.5, 1.8, 4.0), location=(10.0 * slot, 1.6, 20.0),
                       rotation_y=0.3, score=score)


@pytest.fixture
def labels(tmp_path):
    gt, pred = tmp_path / "gt", tmp_path / "pred"
    write_kitti_labels(gt / SEQUENCE / "0000000012.txt", [car(0), car(1)])
    write_kitti_labels(pred / SEQUENCE / "0000000012.txt", [car(0, score=0.9)])
    return gt, pred


@pytest.mark.parametrize("line, message", [
    ("Car 0 0 0 1 2 3 4 1.5 1.8 4.0 0 1 20", r"0000000012.txt:2: expected 15 or 16 columns, found 14"),
    ("Car 0 0 0 1 2 3 4 1.5 1.8 4.0 0 1 x 0 0.5", r"0000000012.txt:2: non-numeric value"),
    ("Car 0 0 0 1 2 3 4 1.5 1.8 4.0 0 1 nan 0 0.5", r"0000000012.txt:2: NaN or infinite value"),
    ("Car 0 0 0 1 2 3 4 1.5 1.8 4.0 0 1 20 0", r"0000000012.txt:2: prediction without a score"),
])
def test_evaluate_bad_prediction_line(labels, capsys, line, message):
    gt, pred = labels
    path = pred / SEQUENCE / "0000000012.txt"
    path.write_text(path.read_text() + line + "\n")
    import re

    assert re.search(message, error_line(capsys, "evaluate", "--gt", str(gt), "--pred", str(pred)))


def test_evaluate_bad_ground_truth_line_and_orphan_prediction(labels, capsys):
    gt, pred = labels
    (gt / SEQUENCE / "0000000012.txt").write_text("Car 0 0 0 1 2 3 4 1.5 1.8 4.0 0 1 20\n")
    line = error_line(capsys, "evaluate", "--gt", str(gt), "--pred", str(pred))
    assert "gt/" in line and "0000000012.txt:1: expected 15 or 16 columns" in line
    write_kitti_labels(gt / SEQUENCE / "0000000012.txt", [car(0)])
    write_kitti_labels(pred / SEQUENCE / "0000000013.txt", [car(0, score=0.5)])
    line = error_line(capsys, "evaluate", "--gt", str(gt), "--pred", str(pred))
    assert "1 prediction file(s) without ground truth" in line and "0000000013.txt" in line


def test_evaluate_missing_option_and_unwritable_json(labels, capsys, tmp_path):
    gt, pred = labels
    assert "missing required option --gt" in error_line(capsys, "evaluate", "--pred", str(pred))
    blocker = tmp_path / "file"
    blocker.write_text("")
    line = error_line(capsys, "evaluate", "--gt", str(gt), "--pred", str(pred),
                      "--json", str(blocker / "ap.json"))
    assert f"{blocker} is a file, not a folder" in line


def test_a_real_process_prints_one_line_and_exits_2(tmp_path):
    result = subprocess.run(
        [sys.executable, "-m", "vsrd", "evaluate", "--gt", str(tmp_path / "nothing"), "--pred", str(tmp_path)],
        capture_output=True, text=True, timeout=300,
        env={**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)},
    )
    assert result.returncode == 2
    assert result.stderr.strip().splitlines()[-1] == f"vsrd evaluate: error: label directory not found: {tmp_path / 'nothing'}"
    assert "Traceback" not in result.stderr


# --- export-gt: validates everything before it writes -------------------------------------------


def test_export_gt_wrong_sequence_and_missing_xml(root, capsys, tmp_path):
    out = tmp_path / "gt"
    line = error_line(capsys, "export-gt", "--root", str(root), "--sequence", "2013_05_28_drive_0099_sync",
                      "--out", str(out))
    assert "2013_05_28_drive_0099_sync" in line and "cam0_to_world.txt" in line
    (root / "data_3d_bboxes" / "train" / f"{SEQUENCE}.xml").unlink()
    line = error_line(capsys, "export-gt", "--root", str(root), "--sequence", SEQUENCE, "--out", str(out))
    assert f"missing 3D box file: {root}" in line and line.endswith(".xml")
    assert not out.exists() or not any(out.rglob("*"))


def test_export_gt_bad_instance_map_leaves_no_half_way_output(root, capsys, tmp_path):
    masks = root / "data_2d_semantics" / "train" / SEQUENCE / "image_00" / "instance"
    (masks / "0000000003.png").write_bytes(b"not a png")
    out = tmp_path / "gt"
    line = error_line(capsys, "export-gt", "--root", str(root), "--sequence", SEQUENCE, "--out", str(out))
    assert "0000000003.png" in line
    assert list(out.rglob("*.txt")) == [] and list(out.rglob("*.json")) == []


def test_unwritable_output_folder(root, capsys, tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("")
    line = error_line(capsys, "export-gt", "--root", str(root), "--sequence", SEQUENCE,
                      "--out", str(blocker / "gt"))
    assert f"--out {blocker / 'gt'}: {blocker} is a file, not a folder" in line
    line = error_line(capsys, "synth", "--root", str(blocker / "x"), "--frames", "2")
    assert f"{blocker} is a file" in line


@pytest.mark.skipif(os.geteuid() == 0, reason="root may write to read-only folders")
def test_read_only_output_folder(root, capsys, tmp_path):
    locked = tmp_path / "locked"
    locked.mkdir()
    locked.chmod(0o500)
    try:
        line = error_line(capsys, "export-gt", "--root", str(root), "--sequence", SEQUENCE,
                          "--out", str(locked / "gt"))
        assert str(locked / "gt") in line
    finally:
        locked.chmod(0o700)


# --- synth, train, detect, visualize ------------------------------------------------------------


def test_synth_counts(capsys, tmp_path):
    assert "--frames must be at least 1, got 0" in error_line(
        capsys, "synth", "--root", str(tmp_path / "s"), "--frames", "0")
    assert "--parked-cars must be >= 0, got -3" in error_line(
        capsys, "synth", "--root", str(tmp_path / "s"), "--parked-cars", "-3")
    assert not (tmp_path / "s").exists()


def test_train_without_labelled_frames_or_with_a_bad_image(root, capsys, tmp_path):
    labels = tmp_path / "labels"
    (labels / SEQUENCE).mkdir(parents=True)
    args = ["--root", str(root), "--sequences", SEQUENCE, "--labels", str(labels), "--out", str(tmp_path / "run")]
    line = error_line(capsys, "train", *args)
    assert f"{labels}: no label file for any frame of {SEQUENCE}" in line
    write_kitti_labels(labels / SEQUENCE / "0000000002.txt", [car(0, score=0.9)])
    image = root / "data_2d_raw" / SEQUENCE / "image_00" / "data_rect" / "0000000002.png"
    image.write_bytes(b"garbage")
    assert f"{image}: cannot read image" in error_line(capsys, "train", *args)
    assert not (tmp_path / "run").exists()


def test_detect_wrong_sequence_is_named_before_the_model_loads(root, capsys, tmp_path):
    line = error_line(capsys, "detect", "--ckpt", str(tmp_path / "missing.pt"), "--root", str(root),
                      "--sequences", "2013_05_28_drive_0099_sync", "--out", str(tmp_path / "pred"))
    assert "2013_05_28_drive_0099_sync" in line


def test_visualize_empty_labels_folder(root, capsys, tmp_path):
    (tmp_path / "labels").mkdir()
    line = error_line(capsys, "visualize", "--root", str(root), "--sequence", SEQUENCE,
                      "--labels", str(tmp_path / "labels"), "--out", str(tmp_path / "report"))
    assert str(tmp_path / "labels") in line and "no target records and no labels" in line


# --- autolabel: no cars, resume that would mix runs, no half-way config.json -------------------


def test_autolabel_sequence_without_cars_is_an_error_and_leaves_no_config(root, capsys, tmp_path):
    from PIL import Image

    masks = root / "data_2d_semantics" / "train" / SEQUENCE / "image_00" / "instance"
    for path in masks.glob("*.png"):
        Image.fromarray(np.full((fixture.HEIGHT, fixture.WIDTH), 7000, dtype=np.uint16)).save(path)
    out = tmp_path / "out"
    line = error_line(capsys, "autolabel", "--root", str(root), "--sequence", SEQUENCE, "--out", str(out),
                      "--no-progress", "quick")
    assert f"{SEQUENCE}: no car instance to label in any of its 5 frames" in line
    assert not (out / "config.json").exists() and not (out / "run.json").exists()


def fake_finished_run(out: Path, config: dict, frames: str | None) -> Path:
    (out / "targets" / SEQUENCE).mkdir(parents=True)
    (out / "config.json").write_text(json.dumps(config))
    (out / "run.json").write_text(json.dumps({SEQUENCE: frames}))
    record = out / "targets" / SEQUENCE / "0000000002.json"
    record.write_text("{}")
    return record


def test_autolabel_refuses_to_resume_another_configuration(root, capsys, tmp_path):
    from vsrd.autolabel.config import preset

    out = tmp_path / "out"
    record = fake_finished_run(out, preset("fast").to_dict(), None)
    line = error_line(capsys, "autolabel", "--root", str(root), "--sequence", SEQUENCE, "--out", str(out),
                      "--no-progress", "quick")
    assert f"{out / 'config.json'}: the output folder holds a run with another configuration" in line
    assert "--overwrite" in line and record.is_file()
    # --overwrite starts afresh: the earlier outputs are gone, the new config.json is written.
    main(["autolabel", "--root", str(root), "--sequence", SEQUENCE, "--out", str(out),
          "--max-targets", "0", "--no-progress", "--overwrite", "quick"])
    assert not record.exists()
    assert json.loads((out / "config.json").read_text()) == json.loads(json.dumps(preset("quick").to_dict()))


def test_autolabel_refuses_to_resume_another_frame_range(root, capsys, tmp_path):
    from vsrd.autolabel.config import preset

    out = tmp_path / "out"
    fake_finished_run(out, json.loads(json.dumps(preset("quick").to_dict())), "3:9")
    line = error_line(capsys, "autolabel", "--root", str(root), "--sequence", SEQUENCE, "--out", str(out),
                      "--frames", "0:5", "--no-progress", "quick")
    assert f"{SEQUENCE} was labelled here with --frames 3:9, not 0:5" in line
    line = error_line(capsys, "autolabel", "--root", str(root), "--sequence", SEQUENCE, "--out", str(out),
                      "--no-progress", "quick", "--config.optim.steps", "7")
    assert "another configuration" in line


# --- .pt files are byte-reproducible ------------------------------------------------------------


def test_torch_files_hold_no_temporary_name(tmp_path):
    import torch

    from vsrd.files import save_torch_atomic

    state = {"weights": torch.arange(6.0).reshape(2, 3), "step": 3}
    save_torch_atomic(state, tmp_path / "a.pt")
    save_torch_atomic(state, tmp_path / "b" / "other.pt")
    assert (tmp_path / "a.pt").read_bytes() == (tmp_path / "b" / "other.pt").read_bytes()
    names = zipfile.ZipFile(tmp_path / "a.pt").namelist()
    assert all(name.startswith("archive/") for name in names), names
    assert torch.equal(torch.load(tmp_path / "a.pt")["weights"], state["weights"])


@pytest.mark.parametrize("command", ["autolabel", "train", "detect", "visualize"])
def test_output_below_a_regular_file_in_the_other_commands(root, capsys, tmp_path, command):
    blocker = tmp_path / "file"
    blocker.write_text("")
    out = blocker / "out"
    labels = tmp_path / "labels"
    write_kitti_labels(labels / SEQUENCE / "0000000002.txt", [car(0, score=0.9)])
    args = {
        "autolabel": ["--root", str(root), "--sequence", SEQUENCE, "--out", str(out), "quick"],
        "train": ["--root", str(root), "--sequences", SEQUENCE, "--labels", str(labels), "--out", str(out)],
        "detect": ["--ckpt", str(tmp_path / "missing.pt"), "--root", str(root), "--sequences", SEQUENCE,
                   "--out", str(out)],
        "visualize": ["--root", str(root), "--sequence", SEQUENCE, "--labels", str(labels), "--out", str(out)],
    }[command]
    assert f"{blocker} is a file, not a folder" in error_line(capsys, command, *args)


def _without(config: dict, dotted: str) -> dict:
    config = json.loads(json.dumps(config))
    *parents, leaf = dotted.split(".")
    node = config
    for key in parents:
        node = node[key]
    del node[leaf]
    return config


def test_a_folder_made_before_an_option_was_added_resumes_at_its_default(tmp_path):
    import dataclasses

    from vsrd.autolabel.config import preset
    from vsrd.commands.autolabel_resume import check_resume
    from vsrd.data.sequence import DataError

    fast = preset("fast")
    out = tmp_path / "out"
    fake_finished_run(out, _without(fast.to_dict(), "robust.merge_max_gap"), None)
    assert check_resume(out, fast, SEQUENCE, None, overwrite=False)
    wider = dataclasses.replace(fast, robust=dataclasses.replace(fast.robust, merge_max_gap=2))
    with pytest.raises(DataError, match=r"differs in robust\.merge_max_gap"):
        check_resume(out, wider, SEQUENCE, None, overwrite=False)


def test_a_paper_run_from_before_ray_chunks_resumes(tmp_path):
    from vsrd.autolabel.config import preset
    from vsrd.commands.autolabel_resume import check_resume
    from vsrd.data.sequence import DataError

    paper = preset("paper")
    assert paper.render.ray_chunk is not None  # the preset's chunks are not the class default
    before = _without(paper.to_dict(), "render.ray_chunk")
    out = tmp_path / "out"
    fake_finished_run(out, before, None)
    assert check_resume(out, paper, SEQUENCE, None, overwrite=False)
    one_pass = json.loads(json.dumps(paper.to_dict()))
    one_pass["render"]["ray_chunk"] = None
    one_pass["render"]["residual_softmin_cutoff"] = None  # evaluated everywhere, as before
    one_pass["render"]["chunk_threads"] = 1  # chunks one after another (speed only)
    (out / "config.json").write_text(json.dumps(one_pass))
    assert check_resume(out, paper, SEQUENCE, None, overwrite=False)
    approximate = json.loads(json.dumps(one_pass))
    approximate["render"]["residual_softmin_cutoff"] = 2.0  # a real approximation refuses
    (out / "config.json").write_text(json.dumps(approximate))
    with pytest.raises(DataError, match=r"residual_softmin_cutoff"):
        check_resume(out, paper, SEQUENCE, None, overwrite=False)
    one_pass["optim"]["steps"] = 7  # a field that changes the labels still refuses
    (out / "config.json").write_text(json.dumps(one_pass))
    with pytest.raises(DataError, match=r"optim\.steps"):
        check_resume(out, paper, SEQUENCE, None, overwrite=False)


def test_a_fused_folder_resumes_with_the_other_fusion_and_not_without(tmp_path):
    import dataclasses

    from vsrd.autolabel.config import preset
    from vsrd.commands.autolabel_resume import check_resume
    from vsrd.data.sequence import DataError

    robust = preset("robust")
    out = tmp_path / "out"
    older = json.loads(json.dumps(robust.to_dict()))
    older["robust"]["track_fusion"] = "medoid"  # robust before the masks scored the candidates
    older["robust"]["track_fusion_confidence"] = "agreement"
    fake_finished_run(out, older, None)
    assert check_resume(out, robust, SEQUENCE, None, overwrite=False)  # fused again on resume
    unfused = dataclasses.replace(robust, robust=dataclasses.replace(robust.robust, track_fusion="none"))
    with pytest.raises(DataError, match=r"differs in robust\.track_fusion"):
        check_resume(out, unfused, SEQUENCE, None, overwrite=False)

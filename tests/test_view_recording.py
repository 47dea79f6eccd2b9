"""``vsrd view``: a Rerun recording of a labelled tiny scene, read back without a display."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

import test_autolabel_optimize as scene
from test_autolabel_optimize import one_thread  # noqa: F401  (autouse fixture)
from vsrd.autolabel.run import label_sequence, target_record_path
from vsrd.cli import main
from vsrd.data.kitti360 import read_kitti360
from vsrd.data.kitti_labels import kitti_object_from_box, write_kitti_labels

pytest.importorskip("rerun")
chunk_api = pytest.importorskip("rerun.chunk")


def read_columns(path) -> dict[str, list[dict]]:
    """Entity path -> rows (column name -> value), from every chunk of the file."""
    rows: dict[str, list[dict]] = {}
    for chunk in chunk_api.RrdReader(path).stream():
        batch = chunk.to_record_batch()
        names = [n for n in batch.schema.names if n not in ("log_time", "rerun.controls.RowId")]
        columns = {name: batch.column(name).to_pylist() for name in names}
        for i in range(batch.num_rows):
            rows.setdefault(chunk.entity_path, []).append({n: columns[n][i] for n in names})
    return rows


def at_frame(rows: list[dict], frame: int) -> dict:
    (row,) = [r for r in rows if r.get("frame") == frame]
    return row


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("view")
    root = scene.write_box_scene(tmp / "kitti360")
    out = tmp / "autolabel"
    label_sequence(read_kitti360(root, scene.SEQUENCE), out, scene.scene_config().with_steps(4),
                   progress=False)
    gt = tmp / "gt" / scene.SEQUENCE
    for frame in range(scene.NUM_FRAMES):
        write_kitti_labels(gt / f"{frame:010d}.txt", [
            kitti_object_from_box(*scene.car_in_camera(car, frame), (0, 0, 1, 1)) for car in scene.CARS])
    path = tmp / "scene.rrd"
    main(["view", "--root", str(root), "--sequence", scene.SEQUENCE, "--labels", str(out),
          "--ground-truth", str(tmp / "gt"), "--out", str(path), "--downsample", "2", "--no-progress"])
    record = json.loads(target_record_path(out, scene.SEQUENCE, 9).read_text())
    return read_columns(path), record


def test_recording_has_the_documented_entities(recording):
    rows, _ = recording
    for entity in ("/world", "/world/trajectory", "/world/camera", "/world/camera/image",
                   "/world/camera/image/masks", "/world/camera/image/labels", "/world/labels",
                   "/world/ground_truth", "/world/tracks/26003", "/world/tracks/26008"):
        assert entity in rows, entity
    frames = sorted(r["frame"] for r in rows["/world/labels"])
    assert frames == list(range(scene.NUM_FRAMES))


def test_trajectory_and_camera_poses_are_the_sequence_poses(recording):
    rows, _ = recording
    (trajectory,) = rows["/world/trajectory"]
    (strip,) = trajectory["LineStrips3D:strips"]
    expected = [scene.camera_to_world(f)[:3, 3] for f in range(scene.NUM_FRAMES)]
    np.testing.assert_allclose(strip, expected, atol=1e-5)
    pose = at_frame(rows["/world/camera"], 7)
    np.testing.assert_allclose(pose["Transform3D:translation"], [scene.camera_to_world(7)[:3, 3]], atol=1e-5)
    np.testing.assert_allclose(np.reshape(pose["Transform3D:mat3x3"], (3, 3)).T,  # column-major
                               scene.CAMERA_AXES, atol=1e-6)


def test_ground_truth_boxes_sit_at_the_cars_world_positions(recording):
    rows, _ = recording
    truth = at_frame(rows["/world/ground_truth"], 12)
    expected = sorted([x, y, height / 2] for _, x, y, _, _, _, height in scene.CARS)
    np.testing.assert_allclose(sorted(truth["Boxes3D:centers"]), expected, atol=1e-4)
    # Half sizes along the box's local (length, height, width).
    expected_half = sorted([length / 2, height / 2, width / 2]
                           for _, _, _, _, length, width, height in scene.CARS)
    np.testing.assert_allclose(sorted(truth["Boxes3D:half_sizes"]), expected_half, atol=1e-4)
    # The rotation turns the local height axis (camera y, down) onto world -z and the local
    # length axis onto the car's heading (cos, sin, 0) of its world yaw.
    for centre, (qx, qy, qz, qw) in zip(truth["Boxes3D:centers"], truth["Boxes3D:quaternions"]):
        (car,) = [c for c in scene.CARS if abs(c[1] - centre[0]) < 1e-3]
        down = [2 * (qx * qy - qw * qz), 1 - 2 * (qx * qx + qz * qz), 2 * (qy * qz + qw * qx)]
        heading = [1 - 2 * (qy * qy + qz * qz), 2 * (qx * qy + qw * qz), 2 * (qx * qz - qw * qy)]
        np.testing.assert_allclose(down, [0, 0, -1], atol=1e-5)
        np.testing.assert_allclose(heading, [math.cos(car[3]), math.sin(car[3]), 0], atol=1e-5)


def test_label_boxes_are_the_record_boxes_in_the_world_coloured_by_confidence(recording):
    rows, record = recording
    from vsrd.report.recording import confidence_colours

    labels = at_frame(rows["/world/labels"], 9)
    pose = scene.camera_to_world(9)
    for box in record["boxes"]:
        world = pose[:3, :3] @ np.array(box["centre_camera"]) + pose[:3, 3]
        distances = [np.linalg.norm(np.array(c) - world) for c in labels["Boxes3D:centers"]]
        index = int(np.argmin(distances))
        assert distances[index] < 1e-3
        colour = labels["Boxes3D:colors"][index]
        r, g, b = confidence_colours(np.array([box["confidence"]]))[0]
        assert colour == (int(r) << 24) | (int(g) << 16) | (int(b) << 8) | 0xFF
        assert labels["Boxes3D:labels"][index] == f"{box['confidence']:.2f}"
    assert confidence_colours(np.array([0.0]))[0][0] > 150 > confidence_colours(np.array([1.0]))[0][0]


def test_tracks_grow_over_the_group_and_masks_are_downsampled(recording):
    rows, record = recording
    track = rows["/world/tracks/26003"]
    lengths = {r["frame"]: len(r["LineStrips3D:strips"][0]) for r in track}
    assert lengths[0] == 1 and lengths[record["group_frames"][-1]] == len(record["group_frames"])
    masks = at_frame(rows["/world/camera/image/masks"], 9)
    (image_format,) = masks["SegmentationImage:format"]
    assert (image_format["width"], image_format["height"]) == (scene.WIDTH // 2, scene.HEIGHT // 2)
    values = np.frombuffer(bytes(masks["SegmentationImage:buffer"][0]), dtype=np.uint16)
    assert {26003, 26008} <= set(np.unique(values).tolist())

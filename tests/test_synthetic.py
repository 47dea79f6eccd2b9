"""The synthetic KITTI-360-like generator: layout read back by the KITTI-360 reader, exact masks
inside GT boxes, determinism and the noise options. Small configs (half resolution, few frames)."""

from __future__ import annotations

import dataclasses
import json
import xml.etree.ElementTree as ElementTree
from pathlib import Path

import numpy as np
import pytest
import trimesh.ray.ray_pyembree

from vsrd.conventions import KITTI360_CAR_KITTI_ID
from vsrd.data.kitti360 import read_kitti360, read_kitti360_ground_truth
from vsrd.data.synthetic import (
    DEFAULT_DEMO_CONFIG,
    Renderer,
    SynthConfig,
    cam_to_pose,
    generate_sequence,
    make_scene,
)
from vsrd.data.synthetic_cars import BODY_TYPES, make_car_shape
from synthetic_helpers import projected_gt_boxes

SMALL = SynthConfig(seed=3, frames=14, parked_cars=10, moving_cars=2, half_resolution=True, progress=False)


@pytest.fixture(scope="module")
def small(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("synth_small")
    summary = generate_sequence(root, SMALL)
    assert summary.frames == SMALL.frames and summary.cars == 12 and summary.moving_cars == 2
    return root


def _read_poses(path: Path) -> dict[int, np.ndarray]:
    rows = [line.split() for line in path.read_text().splitlines() if line.strip()]
    return {int(row[0]): np.array([float(v) for v in row[1:]]) for row in rows}


def test_layout_round_trips_through_the_reader(small: Path) -> None:
    sequence = read_kitti360(small, SMALL.sequence_name)
    assert sequence.name == "2013_05_28_drive_0000_sync"
    assert sequence.frame_indices == list(range(SMALL.frames))
    assert sequence.image_size == (704, 188)
    expected_k = np.array([[552.554261 / 2, 0, (682.049453 + 0.5) / 2 - 0.5], [0, 552.554261 / 2, (238.769549 + 0.5) / 2 - 0.5], [0, 0, 1]])
    np.testing.assert_allclose(sequence.intrinsics, expected_k, atol=1e-6)
    image = sequence.image(0)
    assert image.shape == (188, 704, 3) and image.dtype == np.uint8
    assert image.std() > 10  # shaded, not blank
    ids, classes = sequence.instance_ids(5)
    assert set(classes.values()) == {"Car"}
    assert len(sequence.instances(5)) >= 3
    raw = np.asarray(__import__("PIL.Image", fromlist=["Image"]).open(
        small / "data_2d_semantics/train" / SMALL.sequence_name / "image_00/instance/0000000005.png"))
    assert raw.dtype == np.uint16
    assert {7000, 23000} <= set(np.unique(raw).tolist())  # road and sky are stuff (instanceId 0)


def test_calibration_and_poses_are_consistent(small: Path) -> None:
    text = (small / "calibration" / "perspective.txt").read_text()
    for key in ("P_rect_00:", "R_rect_00:", "S_rect_00:", "P_rect_01:", "R_rect_01:", "S_rect_01:"):
        assert key in text
    calib = (small / "calibration" / "calib_cam_to_pose.txt").read_text().splitlines()[0].split()
    assert calib[0] == "image_00:" and len(calib) == 13
    cam_in_imu = np.vstack([np.array([float(v) for v in calib[1:]]).reshape(3, 4), [0, 0, 0, 1]])
    folder = small / "data_poses" / SMALL.sequence_name
    cam_to_world = _read_poses(folder / "cam0_to_world.txt")
    imu_to_world = _read_poses(folder / "poses.txt")
    assert sorted(cam_to_world) == sorted(imu_to_world) == list(range(SMALL.frames))
    for frame, pose in cam_to_world.items():
        pose = pose.reshape(4, 4)
        imu = np.vstack([imu_to_world[frame].reshape(3, 4), [0, 0, 0, 1]])
        np.testing.assert_allclose(imu @ cam_in_imu, pose, atol=1e-9)
        assert pose[2, 3] == pytest.approx(1.55)  # camera height above the z = 0 ground
        np.testing.assert_allclose(pose[:3, 1], [0, 0, -1], atol=1e-12)  # camera y = down = -world z
    steps = [np.linalg.norm(cam_to_world[i + 1][[3, 7]] - cam_to_world[i][[3, 7]]) for i in range(SMALL.frames - 1)]
    np.testing.assert_allclose(steps, 1.0, atol=0.01)  # about 1 m per frame
    np.testing.assert_allclose(cam_in_imu, cam_to_pose(SMALL), atol=1e-12)


def test_box_xml_follows_the_kitti360_structure(small: Path) -> None:
    root = ElementTree.parse(small / "data_3d_bboxes" / "train" / f"{SMALL.sequence_name}.xml").getroot()
    assert root.tag == "opencv_storage"
    stamps: dict[int, list[int]] = {}
    for element in root:
        assert element.tag.startswith("object")
        for name, shape, dtype in (("transform", (4, 4), "f"), ("vertices", (8, 3), "f"), ("faces", (12, 3), "u")):
            matrix = element.find(name)
            assert matrix.get("type_id") == "opencv-matrix"
            assert (int(matrix.findtext("rows")), int(matrix.findtext("cols"))) == shape
            assert matrix.findtext("dt") == dtype
            assert len(matrix.findtext("data").split()) == shape[0] * shape[1]
        vertices = np.array(element.findtext("vertices/data").split(), dtype=float).reshape(8, 3)
        assert set(np.abs(vertices).ravel()) == {0.5}
        assert int(element.findtext("semanticId")) == KITTI360_CAR_KITTI_ID
        assert element.findtext("label") == "car"
        assert int(element.findtext("start_frame")) == 0 and int(element.findtext("end_frame")) == SMALL.frames - 1
        stamps.setdefault(int(element.findtext("instanceId")), []).append(int(element.findtext("timestamp")))
    assert sorted(stamps) == list(range(1, 13))
    static = [i for i, s in stamps.items() if s == [-1]]
    moving = [i for i, s in stamps.items() if s != [-1]]
    assert len(static) == 10
    assert all(sorted(stamps[i]) == list(range(SMALL.frames)) for i in moving) and len(moving) == 2


def test_every_car_mask_pixel_lies_inside_its_projected_gt_box(small: Path) -> None:
    sequence = read_kitti360(small, SMALL.sequence_name)
    ground_truth = read_kitti360_ground_truth(small, SMALL.sequence_name)
    checked = 0
    for frame in sequence.frame_indices:
        boxes = projected_gt_boxes(sequence, ground_truth, frame)
        for instance_id, instance in sequence.instances(frame).items():
            assert instance_id in boxes, f"frame {frame}: instance {instance_id} has no GT box in view"
            rows, cols = np.nonzero(instance.mask)
            x1, y1, x2, y2 = boxes[instance_id]
            tolerance = 1e-3
            assert cols.min() >= x1 - tolerance and cols.max() <= x2 + tolerance
            assert rows.min() >= y1 - tolerance and rows.max() <= y2 + tolerance
            checked += 1
    assert checked > 50


def test_unoccluded_untruncated_cars_mask_box_matches_projected_gt_box(small: Path) -> None:
    """The GT box is the mesh's tight box: its projection hugs the mask on the left and right and
    within a few pixels at the top (the roof is narrower and shorter than the box); the mask's
    bottom edge sits up to the ground-clearance gap above the box's nearest bottom corner (the
    wheels, not the bumper corners, touch the ground). Half resolution."""
    sequence = read_kitti360(small, SMALL.sequence_name)
    ground_truth = read_kitti360_ground_truth(small, SMALL.sequence_name)
    renderer = Renderer(make_scene(SMALL), SMALL)
    compared = 0
    for frame in sequence.frame_indices:
        ids, _ = sequence.instance_ids(frame)
        visibility = renderer.visibility(frame, sequence.frame(frame).cam_to_world, ids)
        boxes = projected_gt_boxes(sequence, ground_truth, frame)
        for instance_id, instance in sequence.instances(frame).items():
            seen = visibility[instance_id]
            if seen.occlusion > 0 or seen.truncation > 0 or instance.area < 100:
                continue
            mask_box = np.array(instance.box2d)
            gt_box = boxes[instance_id]
            height = gt_box[3] - gt_box[1]
            assert abs(mask_box[0] - gt_box[0]) <= 2.0 and abs(mask_box[2] - gt_box[2]) <= 2.0
            assert 0.0 <= mask_box[1] - gt_box[1] <= 4.0
            assert 0.0 <= gt_box[3] - mask_box[3] <= 0.15 * height
            compared += 1
    assert compared >= 10


def test_synth_command_writes_a_sequence_the_reader_reads(tmp_path: Path, capsys) -> None:
    from vsrd.cli import main

    main(["synth", "--root", str(tmp_path), "--sequence", "3", "--frames", "2", "--parked-cars", "3",
          "--moving-cars", "1", "--half-resolution", "--pose-noise-translation", "0.2", "--mask-blur-px", "1.5"])
    assert "2013_05_28_drive_0003_sync: 2 frames, 4 cars (1 moving)" in capsys.readouterr().out
    sequence = read_kitti360(tmp_path, "2013_05_28_drive_0003_sync")
    assert sequence.frame_indices == [0, 1] and sequence.image_size == (704, 188)
    assert len(read_kitti360_ground_truth(tmp_path, sequence.name).boxes) == 3 + 2
    folder = tmp_path / "data_poses" / sequence.name
    assert (folder / "cam0_to_world.txt").read_text() != (folder / "cam0_to_world_true.txt").read_text()
    with pytest.raises(SystemExit):
        main(["synth", "--help"])
    assert "--pose-noise-rotation" in capsys.readouterr().out


def test_same_seed_gives_the_same_bytes_and_another_seed_does_not(tmp_path: Path) -> None:
    config = dataclasses.replace(SMALL, frames=3, parked_cars=4, moving_cars=1)
    generate_sequence(tmp_path / "a", config)
    generate_sequence(tmp_path / "b", dataclasses.replace(config, workers=1))  # threads change nothing
    generate_sequence(tmp_path / "c", dataclasses.replace(config, seed=4))
    files = sorted(p.relative_to(tmp_path / "a") for p in (tmp_path / "a").rglob("*") if p.is_file())
    assert len(files) >= 3 * 2 + 6
    for relative in files:
        assert (tmp_path / "a" / relative).read_bytes() == (tmp_path / "b" / relative).read_bytes(), relative
    image = Path("data_2d_raw") / config.sequence_name / "image_00" / "data_rect" / "0000000000.png"
    assert (tmp_path / "a" / image).read_bytes() != (tmp_path / "c" / image).read_bytes()


def test_pose_noise_perturbs_recorded_poses_and_keeps_true_ones(tmp_path: Path, small: Path) -> None:
    config = dataclasses.replace(SMALL, pose_noise_translation=0.1, pose_noise_rotation=0.5)
    generate_sequence(tmp_path, config)
    clean_folder = small / "data_poses" / SMALL.sequence_name
    folder = tmp_path / "data_poses" / SMALL.sequence_name
    assert (folder / "cam0_to_world_true.txt").read_bytes() == (clean_folder / "cam0_to_world.txt").read_bytes()
    noisy, true = _read_poses(folder / "cam0_to_world.txt"), _read_poses(folder / "cam0_to_world_true.txt")
    offsets = np.array([noisy[f].reshape(4, 4)[:3, 3] - true[f].reshape(4, 4)[:3, 3] for f in true])
    assert 0.05 < offsets.std() < 0.2  # about the requested 0.1 m per axis
    angles = [np.degrees(np.arccos(np.clip((np.trace(noisy[f].reshape(4, 4)[:3, :3].T @ true[f].reshape(4, 4)[:3, :3]) - 1) / 2, -1, 1))) for f in true]
    assert 0.2 < np.mean(angles) < 2.0
    image = Path("data_2d_raw") / SMALL.sequence_name / "image_00" / "data_rect" / "0000000004.png"
    assert (tmp_path / image).read_bytes() == (small / image).read_bytes()  # rendered from the true poses
    xml = Path("data_3d_bboxes") / "train" / f"{SMALL.sequence_name}.xml"
    assert (tmp_path / xml).read_bytes() == (small / xml).read_bytes()


def _instance_map(root: Path, frame: int) -> np.ndarray:
    from PIL import Image

    path = root / "data_2d_semantics/train" / SMALL.sequence_name / "image_00/instance" / f"{frame:010d}.png"
    return np.asarray(Image.open(path)).astype(np.int64)


def _car_values(values: np.ndarray) -> set[int]:
    return {int(v) for v in np.unique(values) if 26000 < v < 27000}


def test_mask_noise_changes_car_masks_only(tmp_path: Path, small: Path) -> None:
    config = dataclasses.replace(SMALL, mask_morphology_px=2, mask_blur_px=1.0)
    generate_sequence(tmp_path, config)
    changed = 0
    for frame in range(SMALL.frames):
        clean, noisy = _instance_map(small, frame), _instance_map(tmp_path, frame)
        car_pixels = (clean > 26000) & (clean < 27000) | (noisy > 26000) & (noisy < 27000)
        assert np.array_equal(clean[~car_pixels], noisy[~car_pixels])  # stuff untouched
        changed += int((clean != noisy).sum())
        assert set(np.unique(noisy[car_pixels & ~((noisy > 26000) & (noisy < 27000))])) <= {0} | set(np.unique(clean).tolist())
    assert changed > 500
    image = Path("data_2d_raw") / SMALL.sequence_name / "image_00" / "data_rect" / "0000000002.png"
    assert (tmp_path / image).read_bytes() == (small / image).read_bytes()


def test_mask_drop_and_min_area(tmp_path: Path, small: Path) -> None:
    generate_sequence(tmp_path / "drop", dataclasses.replace(SMALL, frames=3, mask_drop_probability=1.0))
    assert all(not _car_values(_instance_map(tmp_path / "drop", f)) for f in range(3))
    generate_sequence(tmp_path / "area", dataclasses.replace(SMALL, mask_min_area_px=400))
    dropped_some = False
    for frame in range(SMALL.frames):
        clean, filtered = _instance_map(small, frame), _instance_map(tmp_path / "area", frame)
        for value in _car_values(clean):
            area = int((clean == value).sum())
            assert (value in _car_values(filtered)) == (area >= 400)
            dropped_some |= area < 400
    assert dropped_some


def test_renderer_uses_embree() -> None:
    config = dataclasses.replace(SMALL, frames=2, parked_cars=2, moving_cars=0)
    renderer = Renderer(make_scene(config), config)
    assert isinstance(renderer.static.intersector, trimesh.ray.ray_pyembree.RayMeshIntersector)


@pytest.mark.parametrize("body", BODY_TYPES, ids=[b.name for b in BODY_TYPES])
def test_car_shapes_are_car_like_and_tight(body) -> None:
    shape = make_car_shape(body, np.random.default_rng(0))
    low, high = shape.mesh.bounds
    np.testing.assert_allclose(low + high, 0.0, atol=1e-12)  # origin = tight-box centre
    np.testing.assert_allclose(high - low, shape.size_lwh, atol=1e-12)
    length, width, height = shape.size_lwh
    assert body.length[0] - 0.01 <= length <= body.length[1] + 0.01
    assert body.width[0] - 0.01 <= width <= body.width[1] + 0.01
    assert body.height[0] - 0.01 <= height <= body.height[1] + 0.01
    assert shape.mesh.convex_hull.volume < 0.9 * length * width * height  # not a cuboid
    top = shape.mesh.vertices[shape.mesh.vertices[:, 2] > high[2] - 1e-9]
    assert np.abs(top[:, 1]).max() < 0.46 * width  # narrower cabin
    bottom = shape.mesh.vertices[shape.mesh.vertices[:, 2] < low[2] + 1e-9]
    assert np.abs(bottom[:, 0]).max() < 0.5 * length - 0.3  # wheels, not bumpers, touch the ground
    assert len(shape.albedo) == len(shape.mesh.faces)


def test_cars_stand_on_the_ground_and_move_along_their_heading() -> None:
    scene = make_scene(SMALL)
    for car in scene.cars:
        lowest = (car.shape.mesh.vertices @ car.poses[0][:3, :3].T + car.poses[0][:3, 3])[:, 2].min()
        assert lowest == pytest.approx(0.0, abs=1e-9)
        if car.moving:
            velocity = car.poses[1][:3, 3] - car.poses[0][:3, 3]
            assert np.dot(velocity / np.linalg.norm(velocity), car.poses[0][:3, 0]) > 0.99  # heading = local +x
        else:
            assert np.array_equal(car.poses[0], car.poses[-1])


def test_parked_cars_line_both_sides_at_realistic_offsets() -> None:
    config = dataclasses.replace(SMALL, parked_cars=16, frames=40)
    scene = make_scene(config)
    offsets = []
    for car in scene.cars:
        if car.moving:
            continue
        s, d = scene.road.to_road(car.poses[0][:2, 3])
        ego_xy = scene.road.to_world(np.array(s), np.array(config.scene.ego_lateral))
        offsets.append(float(np.sign(d)) * float(np.linalg.norm(car.poses[0][:2, 3] - ego_xy)))
    offsets = np.array(offsets)
    assert (offsets > 0).sum() >= 5 and (offsets < 0).sum() >= 5
    assert np.all((np.abs(offsets) > 2.5) & (np.abs(offsets) < 10.0))


def test_demo_config_is_small_but_meaningful() -> None:
    assert 40 <= DEFAULT_DEMO_CONFIG.frames <= 60
    assert DEFAULT_DEMO_CONFIG.parked_cars >= 6 and 1 <= DEFAULT_DEMO_CONFIG.moving_cars <= 2
    assert not DEFAULT_DEMO_CONFIG.half_resolution


def test_a_shorter_rerun_replaces_the_sequence(tmp_path: Path) -> None:
    config = dataclasses.replace(SMALL, frames=3, parked_cars=2, moving_cars=0)
    generate_sequence(tmp_path, config)
    (tmp_path / "data_2d_raw" / config.sequence_name / "image_00" / "data_rect" / "notes.png").write_bytes(b"keep")
    generate_sequence(tmp_path, dataclasses.replace(config, frames=2))
    images = sorted(p.name for p in (tmp_path / "data_2d_raw" / config.sequence_name / "image_00" / "data_rect").iterdir())
    assert images == ["0000000000.png", "0000000001.png", "notes.png"]
    assert read_kitti360(tmp_path, config.sequence_name).frame_indices == [0, 1]


def test_bad_configs_are_refused(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="frames"):
        generate_sequence(tmp_path, dataclasses.replace(SMALL, frames=0))
    with pytest.raises(ValueError, match="cars"):
        generate_sequence(tmp_path, dataclasses.replace(SMALL, parked_cars=999, moving_cars=1))


def test_visibility_reports_occlusion_and_truncation(small: Path) -> None:
    sequence = read_kitti360(small, SMALL.sequence_name)
    renderer = Renderer(make_scene(SMALL), SMALL)
    occluded = truncated = 0
    for frame in sequence.frame_indices:
        ids, _ = sequence.instance_ids(frame)
        for value, seen in renderer.visibility(frame, sequence.frame(frame).cam_to_world, ids).items():
            assert 0.0 <= seen.occlusion <= 1.0 and 0.0 <= seen.truncation <= 1.0
            assert seen.visible_pixels == int((ids == value).sum())
            occluded += seen.occlusion > 0.2 and seen.visible_pixels > 50
            truncated += seen.truncation > 0.1 and seen.visible_pixels > 50
    assert occluded >= 3 and truncated >= 3
    written = json.loads((small / "synthetic" / SMALL.sequence_name / "visibility.json").read_text())
    assert sorted(written, key=int) == [str(f) for f in sequence.frame_indices]
    ids, _ = sequence.instance_ids(7)
    expected = renderer.visibility(7, sequence.frame(7).cam_to_world, ids)
    assert set(written["7"]) == {str(value) for value in expected}
    for value, seen in expected.items():
        assert written["7"][str(value)]["visible_pixels"] == seen.visible_pixels
        assert written["7"][str(value)]["occlusion"] == pytest.approx(seen.occlusion, abs=1e-6)


def test_shape_annotations_are_checked() -> None:
    """Canary: the jaxtyping annotations of the generator's public functions are enforced in tests."""
    from vsrd.data.synthetic import perturbed_poses

    with pytest.raises(Exception, match="perturbed_poses|shape|poses"):
        perturbed_poses(np.zeros((2, 3, 4)), 0.1, 0.1, np.random.default_rng(0))

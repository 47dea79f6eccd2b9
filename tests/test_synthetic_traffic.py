"""Moving cars of the synthetic generator: each behaviour moves as it claims (speeds and yaw rates
measured from consecutive ground-truth poses), no two cars overlap, and the per-frame ground truth
and masks of the ``moving`` preset survive the reader, export-gt and ``evaluate --objects moving``."""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import numpy as np
import pytest
import shapely.geometry
from synthetic_helpers import projected_gt_boxes

from vsrd.data.kitti360 import read_kitti360, read_kitti360_ground_truth
from vsrd.data.synthetic import SynthConfig, generate_sequence, make_scene
from vsrd.data.synthetic_config import MOVING_PRESET, scene_preset
from vsrd.data.synthetic_traffic import FRAME_RATE, VARIED_BEHAVIOURS, Rectangle, rectangles_overlap

MOVING = dataclasses.replace(SynthConfig(seed=0, progress=False), **MOVING_PRESET)


def _yaw(pose: np.ndarray) -> float:
    return math.atan2(pose[1, 0], pose[0, 0])


def _motion(car, road) -> tuple[np.ndarray, np.ndarray]:
    """(F - 1,) speeds (m/s) and yaw rates (rad/s) from consecutive GT poses (world frame); the
    yaw rate relative to the road's direction (what the behaviours claim: the road's gentle
    curve adds up to ~0.1 rad/s at 15 m/s)."""
    positions = car.poses[:, :2, 3]
    speeds = np.linalg.norm(np.diff(positions, axis=0), axis=1) * FRAME_RATE
    yaws = np.unwrap([_yaw(pose) for pose in car.poses])
    s, _ = road.to_road(positions)
    road_headings = np.unwrap(road.heading(s))
    return speeds, np.diff(yaws - road_headings) * FRAME_RATE


@pytest.fixture(scope="module", params=[0, 1, 2])
def scene(request):
    return make_scene(dataclasses.replace(MOVING, seed=request.param))


def _by_behaviour(scene) -> dict[str, object]:
    return {car.motion["behaviour"]: car for car in scene.cars if car.moving}


def test_the_moving_preset_has_every_behaviour(scene) -> None:
    moving = [car for car in scene.cars if car.moving]
    assert len(moving) == 7 >= 6
    assert [car.motion["behaviour"] for car in moving] == list(VARIED_BEHAVIOURS)
    claimed = [car.motion["speed_mps"] for car in moving]
    assert min(claimed) <= 5.0 and max(claimed) >= 12.0  # 2 to 15 m/s covered
    assert all(2.0 <= speed <= 15.0 for speed in claimed)
    assert scene.junction is not None


def test_constant_speed_cars_move_at_their_claimed_speed(scene) -> None:
    """Oncoming cars, the crossing car and the car ahead: speed from consecutive GT poses equals
    the claim (within 2 %: the road's curvature scales speeds off its centreline by ~1 %)."""
    ego_forward = scene.camera_to_world[:, :2, 2]
    for name, car in _by_behaviour(scene).items():
        if name in ("turning", "stopping"):
            continue
        speeds, yaw_rates = _motion(car, scene.road)
        np.testing.assert_allclose(speeds, car.motion["speed_mps"], rtol=0.02, err_msg=name)
        heading = car.poses[:, :2, 0]
        along_ego = np.einsum("fi,fi->f", heading, ego_forward)
        if name.startswith("oncoming"):
            assert (along_ego < -0.95).all(), name
        if name == "crossing":
            road = scene.road.heading(np.array(scene.junction))
            across = heading @ np.array([math.cos(road), math.sin(road)])
            assert np.abs(across).max() < 0.05  # perpendicular to the street at the junction
        assert np.abs(yaw_rates).max() < 0.01, name


def test_the_car_ahead_keeps_the_ego_speed_and_distance(scene) -> None:
    car = _by_behaviour(scene)["ahead_same_speed"]
    ego_speed = np.linalg.norm(np.diff(scene.camera_to_world[:, :2, 3], axis=0), axis=1) * FRAME_RATE
    speeds, _ = _motion(car, scene.road)
    np.testing.assert_allclose(speeds, ego_speed, rtol=1e-3)
    in_camera = [np.linalg.inv(cam)[:3, :3] @ pose[:3, 3] + np.linalg.inv(cam)[:3, 3]
                 for cam, pose in zip(scene.camera_to_world, car.poses)]
    distances = np.linalg.norm(in_camera, axis=1)
    assert distances.max() - distances.min() < 0.05  # stands still in the camera frame: the hard case
    assert car.motion["gap_m"] == pytest.approx(np.array(in_camera)[:, 2].mean(), abs=0.2)


def test_the_turning_car_turns_at_its_claimed_yaw_rate(scene) -> None:
    car = _by_behaviour(scene)["turning"]
    speeds, yaw_rates = _motion(car, scene.road)
    np.testing.assert_allclose(speeds, car.motion["speed_mps"], rtol=0.03)
    times = (np.arange(len(yaw_rates)) + 0.5) / FRAME_RATE
    turning = (times > car.motion["turn_start_time_s"] + 0.1) & (times < car.motion["turn_end_time_s"] - 0.1)
    assert turning.sum() >= 5
    np.testing.assert_allclose(yaw_rates[turning], car.motion["yaw_rate_rps"], rtol=0.05)
    assert car.motion["yaw_rate_rps"] < -0.4  # a real turn (clockwise: right)
    straight = (times < car.motion["turn_start_time_s"] - 0.1) | (times > car.motion["turn_end_time_s"] + 0.1)
    assert np.abs(yaw_rates[straight]).max(initial=0.0) < 0.01
    yaws = np.unwrap([_yaw(pose) for pose in car.poses])
    if times[0] < car.motion["turn_start_time_s"] and times[-1] > car.motion["turn_end_time_s"]:
        assert yaws[-1] - yaws[0] == pytest.approx(-math.pi / 2, abs=0.05)


def test_the_stopping_car_decelerates_to_a_standstill(scene) -> None:
    car = _by_behaviour(scene)["stopping"]
    speeds, _ = _motion(car, scene.road)
    assert speeds[0] == pytest.approx(car.motion["speed_mps"], rel=0.03)
    assert speeds[-1] < 0.05 and car.motion["final_speed_mps"] == 0.0
    stop_frame = car.motion["stop_time_s"] * FRAME_RATE
    assert stop_frame < len(speeds) - 2
    braking = np.diff(speeds) * FRAME_RATE
    while_braking = braking[(speeds[1:] > 1.0) & (speeds[:-1] < car.motion["speed_mps"] - 0.5)]
    assert len(while_braking) >= 3
    np.testing.assert_allclose(-while_braking, car.motion["deceleration_mps2"], rtol=0.1)
    assert np.array_equal(car.poses[-1], car.poses[-2])  # at rest


def _world_footprint(car, frame: int) -> shapely.geometry.Polygon:
    pose, (length, width, _) = car.poses[frame], car.shape.size_lwh
    corners = [pose[:2, 3] + pose[:2, 0] * sx * length / 2 + pose[:2, 1] * sy * width / 2
               for sx, sy in ((1, 1), (1, -1), (-1, -1), (-1, 1))]
    return shapely.geometry.Polygon(corners)


def test_no_two_cars_overlap_in_any_frame(scene) -> None:
    """Checked in the world frame with shapely, independently of the generator's own test."""
    for frame in range(len(scene.camera_to_world)):
        footprints = [_world_footprint(car, frame) for car in scene.cars]
        for i, first in enumerate(footprints):
            for second in footprints[i + 1:]:
                assert first.intersection(second).area < 1e-6, frame


def test_rectangle_overlap_agrees_with_shapely() -> None:
    rng = np.random.default_rng(0)
    for _ in range(200):
        centres, headings = rng.uniform(-3, 3, size=(2, 1, 2)), rng.uniform(-math.pi, math.pi, size=(2, 1))
        a, b = (Rectangle(centres[i], headings[i], 4.5, 1.8) for i in range(2))
        polygons = [shapely.geometry.Polygon(r.corners()[0]) for r in (a, b)]
        assert bool(rectangles_overlap(a, b, 0.0)[0]) == polygons[0].intersects(polygons[1])


def test_alternating_traffic_is_the_default_scene() -> None:
    """The default keeps the original alternating traffic: oncoming, then ahead, no side road."""
    scene = make_scene(SynthConfig(frames=10, parked_cars=2, moving_cars=2, progress=False))
    assert scene.junction is None
    assert [car.motion["behaviour"] for car in scene.cars if car.moving] == ["oncoming", "ahead"]


def test_too_short_a_drive_for_the_varied_traffic_is_a_clear_error() -> None:
    config = dataclasses.replace(MOVING, frames=2, scene=dataclasses.replace(
        MOVING.scene, traffic=dataclasses.replace(MOVING.scene.traffic, attempts=5, restarts=2)))
    with pytest.raises(ValueError, match="could not place 7 moving cars"):
        make_scene(config)


SMALL_MOVING = dataclasses.replace(MOVING, frames=30, half_resolution=True, seed=1)


@pytest.fixture(scope="module")
def rendered(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("synth_moving")
    summary = generate_sequence(root, SMALL_MOVING)
    assert summary.moving_cars == 7
    return root


def test_moving_ground_truth_is_per_frame_and_masks_follow_it(rendered: Path) -> None:
    sequence = read_kitti360(rendered, SMALL_MOVING.sequence_name)
    ground_truth = read_kitti360_ground_truth(rendered, SMALL_MOVING.sequence_name)
    traffic = json.loads((rendered / "synthetic" / SMALL_MOVING.sequence_name / "traffic.json").read_text())
    assert sorted(car["behaviour"] for car in traffic.values()) == sorted(VARIED_BEHAVIOURS)
    moving_ids = {int(value) for value in traffic}
    frames_per_id = {}
    for box in ground_truth.boxes:
        assert box.moving == (box.instance_id in moving_ids)
        if box.moving:
            frames_per_id.setdefault(box.instance_id, []).append(box.frame)
    assert all(sorted(f) == list(range(SMALL_MOVING.frames)) for f in frames_per_id.values())
    scene = make_scene(SMALL_MOVING)
    checked_moving = 0
    for frame in sequence.frame_indices:
        boxes = projected_gt_boxes(sequence, ground_truth, frame)
        for instance_id, instance in sequence.instances(frame).items():
            rows, cols = np.nonzero(instance.mask)
            x1, y1, x2, y2 = boxes[instance_id]  # every mask has its frame's GT box in view
            assert cols.min() >= x1 - 1e-3 and cols.max() <= x2 + 1e-3
            assert rows.min() >= y1 - 1e-3 and rows.max() <= y2 + 1e-3
            checked_moving += instance_id in moving_ids
    assert checked_moving >= 60
    for car in scene.cars:  # the XML's per-frame boxes are the scene's poses
        if car.moving:
            box = next(b for b in ground_truth.boxes if b.instance_id == car.value and b.frame == 17)
            np.testing.assert_allclose(box.centre, car.poses[17][:3, 3], atol=1e-6)


def test_export_gt_and_evaluate_moving_objects(rendered: Path, tmp_path: Path, capsys) -> None:
    from vsrd.cli import main

    main(["export-gt", "--root", str(rendered), "--sequence", SMALL_MOVING.sequence_name, "--out", str(tmp_path / "gt")])
    folder = tmp_path / "gt" / SMALL_MOVING.sequence_name
    flags = json.loads((folder / "moving.json").read_text())
    assert sum(sum(values) for values in flags.values()) >= 30
    predictions = tmp_path / "pred" / SMALL_MOVING.sequence_name
    predictions.mkdir(parents=True)
    for path in folder.glob("*.txt"):  # the ground truth itself, scored 1: AP must be 100 for moving cars
        lines = [line + " 1.0" for line in path.read_text().splitlines() if line.strip()]
        (predictions / path.name).write_text("".join(line + "\n" for line in lines))
    main(["evaluate", "--gt", str(tmp_path / "gt"), "--pred", str(tmp_path / "pred"), "--objects", "moving",
          "--json", str(tmp_path / "ap.json"), "--config.recall-sets", "AP40"])
    results = json.loads((tmp_path / "ap.json").read_text())
    text = json.dumps(results)
    assert "100.0" in text and capsys.readouterr().out


def test_the_moving_preset_from_the_command_line(tmp_path: Path) -> None:
    from vsrd.commands.synth import Synth

    command = Synth(root=tmp_path, preset="moving", config=SynthConfig(frames=40, seed=2))
    resolved = command.resolved()
    assert resolved.traffic == "varied" and resolved.moving_cars == 7 and resolved.parked_cars == 14
    assert resolved.frames == 40 and resolved.seed == 2  # given options win over the preset
    assert scene_preset(SynthConfig(), "demo").frames == 48
    import tyro

    parsed = tyro.cli(Synth, args=["--root", str(tmp_path), "--preset", "moving", "--moving-cars", "6", "--no-progress"])
    assert parsed.resolved().moving_cars == 6 and parsed.resolved().traffic == "varied"
    assert parsed.resolved().progress is False

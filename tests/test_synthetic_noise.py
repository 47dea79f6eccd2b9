"""Segmenter-like mask noise and pose drift of ``vsrd synth``: each option does what its help says
(one measurable property each), everything is off by default, and the same seed gives the same
bytes. Pure functions on hand-made masks, plus one small generated sequence."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import cv2
import numpy as np
import pytest

from vsrd.data import kitti360_layout as layout
from vsrd.data.export_gt import export_ground_truth
from vsrd.data.kitti360 import read_kitti360
from vsrd.data.kitti_labels import read_kitti_labels
from vsrd.data.synthetic import SynthConfig, drifting_poses, generate_sequence, noisy_instance_map
from vsrd.data.synthetic_config import SEGMENTER_MASK_NOISE, mask_noise_preset
from vsrd.data.synthetic_noise import TrackNoise, has_mask_noise
from vsrd.data.synthetic_segmenter import (
    CAR_VALUE_LOW,
    jittered_boundary,
    low_resolution_head,
    miss_probability,
    one_frame_ids,
    track_id_schedule,
)

PLAIN = SynthConfig(progress=False)


def _disk(radius: float, size: int = 200) -> np.ndarray:
    rows, cols = np.mgrid[:size, :size]
    return (rows - size / 2) ** 2 + (cols - size / 2) ** 2 <= radius**2


def _map(*masks: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Instance map (road = 7000 elsewhere) of masks as cars 1, 2, ... (later ones nearer)."""
    values = np.full(masks[0].shape, 7000, dtype=np.int64)
    distance = np.full(masks[0].shape, 50.0)
    for index, mask in enumerate(masks):
        values[mask] = CAR_VALUE_LOW + index + 1
        distance[mask] = 20.0 - index
    return values, distance


def test_everything_is_off_by_default() -> None:
    assert not has_mask_noise(PLAIN)
    assert has_mask_noise(mask_noise_preset(PLAIN, "segmenter"))
    for name in SEGMENTER_MASK_NOISE:
        assert getattr(PLAIN, name) != SEGMENTER_MASK_NOISE[name] or name == "mask_jitter_scale_px"
    assert PLAIN.pose_drift_translation == PLAIN.pose_drift_rotation == 0.0


def test_low_resolution_head_removes_details_finer_than_its_cells() -> None:
    """A 100 px square with a 1 px wide antenna: a 28x28 head (cells of ~4 px) drops the antenna
    and keeps the square (IoU > 0.95); applying the head again changes almost nothing."""
    mask = np.zeros((160, 160), dtype=bool)
    mask[40:140, 30:130] = True
    mask[10:40, 80] = True  # antenna, 1 px wide
    head = low_resolution_head(mask, 28)
    assert not head[10:34, 78:83].any()
    square = mask.copy()
    square[10:40, 80] = False
    assert (head & square).sum() / (head | square).sum() > 0.95
    assert (low_resolution_head(head, 28) != head).sum() < 0.01 * head.sum()
    assert np.array_equal(low_resolution_head(mask, 0), mask)  # 0 = off


def test_boundary_jitter_moves_the_boundary_by_its_amplitude_smoothly() -> None:
    """A disk of radius 60 with 3 px jitter at an 8 px scale: the radius along 360 directions
    varies with a standard deviation near 3 px, and neighbouring directions (1 px apart on the
    boundary) move alike (correlation > 0.8)."""
    disk = _disk(60.0)
    jittered = jittered_boundary(disk, 3.0, 8.0, np.random.default_rng(1))
    angles = np.radians(np.arange(360))
    radii = []
    for angle in angles:
        steps = np.arange(0, 90, 0.25)
        rows = np.clip(np.round(100 + steps * np.sin(angle)).astype(int), 0, 199)
        cols = np.clip(np.round(100 + steps * np.cos(angle)).astype(int), 0, 199)
        inside = jittered[rows, cols]
        radii.append(steps[np.argmin(inside)] if not inside.all() else steps[-1])
    offsets = np.array(radii) - 60.0
    assert 1.8 < offsets.std() < 4.5
    assert np.corrcoef(offsets, np.roll(offsets, 1))[0, 1] > 0.8
    assert np.array_equal(jittered_boundary(disk, 0.0, 8.0, np.random.default_rng(1)), disk)


def test_missed_masks_get_likelier_as_they_shrink() -> None:
    """Drop rate of small (area ~80 px) and large (~2800 px) masks with A = 400 over 300 frames
    matches exp(-area / A): ~0.82 and ~0.001."""
    config = dataclasses.replace(PLAIN, mask_miss_area_px=400.0)
    small, large = _disk(5.0, 200), np.roll(_disk(30.0, 200), 50, axis=1)
    small = np.roll(small, -60, axis=1)
    values, distance = _map(small, large)
    areas = [int(small.sum()), int(large.sum())]
    kept = np.zeros(2)
    trials = 300
    for seed in range(trials):
        noisy = noisy_instance_map(values, distance, config, np.random.default_rng(seed), np.random.default_rng([9, seed]))
        kept += [(noisy == CAR_VALUE_LOW + 1).any(), (noisy == CAR_VALUE_LOW + 2).any()]
    missed = 1 - kept / trials
    expected = [miss_probability(area, 400.0) for area in areas]
    assert missed[0] == pytest.approx(expected[0], abs=0.07) and expected[0] > 0.75
    assert missed[1] <= 0.02
    assert miss_probability(100.0, 0.0) == 0.0  # 0 = off


def test_id_switches_persist_along_the_track() -> None:
    """With switch probability 0.1 over 200 frames a track takes ~20 new ids, each held over one
    contiguous run of frames, never given to another car."""
    values = [CAR_VALUE_LOW + 1, CAR_VALUE_LOW + 2]
    schedule, next_id = track_id_schedule(values, 200, 0.1, 3, np.random.default_rng(0))
    runs = {}
    for frame in range(200):
        for value in values:
            runs.setdefault(schedule[frame][value], []).append(frame)
    for written, frames in runs.items():
        assert frames == list(range(frames[0], frames[-1] + 1))  # contiguous
    per_car = [len({schedule[f][v] for f in range(200)}) for v in values]
    assert all(10 <= count <= 32 for count in per_car)
    assert next_id == 3 + sum(per_car) - 2
    assert all(schedule[0][v] == v for v in values)  # the first frame keeps the true id
    off, _ = track_id_schedule(values, 50, 0.0, 3, np.random.default_rng(0))
    assert all(off[f][v] == v for f in range(50) for v in values)


def test_splits_cut_a_mask_into_two_ids_covering_it() -> None:
    config = dataclasses.replace(PLAIN, mask_split_probability=1.0)
    mask = np.zeros((120, 200), dtype=bool)
    mask[30:90, 40:160] = True
    values, distance = _map(mask)
    spare = one_frame_ids(0, 10)
    noisy = noisy_instance_map(values, distance, config, np.random.default_rng(0), np.random.default_rng(1),
                               TrackNoise({}, spare))
    first, second = noisy == CAR_VALUE_LOW + 1, noisy == spare[0]
    assert first.sum() > 0.15 * mask.sum() and second.sum() > 0.15 * mask.sum()
    assert np.array_equal(first | second, mask) and not (first & second).any()


def test_false_positive_blobs_come_at_the_requested_rate_off_the_cars() -> None:
    config = dataclasses.replace(PLAIN, mask_false_positives=2.0)
    car = np.zeros((188, 704), dtype=bool)
    car[100:160, 300:420] = True
    values, distance = _map(car)
    counts = []
    for frame in range(150):
        spare = one_frame_ids(frame, 5)
        noisy = noisy_instance_map(values, distance, config, np.random.default_rng(frame),
                                   np.random.default_rng([3, frame]), TrackNoise({}, spare))
        assert np.array_equal(noisy[car], values[car])  # the car stays whole
        new = {int(v) for v in np.unique(noisy)} & set(spare)
        counts.append(len(new))
        assert all(((noisy == value) & car).sum() == 0 for value in new)
    assert np.mean(counts) == pytest.approx(2.0, abs=0.35)


def test_touching_neighbours_merge_under_the_nearer_id() -> None:
    left, right = np.zeros((100, 200), dtype=bool), np.zeros((100, 200), dtype=bool)
    left[30:70, 20:100] = True
    right[30:70, 101:180] = True  # 1 px gap
    far_away = np.zeros((100, 200), dtype=bool)
    far_away[80:95, 185:199] = True
    values, distance = _map(left, right, far_away)
    merged = noisy_instance_map(values, distance, dataclasses.replace(PLAIN, mask_merge_probability=1.0),
                                np.random.default_rng(0), np.random.default_rng(0))
    assert not (merged == CAR_VALUE_LOW + 1).any()  # the farther car's pixels...
    assert np.array_equal(merged == CAR_VALUE_LOW + 2, left | right)  # ...join the nearer one
    assert np.array_equal(merged == CAR_VALUE_LOW + 3, far_away)  # not touching: kept apart


def _straight_poses(frames: int) -> np.ndarray:
    poses = np.repeat(np.eye(4)[None], frames, axis=0)
    poses[:, 0, 3] = np.arange(frames)
    return poses


def test_pose_drift_is_a_random_walk() -> None:
    """Steps of 1 cm: the first pose is exact, consecutive errors differ by ~1 cm per axis, and
    the spread of the error at frame 100 over 40 runs is ~10 cm (sqrt(100) steps)."""
    poses = _straight_poses(101)
    errors = np.array([drifting_poses(poses, 0.01, 0.0, np.random.default_rng(seed))[:, :3, 3] - poses[:, :3, 3]
                       for seed in range(40)])
    assert np.abs(errors[:, 0]).max() == 0.0
    assert np.diff(errors, axis=1).std() == pytest.approx(0.01, rel=0.1)
    assert errors[:, 100].std() == pytest.approx(0.1, rel=0.3)
    assert errors[:, 10].std() < 0.5 * errors[:, 100].std()
    rotated = drifting_poses(poses, 0.0, 0.1, np.random.default_rng(0))
    angle = math.degrees(np.linalg.norm(cv2.Rodrigues(rotated[100, :3, :3])[0]))
    assert 0.2 < angle < 4.0  # ~0.1 deg * sqrt(3 * 100)


SMALL = SynthConfig(seed=5, frames=4, parked_cars=6, moving_cars=1, half_resolution=True, progress=False)


def test_segmenter_noise_is_deterministic_and_changes_only_masks_and_poses(tmp_path: Path) -> None:
    noisy = dataclasses.replace(mask_noise_preset(SMALL, "segmenter"), pose_drift_translation=0.01)
    generate_sequence(tmp_path / "clean", SMALL)
    generate_sequence(tmp_path / "a", noisy)
    generate_sequence(tmp_path / "b", dataclasses.replace(noisy, workers=1))
    files = sorted(p.relative_to(tmp_path / "a") for p in (tmp_path / "a").rglob("*") if p.is_file())
    changed = set()
    for relative in files:
        assert (tmp_path / "a" / relative).read_bytes() == (tmp_path / "b" / relative).read_bytes(), relative
        clean = tmp_path / "clean" / relative
        if not clean.is_file() or (tmp_path / "a" / relative).read_bytes() != clean.read_bytes():
            changed.add(relative.parts[0])
    assert changed == {"data_2d_semantics", "data_poses", "synthetic"}  # synthetic: config.json, instance_exact


def test_ground_truth_of_noisy_masks_comes_from_the_exact_maps(tmp_path: Path) -> None:
    """A car the noisy masks miss is still in the ground truth: the exact maps are written beside
    (evaluation only) and the export reads them, so the noisy twin's labels equal the clean one's."""
    noisy = dataclasses.replace(mask_noise_preset(SMALL, "segmenter"), mask_drop_probability=0.3)
    generate_sequence(tmp_path / "clean", SMALL)
    generate_sequence(tmp_path / "noisy", noisy)
    name = SMALL.sequence_name
    exact = sorted(layout.exact_instance_dir(tmp_path / "noisy", name).glob("*.png"))
    assert [p.name for p in exact] == [layout.frame_file_name(f) for f in range(SMALL.frames)]
    for path in exact:
        assert path.read_bytes() == (layout.instance_dir(tmp_path / "clean", name) / path.name).read_bytes()
    assert not layout.exact_instance_dir(tmp_path / "clean", name).exists()
    for root in ("clean", "noisy"):
        export_ground_truth(tmp_path / root, name, tmp_path / f"gt-{root}", progress=False)
    clean_files = sorted((tmp_path / "gt-clean" / name).iterdir())
    for path in clean_files:
        assert (tmp_path / "gt-noisy" / name / path.name).read_text() == path.read_text(), path.name
    sequence = read_kitti360(tmp_path / "noisy", name)
    masks = sum(len(sequence.instances(f)) for f in sequence.frame_indices)
    boxes = sum(len(read_kitti_labels(p)) for p in clean_files if p.suffix == ".txt")
    assert masks < boxes  # the noisy masks did miss cars (else the test could not fail)


def _files(root: Path) -> dict[Path, bytes]:
    return {p.relative_to(root): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def test_noise_seed_redraws_the_noise_of_the_same_scene(tmp_path: Path) -> None:
    """``noise_seed``: another value keeps the scene (boxes, images, exact instance maps, true
    poses, traffic, visibility) byte for byte and redraws the noisy masks and recorded poses;
    None is ``seed`` (the same bytes as an explicit ``noise_seed=seed``, and a config.json
    without the field, as before it existed)."""
    noisy = dataclasses.replace(mask_noise_preset(SMALL, "segmenter"), pose_noise_translation=0.05,
                                pose_noise_rotation=0.2, pose_drift_translation=0.01)
    assert noisy.noise_seed is None
    runs = {"none": noisy, "same": dataclasses.replace(noisy, noise_seed=SMALL.seed),
            "other": dataclasses.replace(noisy, noise_seed=SMALL.seed + 1)}
    files = {}
    for name, config in runs.items():
        generate_sequence(tmp_path / name, config)
        files[name] = _files(tmp_path / name)
    seq = SMALL.sequence_name
    config_file = Path("synthetic", seq, "config.json")
    assert '"noise_seed"' not in files["none"][config_file].decode()
    assert '"noise_seed": 6' in files["other"][config_file].decode()
    assert files["none"].keys() == files["same"].keys() == files["other"].keys()
    assert {k for k in files["none"] if files["none"][k] != files["same"][k]} == {config_file}
    changed = {k for k in files["none"] if files["none"][k] != files["other"][k]}
    root = tmp_path / "none"
    instance_maps = {p.relative_to(root) for p in layout.instance_dir(root, seq).glob("*.png")}
    pose_files = {Path("data_poses", seq, "cam0_to_world.txt"), Path("data_poses", seq, "poses.txt")}
    assert changed == instance_maps | pose_files | {config_file}  # every noisy map differs
    exact = {p.relative_to(root) for p in layout.exact_instance_dir(root, seq).glob("*.png")}
    assert len(exact) == SMALL.frames and Path("data_poses", seq, "cam0_to_world_true.txt") in files["none"]

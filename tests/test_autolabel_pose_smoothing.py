"""Poses smoothed along the drive (vsrd.autolabel.pose_smoothing): a smooth drive stays, per-frame
jitter shrinks, and labeling reads the smoothed poses."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from vsrd.autolabel.config import RobustConfig, robust_preset
from vsrd.autolabel.pose_smoothing import pose_differences, smooth_sequence_poses, smoothed_cam_to_world
from vsrd.autolabel.run import as_labeled
from vsrd.data.sequence import Frame, Sequence
from vsrd.data.synthetic_noise import perturbed_poses


def arc_drive(frames: int = 60, speed: float = 10.0, radius: float = 60.0, rate: float = 10.0):
    """(N, 4, 4) camera-to-world poses of a camera driving a circle of ``radius`` m at ``speed``
    m/s (looking along its heading: camera z forward, y down, x right; world z up), and times."""
    times = np.arange(frames) / rate
    heading = speed * times / radius
    poses = np.tile(np.eye(4), (frames, 1, 1))
    for i, a in enumerate(heading):
        forward = np.array([np.cos(a), np.sin(a), 0.0])
        down = np.array([0.0, 0.0, -1.0])
        right = np.cross(down, forward)
        poses[i, :3, :3] = np.stack([right, down, forward], axis=1)
        poses[i, :3, 3] = radius * np.array([np.sin(a), 1 - np.cos(a), 0.0]) + [0, 0, 1.55]
    return poses, times


def jittered(poses: np.ndarray, metres: float, degrees: float, seed: int = 0) -> np.ndarray:
    """Independent per-frame noise in each camera frame (as ``vsrd synth --pose-noise``)."""
    return perturbed_poses(poses, metres, degrees, np.random.default_rng(seed))


def errors(poses: np.ndarray, truth: np.ndarray) -> tuple[float, float]:
    """Mean position (m) and rotation (degrees) error."""
    metres, degrees = pose_differences(poses, truth)
    return float(metres.mean()), float(degrees.mean())


def test_a_smooth_drive_stays_where_it_is():
    poses, times = arc_drive()
    metres, degrees = errors(smoothed_cam_to_world(poses, times, 12), poses)
    assert metres < 2e-3 and degrees < 1e-2  # a quadratic follows a 60 m circle at 10 m/s


def test_per_frame_jitter_shrinks_about_threefold():
    truth, times = arc_drive()
    noisy = jittered(truth, 0.05, 0.2)
    before = errors(noisy, truth)
    after = errors(smoothed_cam_to_world(noisy, times, 12), truth)
    assert after[0] < before[0] / 2.5 and after[1] < before[1] / 2.5
    wider = errors(smoothed_cam_to_world(noisy, times, 6), truth)
    assert after[0] < wider[0] < before[0] and after[1] < wider[1] < before[1]


def test_results_are_rigid_and_off_means_unchanged():
    truth, times = arc_drive(frames=20)
    noisy = jittered(truth, 0.05, 0.2)
    smoothed = smoothed_cam_to_world(noisy, times, 5)
    rotations = smoothed[:, :3, :3]
    assert np.allclose(np.einsum("nji,njk->nik", rotations, rotations), np.eye(3), atol=1e-9)
    assert np.allclose(np.linalg.det(rotations), 1.0)
    assert np.allclose(smoothed[:, 3], [0, 0, 0, 1])
    assert np.array_equal(smoothed_cam_to_world(noisy, times, 0), noisy)
    assert np.array_equal(smoothed_cam_to_world(noisy[:1], times[:1], 5), noisy[:1])


def test_the_fit_is_in_time_so_uneven_frames_keep_a_parabola():
    times = np.array([0.0, 0.1, 0.2, 0.5, 0.6, 1.3, 1.4, 1.5])  # frames dropped in between
    poses = np.tile(np.eye(4), (len(times), 1, 1))
    poses[:, :3, 3] = np.stack([3 * times**2, -times, 0.5 * times**2 + times], axis=1)
    assert np.allclose(smoothed_cam_to_world(poses, times, 3), poses, atol=1e-9)
    with pytest.raises(ValueError, match="expected"):
        smoothed_cam_to_world(poses[:, :3], times, 3)


def sequence_with(poses: np.ndarray, times: np.ndarray) -> Sequence:
    return Sequence(name="drive", intrinsics=np.eye(3), image_size=(10, 10),
                    frames=[Frame(i, Path(f"/nonexistent/{i}.png"), Path(f"/nonexistent/{i}.png"),
                                  pose, float(t)) for i, (pose, t) in enumerate(zip(poses, times))],
                    decode_instances=lambda raw: (raw, {}))


def test_labeling_reads_the_smoothed_poses(caplog):
    truth, times = arc_drive(frames=30)
    noisy = jittered(truth, 0.05, 0.2)
    sequence = sequence_with(noisy, times)
    assert smooth_sequence_poses(sequence, 0) is sequence
    off = dataclasses.replace(robust_preset(), robust=dataclasses.replace(
        robust_preset().robust, pose_smoothing_frames=0, relink_max_gap=0, split_max_gap=0))
    assert as_labeled(sequence, off) is sequence
    on = dataclasses.replace(off, robust=dataclasses.replace(off.robust, pose_smoothing_frames=8))
    with caplog.at_level("INFO", logger="vsrd.autolabel.pose_smoothing"):
        read = as_labeled(sequence, on)
    assert "poses smoothed over 8 frames" in caplog.text
    expected = smoothed_cam_to_world(noisy, times, 8)
    assert np.allclose(np.stack([frame.cam_to_world for frame in read.frames]), expected)
    assert [f.index for f in read.frames] == [f.index for f in sequence.frames]
    assert np.array_equal(sequence.frames[3].cam_to_world, noisy[3])  # the input is left alone
    assert errors(expected, truth)[1] < errors(noisy, truth)[1] / 2
    assert RobustConfig().pose_smoothing_frames == 0  # off unless asked for (released code)

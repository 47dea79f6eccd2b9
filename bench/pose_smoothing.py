"""Pose smoothing (``RobustConfig.pose_smoothing_frames``): how much per-frame jitter it removes
and how far it bends a sharp turn, per half window and degree.

Two kinds of drive, 10 Hz, the camera looking along its heading 1.55 m above the road:

- jitter: a 60 m circle at 10 m/s for 20 s with independent noise of 5 cm and 0.2 degrees per
  axis in each camera frame (the bench's ``pose`` noise); mean error against the true poses,
  over ``--draws`` noise draws;
- turns: exact poses through a 90 degree turn whose yaw rate ramps up and down (speed, turn
  radius, ramp time per row); the largest and the mean change smoothing makes (all of it is
  error, the poses being exact).

The bench street's own true trajectory and a draw's noisy poses are read when ``--data`` names
a data set folder of ``bench/autolabel_robust.py`` (its ``pose@3``, say).

    python bench/pose_smoothing.py [--data /tmp/vsrd-robust/data/pose@3]

Numbers, no timings; they depend only on the seeds (deterministic).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from vsrd.autolabel.pose_smoothing import pose_differences, smoothed_cam_to_world
from vsrd.data.synthetic_noise import perturbed_poses

RATE = 10.0
SETTINGS = ((6, 2), (8, 2), (12, 2), (12, 4))
"""(half window, degree) rows."""
TURNS = ((5.0, 10.0, 1.0), (10.0, 30.0, 1.0), (3.0, 6.0, 0.5))
"""(speed m/s, turn radius m, yaw-rate ramp s) of the turn rows."""


def camera_poses(xy: np.ndarray, yaw: np.ndarray) -> np.ndarray:
    """(N, 4, 4) camera-to-world: camera x right, y down, z along the heading; world z up."""
    poses = np.tile(np.eye(4), (len(yaw), 1, 1))
    for i, (position, a) in enumerate(zip(xy, yaw)):
        forward = np.array([np.cos(a), np.sin(a), 0.0])
        down = np.array([0.0, 0.0, -1.0])
        poses[i, :3, :3] = np.stack([np.cross(down, forward), down, forward], axis=1)
        poses[i, :3, 3] = [position[0], position[1], 1.55]
    return poses


def circle(seconds: float = 20.0, speed: float = 10.0, radius: float = 60.0):
    times = np.arange(int(seconds * RATE)) / RATE
    heading = speed * times / radius
    xy = radius * np.stack([np.sin(heading), 1 - np.cos(heading)], axis=1)
    return camera_poses(xy, heading), times


def turn(speed: float, radius: float, ramp: float, seconds: float = 12.0):
    """A 90 degree turn starting at 4 s: the yaw rate ramps to ``speed / radius`` over ``ramp``
    seconds, holds, and ramps down so the heading ends at 90 degrees."""
    times = np.arange(int(seconds * RATE)) / RATE
    peak = speed / radius
    yaw, rate, position = 0.0, 0.0, np.zeros(2)
    yaws, xy = [], []
    for t in times:
        if t >= 4 and yaw < np.pi / 2 - peak * ramp / 2:
            rate = min(peak, rate + peak / ramp / RATE)
        elif yaw >= np.pi / 2 - peak * ramp / 2:
            rate = max(0.0, rate - peak / ramp / RATE)
        yaws.append(yaw)
        xy.append(position.copy())
        yaw += rate / RATE
        position = position + speed / RATE * np.array([np.cos(yaw), np.sin(yaw)])
    return camera_poses(np.array(xy), np.array(yaws)), times


def jittered(poses: np.ndarray, metres: float, degrees: float, seed: int) -> np.ndarray:
    """The synthetic generator's per-frame pose noise (``vsrd synth --pose-noise``)."""
    return perturbed_poses(poses, metres, degrees, np.random.default_rng(seed))


def differences(poses: np.ndarray, truth: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per frame: position (cm) and rotation (degrees) difference."""
    metres, degrees = pose_differences(poses, truth)
    return 100 * metres, degrees


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--draws", type=int, default=5)
    parser.add_argument("--data", type=Path, default=None,
                        help="a data set folder of bench/autolabel_robust.py with true poses")
    args = parser.parse_args()
    truth, times = circle()
    print("Jitter (5 cm / 0.2 deg per frame), mean error over", args.draws, "draws, cm / deg:")
    print("| half window, degree | position cm | rotation deg |\n|---|---|---|")
    raw = [differences(jittered(truth, 0.05, 0.2, seed), truth) for seed in range(args.draws)]
    print(f"| none | {np.mean([r[0].mean() for r in raw]):.2f} | {np.mean([r[1].mean() for r in raw]):.3f} |")
    for half, degree in SETTINGS:
        rows = [differences(smoothed_cam_to_world(jittered(truth, 0.05, 0.2, seed), times, half, degree), truth)
                for seed in range(args.draws)]
        print(f"| {half}, {degree} | {np.mean([r[0].mean() for r in rows]):.2f} | "
              f"{np.mean([r[1].mean() for r in rows]):.3f} |")
    print("\nExact 90 degree turns: what smoothing changes (all error), max / mean:")
    print("| speed m/s, radius m, ramp s | " + " | ".join(f"{h}, {d}: cm, deg" for h, d in SETTINGS)
          + " |\n|---|" + "---|" * len(SETTINGS))
    for speed, radius, ramp in TURNS:
        poses, times_turn = turn(speed, radius, ramp)
        cells = []
        for half, degree in SETTINGS:
            cm, deg = differences(smoothed_cam_to_world(poses, times_turn, half, degree), poses)
            cells.append(f"{cm.max():.1f} / {cm.mean():.2f}, {deg.max():.2f} / {deg.mean():.3f}")
        print(f"| {speed:g}, {radius:g}, {ramp:g} | " + " | ".join(cells) + " |")
    if args.data is not None:
        from vsrd.data.export_gt import read_true_poses
        from vsrd.data.kitti360 import read_kitti360

        name = "2013_05_28_drive_0000_sync"
        sequence = read_kitti360(args.data, name)
        true = read_true_poses(args.data, name)
        given = np.stack([frame.cam_to_world for frame in sequence.frames])
        exact = np.stack([true[frame.index] for frame in sequence.frames])
        stamps = np.array([sequence.timestamp(frame.index) for frame in sequence.frames])
        print(f"\n{args.data}: mean error of its poses against the true ones, cm / deg")
        print("| half window, degree | given poses | true poses smoothed |\n|---|---|---|")
        cm, deg = differences(given, exact)
        print(f"| none | {cm.mean():.2f} / {deg.mean():.3f} | 0 / 0 |")
        for half, degree in SETTINGS:
            cm, deg = differences(smoothed_cam_to_world(given, stamps, half, degree), exact)
            tcm, tdeg = differences(smoothed_cam_to_world(exact, stamps, half, degree), exact)
            print(f"| {half}, {degree} | {cm.mean():.2f} / {deg.mean():.3f} | {tcm.mean():.3f} / {tdeg.mean():.4f} |")


if __name__ == "__main__":
    main()

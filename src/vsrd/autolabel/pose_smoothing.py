"""Camera poses smoothed along the drive before labeling (``RobustConfig.pose_smoothing_frames``).

Visual odometry and SfM poses jitter from frame to frame: a few centimetres and a fraction of a
degree each (the issue's 5 cm / 0.2 degrees). The trajectory of a car's camera does not: at
10 Hz it is a smooth curve in time. A pitch error of 0.2 degrees moves a far car's ground
contact by about 2 px, which at 40 m is metres of depth, and every source view of a target
brings its own; the fit can only average them.

:func:`smoothed_cam_to_world` replaces each frame's pose with a local polynomial fit (degree 2
by default, in time) over its ``half_window`` neighbours on each side, evaluated at its own
time: the camera centre per world axis, and the rotation as rotation vectors relative to the
frame's own rotation (small angles: their components are smooth in time as the rotation is).
A quadratic reproduces a constant acceleration and a constant yaw acceleration exactly, so a
smooth drive is left as it is (the bench street's true trajectory moves by under 1 mm and
0.001 degrees at ``half_window=12``) while independent noise shrinks about threefold (the
bench's ``pose@3`` poses: 8.3 cm / 0.32 degrees mean error -> 2.8 cm / 0.10 degrees). Drift
(a random walk) is smooth itself and stays. Near the sequence's ends the window is one-sided
and the noise shrinks less. A sharp manoeuvre within the window (a turn's onset) is bent a
little: on accurate poses (KITTI-360's) leave it off (the default, as the released code).

:func:`smooth_sequence_poses` gives a :class:`~vsrd.data.sequence.Sequence` whose frames carry
the smoothed poses: labeling, fusion and the labels' camera frames then all use them.

Frames: camera (rectified cam0) to world, metres; times in seconds.
"""

from __future__ import annotations

import dataclasses
import logging

import numpy as np
from scipy.spatial.transform import Rotation

from vsrd.data.sequence import Sequence

log = logging.getLogger(__name__)


def smoothed_cam_to_world(
    cam_to_world: np.ndarray, times: np.ndarray, half_window: int, degree: int = 2
) -> np.ndarray:
    """(N, 4, 4) poses smoothed by a local polynomial fit (module docstring).

    Args:
        cam_to_world: (N, 4, 4) rigid camera-to-world transforms, in time order.
        times: (N,) capture times in seconds (only differences matter), increasing.
        half_window: neighbours on each side in the fit (by position in the list); 0 = the
            poses unchanged.
        degree: the polynomial's degree; lowered where a window has fewer frames.

    Returns:
        (N, 4, 4) float64 rigid transforms.

    >>> t = np.arange(5.0)
    >>> poses = np.tile(np.eye(4), (5, 1, 1)); poses[:, 0, 3] = t ** 2
    >>> (smoothed_cam_to_world(poses, t, 2)[:, 0, 3].round(6) + 0.0).tolist()  # a parabola stays
    [0.0, 1.0, 4.0, 9.0, 16.0]
    """
    poses = np.asarray(cam_to_world, dtype=np.float64)
    times = np.asarray(times, dtype=np.float64)
    if poses.ndim != 3 or poses.shape[1:] != (4, 4) or times.shape != (len(poses),):
        raise ValueError(f"expected (N, 4, 4) poses and (N,) times, got {poses.shape} and {times.shape}")
    out = poses.copy()
    if half_window <= 0 or len(poses) < 2:
        return out
    for i in range(len(poses)):
        lo, hi = max(0, i - half_window), min(len(poses), i + half_window + 1)
        t = times[lo:hi] - times[i]
        vandermonde = np.vander(t / max(np.abs(t).max(), 1e-9), min(degree, hi - lo - 1) + 1)
        centres, *_ = np.linalg.lstsq(vandermonde, poses[lo:hi, :3, 3], rcond=None)
        own = poses[i, :3, :3]
        relative = Rotation.from_matrix(np.einsum("ji,njk->nik", own, poses[lo:hi, :3, :3]))
        rotvecs, *_ = np.linalg.lstsq(vandermonde, relative.as_rotvec(), rcond=None)
        out[i, :3, 3] = centres[-1]  # the constant term: the fit at t = 0
        out[i, :3, :3] = own @ Rotation.from_rotvec(rotvecs[-1]).as_matrix()
    return out


def smooth_sequence_poses(sequence: Sequence, half_window: int) -> Sequence:
    """``sequence`` with each frame's ``cam_to_world`` smoothed (:func:`smoothed_cam_to_world`,
    in capture time); ``sequence`` itself when ``half_window`` is 0. Logs the mean change."""
    if half_window <= 0 or len(sequence.frames) < 2:
        return sequence
    poses = np.stack([frame.cam_to_world for frame in sequence.frames])
    times = np.array([sequence.timestamp(frame.index) for frame in sequence.frames])
    key = (sequence.name, half_window, poses.tobytes(), times.tobytes())
    if key not in _SMOOTHED:
        _SMOOTHED.clear()  # one sequence at a time: a long sequence's key is large
        _SMOOTHED[key] = smoothed = smoothed_cam_to_world(poses, times, half_window)
        _log_change(sequence.name, half_window, poses, smoothed)
    frames = [dataclasses.replace(frame, cam_to_world=pose.copy())
              for frame, pose in zip(sequence.frames, _SMOOTHED[key])]
    return dataclasses.replace(sequence, frames=frames)


_SMOOTHED: dict[tuple, np.ndarray] = {}
"""The last sequence's smoothed poses by (name, half window, poses, times): every target of a
run reads the sequence through :func:`smooth_sequence_poses`."""


def pose_differences(poses: np.ndarray, reference: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per frame, how far (N, 4, 4) ``poses`` are from ``reference``: camera centre distance
    (metres, (N,)) and relative rotation angle (degrees, (N,)).

    >>> turned = np.eye(4)[None].copy(); turned[0, :3, :3] = Rotation.from_euler("z", 2, degrees=True).as_matrix()
    >>> [float(np.round(d[0], 6)) for d in pose_differences(turned, np.eye(4)[None])]
    [0.0, 2.0]
    """
    metres = np.linalg.norm(poses[:, :3, 3] - reference[:, :3, 3], axis=1)
    relative = np.einsum("nji,njk->nik", reference[:, :3, :3], poses[:, :3, :3])
    return metres, np.degrees(np.linalg.norm(Rotation.from_matrix(relative).as_rotvec(), axis=1))


def _log_change(name: str, half_window: int, poses: np.ndarray, smoothed: np.ndarray) -> None:
    moved, turned = pose_differences(smoothed, poses)
    log.info("%s: poses smoothed over %d frames each side: moved by %.1f cm and %.3f degrees on "
             "average (at most %.1f cm, %.3f degrees)", name, half_window,
             100 * moved.mean(), turned.mean(), 100 * moved.max(), turned.max())

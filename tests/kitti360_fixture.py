"""A hand-written, tiny KITTI-360-layout sequence for reader tests (independent of the generator).

One static car 12 m ahead, camera driving along world +x at 1 m per frame. The instance mask of
the car is the filled rectangle of its projected box, so mask box == projected box exactly.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
from PIL import Image

from vsrd import geometry

SEQUENCE = "2013_05_28_drive_0000_sync"
WIDTH, HEIGHT = 200, 100
INTRINSICS = np.array([[100.0, 0.0, 100.0], [0.0, 100.0, 50.0], [0.0, 0.0, 1.0]])
# Camera axes in the world (z up): camera z = world x, camera x = world -y, camera y = world -z.
CAMERA_AXES = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
CAR_CENTRE_WORLD = np.array([14.0, -1.0, 0.75])
CAR_SIZE_LWH = np.array([4.0, 1.8, 1.5])  # length, width, height (KITTI-360 local x, y, z)
CAR_YAW_WORLD = 0.3  # about world z
CAR_INSTANCE = 5
FRAMES = range(5)


def camera_to_world(frame: int) -> np.ndarray:
    pose = np.eye(4)
    pose[:3, :3] = CAMERA_AXES
    pose[:3, 3] = [float(frame), 0.0, 1.55]
    return pose


def car_rotation_world() -> np.ndarray:
    c, s = np.cos(CAR_YAW_WORLD), np.sin(CAR_YAW_WORLD)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def car_in_camera(frame: int) -> tuple[np.ndarray, np.ndarray, float]:
    """(centre, size (l, h, w), yaw) of the car in a frame's camera."""
    world_to_cam = np.linalg.inv(camera_to_world(frame))
    centre = world_to_cam[:3, :3] @ CAR_CENTRE_WORLD + world_to_cam[:3, 3]
    heading = world_to_cam[:3, :3] @ car_rotation_world()[:, 0]
    yaw = float(np.arctan2(-heading[2], heading[0]))
    length, width, height = CAR_SIZE_LWH
    return centre, np.array([length, height, width]), yaw


def projected_box(frame: int) -> np.ndarray:
    centre, size, yaw = car_in_camera(frame)
    corners = geometry.box_corners(torch.tensor(centre), torch.tensor(size), torch.tensor(yaw, dtype=torch.float64))
    box, valid = geometry.projected_box_2d(corners, torch.tensor(INTRINSICS), (WIDTH, HEIGHT))
    assert bool(valid)
    return box.numpy()


def write_sequence(root: Path, *, frames=FRAMES, xml_has_car: bool = True) -> Path:
    """Write the fixture under ``root`` and return ``root``."""
    calibration = root / "calibration"
    calibration.mkdir(parents=True)
    projection = np.hstack([INTRINSICS, np.zeros((3, 1))])
    numbers = lambda values: " ".join(f"{v:.12e}" for v in np.ravel(values))  # noqa: E731
    (calibration / "perspective.txt").write_text(
        f"calib_time: 09-Jan-2012 13:57:47\n"
        f"S_00: 1.392000e+03 5.120000e+02\n"
        f"P_rect_00: {numbers(projection)}\nR_rect_00: {numbers(np.eye(3))}\n"
        f"S_rect_00: {WIDTH:.6e} {HEIGHT:.6e}\n"
        f"P_rect_01: {numbers(projection)}\nR_rect_01: {numbers(np.eye(3))}\n"
        f"S_rect_01: {WIDTH:.6e} {HEIGHT:.6e}\n"
    )
    (calibration / "calib_cam_to_pose.txt").write_text(f"image_00: {numbers(np.eye(4)[:3])}\n")
    poses = root / "data_poses" / SEQUENCE
    poses.mkdir(parents=True)
    (poses / "cam0_to_world.txt").write_text(
        "".join(f"{frame} {numbers(camera_to_world(frame))}\n" for frame in frames)
    )
    images = root / "data_2d_raw" / SEQUENCE / "image_00" / "data_rect"
    masks = root / "data_2d_semantics" / "train" / SEQUENCE / "image_00" / "instance"
    images.mkdir(parents=True)
    masks.mkdir(parents=True)
    for frame in frames:
        x1, y1, x2, y2 = np.round(projected_box(frame)).astype(int)
        instance = np.full((HEIGHT, WIDTH), 7000, dtype=np.uint16)  # road, no instance
        instance[y1 : y2 + 1, x1 : x2 + 1] = 26 * 1000 + CAR_INSTANCE
        Image.fromarray(instance).save(masks / f"{frame:010d}.png")
        Image.fromarray(np.full((HEIGHT, WIDTH, 3), 90, dtype=np.uint8)).save(images / f"{frame:010d}.png")
    boxes = root / "data_3d_bboxes" / "train"
    boxes.mkdir(parents=True)
    transform = np.eye(4)
    transform[:3, :3] = car_rotation_world() * CAR_SIZE_LWH
    transform[:3, 3] = CAR_CENTRE_WORLD
    cube = np.array([[x, y, z] for x in (-0.5, 0.5) for y in (-0.5, 0.5) for z in (-0.5, 0.5)])
    semantic = 13 if xml_has_car else 17
    (boxes / f"{SEQUENCE}.xml").write_text(
        f"""<?xml version="1.0"?>
<opencv_storage>
<object1 type_id="opencv-matrix">
  <transform type_id="opencv-matrix"><rows>4</rows><cols>4</cols><dt>f</dt><data>{numbers(transform)}</data></transform>
  <vertices type_id="opencv-matrix"><rows>8</rows><cols>3</cols><dt>f</dt><data>{numbers(cube)}</data></vertices>
  <semanticId>{semantic}</semanticId><instanceId>{CAR_INSTANCE}</instanceId><label>car</label>
  <timestamp>-1</timestamp><start_frame>0</start_frame><end_frame>4</end_frame>
</object1>
</opencv_storage>
"""
    )
    return root

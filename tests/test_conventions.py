"""Convention tests: each pins one reading and asserts the tempting misreading beside it."""

import math

import numpy as np
import pytest
import torch

from vsrd import geometry
from vsrd.conventions import BOX_EDGES, CORNER_SIGNS, FRONT_CORNERS, wrap_angle
from vsrd.data.kitti_labels import kitti_object_from_box, parse_kitti_line

K = torch.tensor([[552.0, 0.0, 682.0], [0.0, 552.0, 238.0], [0.0, 0.0, 1.0]])


def test_convention_camera_axes_x_right_y_down_z_forward():
    right, below = torch.tensor([[1.0, 0.0, 10.0]]), torch.tensor([[0.0, 1.0, 10.0]])
    u_right = geometry.project_points(right, K)[0]
    v_below = geometry.project_points(below, K)[0]
    assert u_right[0] > K[0, 2]  # x right -> larger u
    assert v_below[1] > K[1, 2]  # y down -> larger v (not y up)


def test_convention_pixel_centres_at_integers():
    # u = fx * x / z + cx: a point on the optical axis lands exactly on (cx, cy), no half-pixel shift.
    centre = geometry.project_points(torch.tensor([[0.0, 0.0, 7.0]]), K)[0]
    assert torch.allclose(centre, torch.tensor([682.0, 238.0]))
    assert not torch.allclose(centre, torch.tensor([682.5, 238.5]))


def test_convention_yaw_sign_matches_kitti_rotation_y():
    rotation = geometry.rotation_y(torch.tensor(0.3))
    c, s = math.cos(0.3), math.sin(0.3)
    assert torch.allclose(rotation, torch.tensor([[c, 0, s], [0, 1, 0], [-s, 0, c]]), atol=1e-6)
    assert not torch.allclose(rotation, torch.tensor([[c, 0, -s], [0, 1, 0], [s, 0, c]]), atol=1e-6)


def test_convention_heading_is_local_x_and_yaw_minus_half_pi_faces_forward():
    corners = geometry.box_corners(torch.zeros(3), torch.tensor([4.0, 1.5, 1.8]), torch.tensor(-math.pi / 2))
    front = corners[list(FRONT_CORNERS)].mean(0)
    assert front[2] == pytest.approx(2.0, abs=1e-5)  # heading +z: forward
    assert front[0] == pytest.approx(0.0, abs=1e-5)  # not sideways (the local-z misreading)
    facing_right = geometry.box_corners(torch.zeros(3), torch.tensor([4.0, 1.5, 1.8]), torch.tensor(0.0))
    assert facing_right[list(FRONT_CORNERS)].mean(0)[0] == pytest.approx(2.0, abs=1e-5)


def test_convention_corner_order_bottom_face_first():
    corners = geometry.box_corners(torch.tensor([0.0, 1.0, 10.0]), torch.tensor([4.0, 1.5, 1.8]), torch.tensor(0.0))
    assert torch.allclose(corners[:4, 1], torch.full((4,), 1.75))  # bottom = larger y (y down)
    assert torch.allclose(corners[4:, 1], torch.full((4,), 0.25))
    assert CORNER_SIGNS[0] == (1, 1, 1) and CORNER_SIGNS[6] == (-1, -1, -1)
    assert len(BOX_EDGES) == 12
    for a, b in BOX_EDGES:  # each edge changes exactly one sign
        assert sum(x != y for x, y in zip(CORNER_SIGNS[a], CORNER_SIGNS[b])) == 1


def test_convention_kitti_location_is_bottom_centre():
    label = kitti_object_from_box(np.array([1.0, 1.0, 10.0]), np.array([4.0, 1.5, 1.8]), 0.2, (0, 0, 1, 1))
    assert label.location == pytest.approx((1.0, 1.75, 10.0))  # centre + h/2 along +y (down)
    assert label.location != pytest.approx((1.0, 0.25, 10.0))  # not the top face
    assert label.dimensions == pytest.approx((1.5, 1.8, 4.0))  # KITTI column order h, w, l
    assert label.centre == pytest.approx((1.0, 1.0, 10.0))


def test_convention_alpha_is_yaw_minus_viewing_angle():
    # A car straight ahead (x = 0) has alpha = ry; one at 45 degrees right has alpha = ry - pi/4.
    ahead = kitti_object_from_box(np.array([0.0, 1.0, 10.0]), np.array([4, 1.5, 1.8]), 0.5, (0, 0, 1, 1))
    right = kitti_object_from_box(np.array([10.0, 1.0, 10.0]), np.array([4, 1.5, 1.8]), 0.5, (0, 0, 1, 1))
    assert ahead.alpha == pytest.approx(0.5)
    assert right.alpha == pytest.approx(0.5 - math.pi / 4)
    assert right.alpha != pytest.approx(0.5 + math.pi / 4)
    reparsed = parse_kitti_line(right.to_line())
    assert reparsed.alpha == pytest.approx(right.alpha, abs=1e-6)
    assert float(geometry.observation_angle(torch.tensor([10.0, 1.75, 10.0]), torch.tensor(0.5))) == pytest.approx(right.alpha, abs=1e-6)


def test_convention_gravity_alignment_rotates_about_camera_x_for_pitched_camera():
    pitch = 0.1  # camera looking slightly down
    c, s = math.cos(pitch), math.sin(pitch)
    # camera axes in the world (z up): x = right, forward tilted down, y = down tilted forward.
    x_axis, z_axis = [0.0, -1.0, 0.0], [c, 0.0, -s]
    y_axis = np.cross(z_axis, x_axis)
    cam_to_world = torch.eye(4, dtype=torch.float64)
    cam_to_world[:3, :3] = torch.tensor(np.stack([x_axis, y_axis, z_axis], axis=1))
    aligned_to_camera = geometry.gravity_alignment(cam_to_world)
    gravity_in_aligned = (cam_to_world[:3, :3] @ aligned_to_camera).T @ torch.tensor([0.0, 0.0, -1.0], dtype=torch.float64)
    assert torch.allclose(gravity_in_aligned, torch.tensor([0.0, 1.0, 0.0], dtype=torch.float64), atol=1e-9)
    # A rotation about the camera x axis only: x axis unchanged.
    assert torch.allclose(aligned_to_camera[:, 0], torch.tensor([1.0, 0.0, 0.0], dtype=torch.float64), atol=1e-9)
    assert abs(float(aligned_to_camera[2, 1])) == pytest.approx(s, abs=1e-9)


def test_wrap_angle():
    assert wrap_angle(3 * math.pi / 2) == pytest.approx(-math.pi / 2)
    assert wrap_angle(-math.pi) == pytest.approx(math.pi)

"""Geometry: shapes, numbers, near-plane clipping, gradients, properties."""

import math

import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from vsrd import geometry

K = torch.tensor([[552.0, 0.0, 682.0], [0.0, 552.0, 238.0], [0.0, 0.0, 1.0]], dtype=torch.float64)
IMAGE = (1408, 376)


def _box(centre, size=(4.0, 1.5, 1.8), yaw=0.0):
    return geometry.box_corners(
        torch.tensor(centre, dtype=torch.float64),
        torch.tensor(size, dtype=torch.float64),
        torch.tensor(yaw, dtype=torch.float64),
    )


def test_box_corners_batched_shape():
    corners = geometry.box_corners(torch.zeros(2, 5, 3), torch.ones(2, 5, 3), torch.zeros(2, 5))
    assert corners.shape == (2, 5, 8, 3)


def test_projected_box_of_box_in_front_is_min_max_of_corner_projections():
    corners = _box([1.0, 1.0, 15.0], yaw=0.4)
    box, valid = geometry.projected_box_2d(corners, K, IMAGE)
    pixels = geometry.project_points(corners, K)
    assert bool(valid)
    assert torch.allclose(box, torch.cat([pixels.amin(0), pixels.amax(0)]))


def test_near_plane_clipping_keeps_the_visible_part():
    # A long box from 5 m behind to 5 m in front of the camera, 2 m right of it: corners behind
    # the camera would project to the wrong side (x / z < 0) without clipping.
    corners = _box([3.0, 1.0, 0.0], size=(10.0, 1.5, 1.8), yaw=-math.pi / 2)
    box, valid = geometry.projected_box_2d(corners, K, IMAGE)
    assert bool(valid)
    naive = geometry.project_points(corners, K)
    assert naive[:, 0].min() < K[0, 2]  # naive projection flips behind-camera corners to the left
    assert box[0] > K[0, 2]  # the clipped box stays right of the principal point
    assert box[2] == IMAGE[0] - 1  # and reaches the right border (the near part is huge)


def test_box_fully_behind_camera_is_invalid():
    box, valid = geometry.projected_box_2d(_box([0.0, 1.0, -10.0]), K, IMAGE)
    assert not bool(valid) and torch.all(box == 0)


def test_box_outside_the_image_is_invalid():
    _, valid = geometry.projected_box_2d(_box([60.0, 1.0, 10.0]), K, IMAGE)
    assert not bool(valid)


def test_projected_box_gradcheck():
    centre = torch.tensor([1.0, 1.0, 12.0], dtype=torch.float64, requires_grad=True)
    size = torch.tensor([4.0, 1.5, 1.8], dtype=torch.float64, requires_grad=True)
    yaw = torch.tensor(0.3, dtype=torch.float64, requires_grad=True)

    def project(c, s, y):
        return geometry.projected_box_2d(geometry.box_corners(c, s, y), K, IMAGE)[0]

    assert torch.autograd.gradcheck(project, (centre, size, yaw))


def test_relative_transform_and_inverse():
    a = torch.eye(4, dtype=torch.float64)
    a[:3, :3] = geometry.rotation_y(torch.tensor(0.7, dtype=torch.float64))
    a[:3, 3] = torch.tensor([1.0, 2.0, 3.0])
    b = torch.eye(4, dtype=torch.float64)
    b[:3, 3] = torch.tensor([0.0, 0.0, 5.0])
    a_to_b = geometry.relative_transform(a, b)
    point = torch.tensor([[0.3, -0.2, 4.0]], dtype=torch.float64)
    world = geometry.transform_points(a, point)
    assert torch.allclose(geometry.transform_points(b, geometry.transform_points(a_to_b, point)), world)
    assert torch.allclose(geometry.invert_transform(a) @ a, torch.eye(4, dtype=torch.float64))


def test_transform_boxes_keeps_corners_for_yaw_only_motion():
    motion = torch.eye(4, dtype=torch.float64)
    motion[:3, :3] = geometry.rotation_y(torch.tensor(0.5, dtype=torch.float64))
    motion[:3, 3] = torch.tensor([1.0, 0.0, -2.0])
    centre = torch.tensor([[2.0, 1.0, 10.0]], dtype=torch.float64)
    yaw = torch.tensor([0.2], dtype=torch.float64)
    size = torch.tensor([[4.0, 1.5, 1.8]], dtype=torch.float64)
    new_centre, new_yaw = geometry.transform_boxes(motion, centre, yaw)
    moved = geometry.transform_points(motion, geometry.box_corners(centre, size, yaw)[0])
    assert torch.allclose(geometry.box_corners(new_centre, size, new_yaw)[0], moved)


@settings(max_examples=50, deadline=None)
@given(
    yaw=st.floats(-math.pi, math.pi),
    x=st.floats(-20, 20),
    z=st.floats(2, 60),
)
def test_yaw_round_trips_through_rotation(yaw, x, z):
    rotation = geometry.rotation_y(torch.tensor(yaw, dtype=torch.float64))
    recovered = float(geometry.yaw_from_rotation(rotation))
    assert math.isclose(math.cos(recovered - yaw), 1.0, abs_tol=1e-9)
    location = torch.tensor([x, 1.0, z], dtype=torch.float64)
    alpha = float(geometry.observation_angle(location, torch.tensor(yaw, dtype=torch.float64)))
    assert -math.pi <= alpha <= math.pi
    assert math.isclose(math.cos(alpha - (yaw - math.atan2(x, z))), 1.0, abs_tol=1e-9)

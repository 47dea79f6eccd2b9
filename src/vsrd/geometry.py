"""Pure, differentiable geometry on torch tensors. Conventions: see :mod:`vsrd.conventions`.

Every function broadcasts over leading dimensions (``...``). Camera frame, metres, radians,
pixels unless a docstring says otherwise.
"""

from __future__ import annotations

import torch
from jaxtyping import Bool, Float
from torch import Tensor

from vsrd.conventions import BOX_EDGES, CORNER_SIGNS, GRAVITY_WORLD


def rotation_y(yaw: Float[Tensor, "*batch"]) -> Float[Tensor, "*batch 3 3"]:
    """KITTI's rotation about the camera y axis: ``[[c, 0, s], [0, 1, 0], [-s, 0, c]]``."""
    cos, sin = torch.cos(yaw), torch.sin(yaw)
    zero, one = torch.zeros_like(yaw), torch.ones_like(yaw)
    rows = (
        torch.stack([cos, zero, sin], dim=-1),
        torch.stack([zero, one, zero], dim=-1),
        torch.stack([-sin, zero, cos], dim=-1),
    )
    return torch.stack(rows, dim=-2)


def yaw_from_rotation(rotation: Float[Tensor, "*batch 3 3"]) -> Float[Tensor, "*batch"]:
    """Yaw of a box whose local axes are the columns of ``rotation``.

    The heading (local +x, first column) is projected onto the camera x-z plane; pitch and roll
    are dropped, as in the KITTI label form.
    """
    heading = rotation[..., :, 0]
    return torch.atan2(-heading[..., 2], heading[..., 0])


def box_corners(
    centre: Float[Tensor, "*batch 3"],
    size: Float[Tensor, "*batch 3"],
    yaw: Float[Tensor, "*batch"],
) -> Float[Tensor, "*batch 8 3"]:
    """The 8 corners of yaw-only boxes, in :data:`vsrd.conventions.CORNER_SIGNS` order.

    Args:
        centre: box centre, camera frame, metres.
        size: (length, height, width) along local (x, y, z), metres.
        yaw: rotation about the camera y axis, radians.
    """
    signs = torch.tensor(CORNER_SIGNS, dtype=centre.dtype, device=centre.device)
    local = signs * (size[..., None, :] / 2)
    return local @ rotation_y(yaw).transpose(-1, -2) + centre[..., None, :]


def transform_points(
    transform: Float[Tensor, "*batch 4 4"], points: Float[Tensor, "*batch P 3"]
) -> Float[Tensor, "*batch P 3"]:
    """Apply a rigid 4x4 transform to points: ``R p + t``."""
    rotation = transform[..., :3, :3]
    translation = transform[..., :3, 3]
    return points @ rotation.transpose(-1, -2) + translation[..., None, :]


def project_points(
    points: Float[Tensor, "*batch P 3"], intrinsics: Float[Tensor, "*batch 3 3"]
) -> Float[Tensor, "*batch P 2"]:
    """Pinhole projection of camera-frame points to pixels (``u = fx x / z + cx``)."""
    homogeneous = points @ intrinsics.transpose(-1, -2)
    return homogeneous[..., :2] / homogeneous[..., 2:3]


def projected_box_2d(
    corners: Float[Tensor, "*batch 8 3"],
    intrinsics: Float[Tensor, "*batch 3 3"],
    image_size: tuple[int, int],
    near: float = 0.1,
) -> tuple[Float[Tensor, "*batch 4"], Bool[Tensor, "*batch"]]:
    """Tight 2D box ``(x1, y1, x2, y2)`` of a 3D box's projection, clipped to the image.

    The 12 edges are clipped at the plane ``z = near`` first, so boxes that reach behind the camera
    still project correctly: the candidate points are the corners in front of the plane and the
    points where edges cross it. Differentiable in the corners (min/max subgradients).

    Args:
        corners: camera frame, metres.
        image_size: (width, height) in pixels; the result is clipped to ``[0, W-1] x [0, H-1]``.
        near: near-plane depth in metres.

    Returns:
        The boxes (pixels) and whether any part of the box lies in front of the near plane and
        inside the image. Invalid boxes hold zeros.
    """
    edges = torch.tensor(BOX_EDGES, device=corners.device)
    start, end = corners.index_select(-2, edges[:, 0]), corners.index_select(-2, edges[:, 1])
    depth_start, depth_end = start[..., 2], end[..., 2]
    crosses = (depth_start - near) * (depth_end - near) < 0
    fraction = (near - depth_start) / torch.where(
        crosses, depth_end - depth_start, torch.ones_like(depth_start)
    )
    crossing_points = start + fraction[..., None].clamp(0, 1) * (end - start)
    candidates = torch.cat([corners, crossing_points], dim=-2)
    usable = torch.cat([corners[..., 2] >= near, crosses], dim=-1)
    safe = torch.where(usable[..., None], candidates, torch.ones_like(candidates))
    pixels = project_points(safe, intrinsics)
    big = torch.finfo(pixels.dtype).max
    low = torch.where(usable[..., None], pixels, torch.full_like(pixels, big)).amin(dim=-2)
    high = torch.where(usable[..., None], pixels, torch.full_like(pixels, -big)).amax(dim=-2)
    width, height = image_size
    limits = torch.tensor([width - 1, height - 1], dtype=pixels.dtype, device=pixels.device)
    low = torch.minimum(torch.maximum(low, torch.zeros_like(low)), limits)
    high = torch.minimum(torch.maximum(high, torch.zeros_like(high)), limits)
    boxes = torch.cat([low, high], dim=-1)
    any_usable = usable.any(dim=-1)
    valid = any_usable & (boxes[..., 2] > boxes[..., 0]) & (boxes[..., 3] > boxes[..., 1])
    return torch.where(valid[..., None], boxes, torch.zeros_like(boxes)), valid


def points_in_views(
    points: Float[Tensor, "V N P 3"], aligned_to_view: Float[Tensor, "V 4 4"]
) -> Float[Tensor, "V N P 3"]:
    """``points[v]`` mapped by ``aligned_to_view[v]`` (rotation then translation), one matrix
    product per view over all its points (not one per box: the same values, faster).

    >>> t = torch.eye(4)[None]; t[0, 0, 3] = 1.0
    >>> points_in_views(torch.zeros(1, 2, 8, 3), t)[0, 1, 0].tolist()
    [1.0, 0.0, 0.0]
    """
    views, count, per_box, _ = points.shape
    rotation, translation = aligned_to_view[:, :3, :3], aligned_to_view[:, None, None, :3, 3]
    flat = points.reshape(views, count * per_box, 3) @ rotation.transpose(-1, -2)
    return flat.reshape(views, count, per_box, 3) + translation


def project_boxes(
    centre: Float[Tensor, "N 3"],
    size: Float[Tensor, "N 3"],
    yaw: Float[Tensor, "N"],
    aligned_to_view: Float[Tensor, "V 4 4"],
    intrinsics: Float[Tensor, "3 3"],
    image_size: tuple[int, int],
    near: float,
) -> tuple[Float[Tensor, "V N 4"], Bool[Tensor, "V N"]]:
    """2D boxes of N yaw-only boxes (given in one frame, e.g. a target's gravity-aligned frame) in
    each of V views, ``aligned_to_view`` mapping that frame into each view's camera; edges are
    clipped at ``near`` metres and the boxes to the image (see :func:`projected_box_2d`)."""
    corners = box_corners(centre, size, yaw)
    in_view = points_in_views(corners.expand(aligned_to_view.shape[0], *corners.shape),
                              aligned_to_view)
    per_box_intrinsics = intrinsics.expand(*in_view.shape[:2], 3, 3)
    return projected_box_2d(in_view, per_box_intrinsics, image_size, near=near)


def kitti_location(
    centre: Float[Tensor, "*batch 3"], size: Float[Tensor, "*batch 3"]
) -> Float[Tensor, "*batch 3"]:
    """KITTI's label location: the bottom-face centre, ``centre + (0, height / 2, 0)``."""
    offset = torch.zeros_like(centre)
    offset[..., 1] = size[..., 1] / 2
    return centre + offset


def centre_from_kitti_location(
    location: Float[Tensor, "*batch 3"], size: Float[Tensor, "*batch 3"]
) -> Float[Tensor, "*batch 3"]:
    """Inverse of :func:`kitti_location`."""
    offset = torch.zeros_like(location)
    offset[..., 1] = size[..., 1] / 2
    return location - offset


def observation_angle(
    location: Float[Tensor, "*batch 3"], yaw: Float[Tensor, "*batch"]
) -> Float[Tensor, "*batch"]:
    """KITTI's alpha: ``yaw - atan2(x, z)`` of the location, wrapped to (-pi, pi]."""
    alpha = yaw - torch.atan2(location[..., 0], location[..., 2])
    return torch.atan2(torch.sin(alpha), torch.cos(alpha))


def invert_transform(transform: Float[Tensor, "*batch 4 4"]) -> Float[Tensor, "*batch 4 4"]:
    """Inverse of a rigid 4x4 transform."""
    rotation_t = transform[..., :3, :3].transpose(-1, -2)
    inverse = torch.zeros_like(transform)
    inverse[..., :3, :3] = rotation_t
    inverse[..., :3, 3] = -(rotation_t @ transform[..., :3, 3:4])[..., 0]
    inverse[..., 3, 3] = 1
    return inverse


def relative_transform(
    source_to_world: Float[Tensor, "*batch 4 4"], target_to_world: Float[Tensor, "*batch 4 4"]
) -> Float[Tensor, "*batch 4 4"]:
    """``source_to_target = inv(target_to_world) @ source_to_world``: maps source-camera points
    into the target camera."""
    return invert_transform(target_to_world) @ source_to_world


def gravity_alignment(cam_to_world: Float[Tensor, "4 4"]) -> Float[Tensor, "3 3"]:
    """Rotation ``aligned_to_camera`` of a camera's gravity-aligned frame.

    The aligned frame is the camera frame turned by the smallest rotation that takes its y axis
    onto gravity (world -z); for a camera without roll that is a rotation about the camera x axis.
    A point maps as ``p_camera = aligned_to_camera @ p_aligned``.
    """
    gravity_world = torch.tensor(GRAVITY_WORLD, dtype=cam_to_world.dtype)
    gravity_camera = cam_to_world[:3, :3].T @ gravity_world
    gravity_camera = gravity_camera / gravity_camera.norm()
    y_axis = torch.tensor([0.0, 1.0, 0.0], dtype=cam_to_world.dtype)
    return _rotation_between(y_axis, gravity_camera)


def _rotation_between(a: Float[Tensor, "3"], b: Float[Tensor, "3"]) -> Float[Tensor, "3 3"]:
    """Smallest rotation taking unit vector ``a`` to unit vector ``b`` (Rodrigues)."""
    axis = torch.linalg.cross(a, b)
    sin = axis.norm()
    cos = torch.dot(a, b)
    identity = torch.eye(3, dtype=a.dtype)
    if sin < 1e-12:
        if cos > 0:
            return identity
        raise ValueError("camera y axis points against gravity (camera upside down)")
    k = axis / sin
    skew = torch.tensor(
        [[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]], dtype=a.dtype
    )
    return identity + sin * skew + (1 - cos) * (skew @ skew)


def transform_boxes(
    transform: Float[Tensor, "4 4"],
    centre: Float[Tensor, "N 3"],
    yaw: Float[Tensor, "N"],
) -> tuple[Float[Tensor, "N 3"], Float[Tensor, "N"]]:
    """Carry yaw-only boxes to another frame by a rigid transform; the new yaw is the heading's
    yaw there (pitch and roll of the transform dropped). Sizes are unchanged."""
    new_centre = transform_points(transform, centre)
    rotation = transform[:3, :3] @ rotation_y(yaw)
    return new_centre, yaw_from_rotation(rotation)


def to_box_local(
    vectors: Float[Tensor, "*batch 3"],
    cos: Float[Tensor, "..."],
    sin: Float[Tensor, "..."],
) -> Float[Tensor, "*batch 3"]:
    """Vectors (offsets from a box centre, or directions) in the box's local frame:
    ``R_y(yaw)^T v = (c x - s z, y, s x + c z)`` with ``(c, s) = (cos yaw, sin yaw)``
    broadcast against the vectors' leading dimensions. The one box-to-local rotation of the
    project (fields, intervals and the fast renderer use it).

    Example:
        >>> to_box_local(torch.tensor([1.0, 2.0, 0.0]), torch.tensor(0.0), torch.tensor(1.0))
        tensor([0., 2., 1.])
    """
    x, y, z = vectors.unbind(dim=-1)
    return torch.stack([cos * x - sin * z, y, sin * x + cos * z], dim=-1)


def boxes_in_camera(
    centre: Float[Tensor, "N 3"], yaw: Float[Tensor, " N"], aligned_to_view: Float[Tensor, "4 4"]
) -> tuple[Float[Tensor, "N 3"], Float[Tensor, " N"]]:
    """Centres (N, 3) and yaws (N,) of boxes of a target's aligned frame in one view's camera
    (float64 on the CPU)."""
    return transform_boxes(
        aligned_to_view.detach().double().cpu(), centre.double().cpu(), yaw.double().cpu()
    )

"""Target encoding and decoding of the detector: each encoding round-trips."""

import math

import pytest
import torch

from vsrd.detector.config import DecodeConfig, TargetConfig
from vsrd.detector.targets import (
    cell_to_pixel,
    decode_alpha,
    decode_depth,
    decode_detections,
    decode_size,
    encode_alpha,
    encode_size,
    encode_targets,
    network_depth,
    pixel_to_cell,
)
from detector_scene import INPUT_SIZE, INTRINSICS, MODEL, perfect_outputs, scene
from vsrd.geometry import project_points


def test_pixel_cell_mapping_is_pixel_centred_and_invertible():
    # Cell 0 covers pixels 0..3: their centres 0..3 average 1.5, which maps to cell 0.0.
    assert float(pixel_to_cell(torch.tensor(1.5))) == pytest.approx(0.0)
    assert float(pixel_to_cell(torch.tensor(5.5))) == pytest.approx(1.0)
    pixels = torch.linspace(-3, 200, 17)
    assert torch.allclose(cell_to_pixel(pixel_to_cell(pixels)), pixels)


def test_alpha_bins_round_trip_over_the_circle():
    alpha = torch.linspace(-math.pi + 1e-4, math.pi, 361)
    index, residual = encode_alpha(alpha, 4)
    assert residual.abs().max() <= math.pi / 4 + 1e-6
    back = decode_alpha(index, torch.stack([torch.sin(residual), torch.cos(residual)], -1), 4)
    difference = torch.atan2(torch.sin(back - alpha), torch.cos(back - alpha))
    assert difference.abs().max() < 1e-5
    # The residual's (sin, cos) need not be normalised.
    scaled = decode_alpha(index, 3 * torch.stack([torch.sin(residual), torch.cos(residual)], -1), 4)
    assert torch.allclose(scaled, back, atol=1e-6)


def test_size_lerp_stays_in_the_paper_range_and_round_trips():
    raw = torch.tensor([[-50.0, 0.0, 50.0]])
    size = decode_size(raw, MODEL)
    assert size[0, 0] == pytest.approx(3.0) and size[0, 2] == pytest.approx(2.0)
    assert size[0, 1] == pytest.approx(1.75)
    inside = torch.tensor([[4.1, 1.6, 1.83]])
    assert torch.allclose(decode_size(encode_size(inside, MODEL), MODEL), inside, atol=1e-5)


def test_depth_is_relative_to_the_reference_focal_length():
    depth = torch.tensor([7.0, 30.0])
    focal = torch.tensor([250.0, 1000.0])
    raw = torch.log(network_depth(depth, focal, MODEL))
    assert torch.allclose(decode_depth(raw, focal, MODEL), depth)
    # Halving the image halves fx: the same car (same raw output) is read at the same depth.
    assert torch.allclose(network_depth(depth, focal / 2, MODEL), 2 * network_depth(depth, focal, MODEL))


def test_encoded_targets_decode_back_to_the_boxes():
    centre, size, yaw, box2d = scene()
    targets = encode_targets(
        centre, size, yaw, box2d, torch.ones(3), INTRINSICS, INPUT_SIZE, MODEL, TargetConfig()
    )
    assert int(targets["mask"].sum()) == 3
    assert targets["heatmap"].shape == (1, 16, 48)
    assert float(targets["heatmap"].max()) == 1.0
    # nearest first
    assert torch.equal(targets["centre"][:3, 2], torch.tensor([9.0, 14.0, 20.0]))
    detections = decode_detections(
        perfect_outputs(targets), INTRINSICS[None], MODEL, DecodeConfig(score_threshold=0.5)
    )[0]
    assert detections.centre.shape == (3, 3)
    order = torch.argsort(detections.centre[:, 2])
    assert torch.allclose(detections.centre[order], centre, atol=1e-4)
    assert torch.allclose(detections.size[order], size, atol=1e-3)
    yaw_error = torch.atan2(torch.sin(detections.yaw[order] - yaw), torch.cos(detections.yaw[order] - yaw))
    assert yaw_error.abs().max() < 1e-4
    assert torch.allclose(detections.box2d[order], box2d, atol=1e-3)
    assert torch.all(detections.score > 0.99)


def test_projected_centre_lands_in_its_cell():
    centre, size, yaw, box2d = scene()
    targets = encode_targets(centre, size, yaw, box2d, torch.ones(3), INTRINSICS, INPUT_SIZE, MODEL, TargetConfig())
    projected = project_points(centre, INTRINSICS)
    cells = targets["cell"][:3] + targets["offset"][:3]
    assert torch.allclose(cell_to_pixel(cells), projected, atol=1e-4)
    assert torch.all((targets["offset"][:3] >= 0) & (targets["offset"][:3] < 1))


def test_unusable_objects_are_left_out_and_capacity_is_respected():
    centre, size, yaw, box2d = scene()
    near = centre.clone()
    near[0, 2] = 0.2  # behind the near limit
    tiny_box = box2d.clone()
    tiny_box[1] = torch.tensor([10.0, 10.0, 10.5, 30.0])
    targets = encode_targets(near, size, yaw, tiny_box, torch.ones(3), INTRINSICS, INPUT_SIZE, MODEL, TargetConfig())
    assert int(targets["mask"].sum()) == 1
    assert float(targets["centre"][0, 2]) == 20.0
    capped = encode_targets(centre, size, yaw, box2d, torch.ones(3), INTRINSICS, INPUT_SIZE, MODEL,
                            TargetConfig(max_objects=2))
    assert capped["mask"].shape == (2,) and bool(capped["mask"].all())


def test_truncated_centre_is_clamped_and_the_offset_carries_the_rest():
    centre = torch.tensor([[9.0, 0.7, 10.0]])  # projects to u = 203.5, right of the 192-px image
    size, yaw = torch.tensor([[4.0, 1.6, 1.8]]), torch.tensor([0.0])
    box2d = torch.tensor([[150.0, 20.0, 191.0, 50.0]])
    targets = encode_targets(centre, size, yaw, box2d, torch.ones(1), INTRINSICS, INPUT_SIZE, MODEL, TargetConfig(centre_in_image=False))
    assert float(targets["cell"][0, 0]) == 47.0
    projected = project_points(centre, INTRINSICS)[0]
    assert float(cell_to_pixel(targets["cell"][0, 0] + targets["offset"][0, 0])) == pytest.approx(float(projected[0]), abs=1e-4)

"""Target encoding and decoding of the detector: each encoding round-trips."""

import math

import pytest
import torch

from vsrd.detector.config import DecodeConfig, ModelConfig, TargetConfig
from vsrd.detector.targets import (
    cell_to_pixel,
    decode_alpha,
    decode_depth,
    decode_detections,
    decode_size,
    encode_alpha,
    encode_size,
    encode_targets,
    head_channels,
    network_depth,
    pixel_to_cell,
)
from vsrd.geometry import box_corners, project_points, projected_box_2d

MODEL = ModelConfig.tiny()
INTRINSICS = torch.tensor([[120.0, 0.0, 95.5], [0.0, 118.0, 30.0], [0.0, 0.0, 1.0]])
INPUT_SIZE = (192, 64)


def scene() -> tuple[torch.Tensor, ...]:
    centre = torch.tensor([[1.0, 0.7, 9.0], [-3.0, 0.8, 14.0], [4.0, 0.75, 20.0]])
    size = torch.tensor([[4.2, 1.6, 1.8], [3.6, 1.55, 1.7], [4.8, 1.9, 1.95]])
    yaw = torch.tensor([0.4, -2.5, 3.0])
    box2d, valid = projected_box_2d(box_corners(centre, size, yaw), INTRINSICS.expand(3, 3, 3), INPUT_SIZE)
    assert bool(valid.all())
    return centre, size, yaw, box2d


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


def perfect_outputs(targets: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """Raw head maps that encode the targets exactly at their cells (batch of one)."""
    _, cells_h, cells_w = targets["heatmap"].shape
    outputs = {name: torch.zeros(1, c, cells_h, cells_w) for name, c in head_channels(MODEL).items()}
    outputs["heatmap"][:] = -20.0
    bins = MODEL.orientation_bins
    for k in torch.nonzero(targets["mask"])[:, 0].tolist():
        x, y = (int(v) for v in targets["cell"][k])
        outputs["heatmap"][0, 0, y, x] = 20.0
        outputs["offset"][0, :, y, x] = targets["offset"][k]
        outputs["depth"][0, 0, y, x] = torch.log(targets["depth"][k])
        outputs["size"][0, :, y, x] = encode_size(targets["size"][k], MODEL)
        outputs["box2d"][0, :, y, x] = targets["box2d"][k]
        outputs["confidence"][0, 0, y, x] = 20.0
        chosen = int(targets["orientation_bin"][k])
        outputs["orientation"][0, chosen, y, x] = 10.0
        residual = targets["orientation_residual"][k]
        outputs["orientation"][0, bins + 2 * chosen, y, x] = torch.sin(residual)
        outputs["orientation"][0, bins + 2 * chosen + 1, y, x] = torch.cos(residual)
    return outputs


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

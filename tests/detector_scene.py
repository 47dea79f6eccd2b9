"""A small detector scene shared by the detector tests: a tiny model config, a camera, three
boxes, and the raw head maps that encode given targets exactly."""

import torch

from vsrd.detector.config import ModelConfig
from vsrd.detector.targets import encode_size, head_channels
from vsrd.geometry import box_corners, projected_box_2d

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

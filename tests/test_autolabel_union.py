"""Soft and hard union of instance SDFs: the transposed-layout sums equal the plain formula
(softmin over the last axis) for every batch shape and memory layout, gradients included."""

import pytest
import torch

from vsrd.autolabel.scene import hard_union, soft_union


def _reference(instance_sdf: torch.Tensor, temperature: float, soft: bool):
    labels = torch.softmax(-instance_sdf / temperature, dim=-1)
    sdf = (labels * instance_sdf).sum(dim=-1) if soft else instance_sdf.min(dim=-1).values
    return sdf, labels


@pytest.mark.parametrize("shape", [(5,), (7, 5), (3, 4, 5), (2, 3, 4, 6)])
@pytest.mark.parametrize("transposed", [False, True])
@pytest.mark.parametrize("soft", [True, False])
def test_union_matches_the_plain_formula(shape, transposed, soft):
    torch.manual_seed(0)
    values = torch.randn(*shape, dtype=torch.float64) * 3
    if transposed and len(shape) >= 2:  # an (..., N) view of (..., N, S) memory, as the renderer's
        values = values.transpose(-1, -2).contiguous().transpose(-1, -2)
    first = values.clone().requires_grad_(True)
    second = values.clone().requires_grad_(True)
    union = soft_union if soft else hard_union
    sdf, labels = union(first, 0.7)
    expected_sdf, expected_labels = _reference(second, 0.7, soft)
    assert sdf.shape == shape[:-1] and labels.shape == shape
    assert torch.allclose(sdf, expected_sdf, atol=1e-12)
    assert torch.allclose(labels, expected_labels, atol=1e-12)
    weights = torch.linspace(0.5, 2.0, labels.numel(), dtype=torch.float64).reshape(shape)
    (sdf.sum() + (labels * weights).sum()).backward()
    (expected_sdf.sum() + (expected_labels * weights).sum()).backward()
    assert torch.allclose(first.grad, second.grad, atol=1e-12)

"""The residual field's hand-written value and point gradient, its autograd wiring, the compiled
kernel, and the fallback when compiling fails."""

from __future__ import annotations

import logging

import pytest
import torch

from vsrd.autolabel import residual_kernel
from vsrd.autolabel.fields import ResidualDistanceField
from vsrd.autolabel.residual_kernel import (
    _PointGradient,
    _ValueAndGradient,
    compiled_residual,
    value_and_gradient,
)


def _field(compiled: bool = False) -> ResidualDistanceField:
    torch.manual_seed(0)
    field = ResidualDistanceField(3, embedding_dim=16, hidden_dim=16, hidden_layers=2,
                                  distinct_embeddings=True, compiled=compiled)
    # Larger embeddings than the released start, so the residual varies over the points.
    with torch.no_grad():
        field.embeddings.mul_(20.0)
    return field


def _shape(field: ResidualDistanceField) -> dict:
    return dict(layers=tuple(field.field_layers), octaves=field.octaves,
                distance_scale=field.distance_scale, output_offset=field.output_offset,
                mirror_axis=field.mirror_axis)


def _points(count: int = 300) -> torch.Tensor:
    points = torch.randn(count, 3, generator=torch.Generator().manual_seed(1)) * 3.0
    points[:5, 2] = 0.0  # on the mirror plane: the one-sided derivative of |z| is 0 there
    return points


def test_hand_written_gradient_is_autograds():
    field = _field()
    weights = field.field_weights()[0].detach()
    points = _points().requires_grad_(True)
    expected = field._instance_field(points, weights)
    (expected_gradient,) = torch.autograd.grad(expected.sum(), points)
    value, gradient = value_and_gradient(points.detach(), weights, **_shape(field))
    torch.testing.assert_close(value, expected.detach(), rtol=1e-6, atol=1e-7)
    torch.testing.assert_close(gradient, expected_gradient, rtol=1e-4, atol=1e-7)
    assert gradient.abs().max() > 1e-4  # the field is not flat: the comparison means something


def _second_order(field: ResidualDistanceField, residual_of) -> tuple[torch.Tensor, ...]:
    """The renderer's pattern: points from box parameters, the SDF's gradient with a graph, a loss
    of the value and of that gradient (eikonal-like), back-propagated to boxes and weights."""
    field.zero_grad()
    shift = torch.tensor([0.3, -0.1, 0.2], requires_grad=True)
    world = _points().requires_grad_(True)
    local = world - shift
    weights = field.field_weights()
    value = residual_of(local, weights[0])
    (gradient,) = torch.autograd.grad(value.sum(), world, create_graph=True)
    loss = (value * torch.linspace(0.0, 1.0, value.shape[0])).sum() \
        + ((gradient.norm(dim=-1) - 1.0) ** 2).mean()
    loss.backward()
    return value.detach(), gradient.detach(), shift.grad, field.embeddings.grad.clone()


def test_point_gradient_wiring_gives_autograds_second_order_gradients():
    field = _field()
    shape = _shape(field)
    kernel = lambda points, weights: value_and_gradient(points, weights, **shape)  # noqa: E731

    def wired(local, weights):
        value, gradient = _ValueAndGradient.apply(local, weights, kernel)
        return _PointGradient.apply(local, value, [gradient])

    expected = _second_order(field, field._instance_field)
    ours = _second_order(field, wired)
    assert expected[3].abs().max() > 0 and expected[2].abs().max() > 0
    for got, want in zip(ours, expected):
        torch.testing.assert_close(got, want, rtol=1e-4, atol=1e-6)


def test_plain_backward_through_the_wiring_is_first_order_autograd():
    """Without a graph-building pass, the value's own graph carries the weight gradient."""
    field = _field()
    shape = _shape(field)
    kernel = lambda points, weights: value_and_gradient(points, weights, **shape)  # noqa: E731
    points = _points().requires_grad_(True)

    def gradients(residual_of):
        field.zero_grad()
        points.grad = None
        residual_of(points, field.field_weights()[1]).square().sum().backward()
        return points.grad.clone(), field.embeddings.grad.clone()

    def wired(local, weights):
        value, gradient = _ValueAndGradient.apply(local, weights, kernel)
        return _PointGradient.apply(local, value, [gradient])

    for got, want in zip(gradients(wired), gradients(field._instance_field)):
        torch.testing.assert_close(got, want, rtol=1e-4, atol=1e-6)


def test_compiled_field_matches_autograds():
    """The real ``torch.compile`` kernel (one compile, under a minute on two CPU cores)."""
    expected = _second_order(_field(), _field()._instance_field)
    field = _field(compiled=True)
    ours = _second_order(field, field._field)
    assert not residual_kernel._DISABLED, residual_kernel._DISABLED
    for got, want in zip(ours, expected):
        torch.testing.assert_close(got, want, rtol=1e-4, atol=1e-6)
    with torch.no_grad():  # the coarse pass: the value-only kernel
        weights = field.field_weights()[2]
        torch.testing.assert_close(field._field(_points(), weights),
                                   field._instance_field(_points(), weights),
                                   rtol=1e-5, atol=1e-6)
    assert not residual_kernel._DISABLED, residual_kernel._DISABLED


def test_failed_compile_falls_back_to_autograd_with_a_warning(monkeypatch, caplog):
    def broken(*args, **kwargs):
        def kernel(points, weights):
            raise RuntimeError("no compiler here")
        return kernel

    monkeypatch.setattr(residual_kernel, "_compiled", broken)
    monkeypatch.setattr(residual_kernel, "_DISABLED", [])
    field = _field()
    weights = field.field_weights()[0]
    points = _points().requires_grad_(True)
    with caplog.at_level(logging.WARNING, logger="vsrd.autolabel.residual_kernel"):
        value = compiled_residual(points, weights, field._instance_field, **_shape(field))
    assert "no compiler here" in caplog.text
    assert residual_kernel._DISABLED
    torch.testing.assert_close(value, field._instance_field(points, weights))


@pytest.mark.parametrize("count", [0, 1])
def test_tiny_point_sets_take_autograds_path(count, monkeypatch):
    monkeypatch.setattr(residual_kernel, "_compiled",
                        lambda *a, **k: pytest.fail("compiled for a tiny point set"))
    field = _field()
    weights = field.field_weights()[0]
    points = _points(count).requires_grad_(True)
    value = compiled_residual(points, weights, field._instance_field, **_shape(field))
    assert value.shape == (count,)

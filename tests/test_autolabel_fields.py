"""Fields: cuboid SDF (values, exactness, gradients incl. degenerate points), positional
encoding, box parameters, residual distance field."""

import doctest
import math

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from vsrd import geometry
from vsrd.autolabel import fields
from vsrd.autolabel.fields import BoxParameters, ResidualDistanceField, cuboid_sdf, positional_encoding

HALF = torch.tensor([2.0, 0.75, 1.0], dtype=torch.float64)
LOCATION_RANGE = ((-50.0, 50.0), (1.55 - 0.875 - 5.0, 1.55 - 0.875 + 5.0), (0.0, 100.0))
HALF_SIZE_RANGE = ((1.5, 2.5), (0.75, 1.0), (0.75, 1.0))


def _reference_box_sdf(point: torch.Tensor, half: torch.Tensor) -> float:
    """Independent reference: distance to the nearest box point outside, minus the distance to
    the nearest face inside."""
    clamped = torch.maximum(torch.minimum(point, half), -half)
    outside = float((point - clamped).norm())
    if outside > 0:
        return outside
    return -float((half - point.abs()).min())


def test_doctests_of_model_modules_pass():
    from vsrd.autolabel import confidence, losses, rendering, scene

    for module in (fields, rendering, scene, losses, confidence):
        result = doctest.testmod(module, optionflags=doctest.NORMALIZE_WHITESPACE)
        assert result.failed == 0, module.__name__


def test_cuboid_sdf_hand_values():
    points = torch.tensor(
        [
            [0.0, 0.0, 0.0],  # centre: -min half size
            [3.0, 0.0, 0.0],  # 1 m beyond the +x face
            [3.0, 1.75, 0.0],  # beyond an edge: sqrt(1 + 1)
            [3.0, 1.75, 2.0],  # beyond a corner: sqrt(1 + 1 + 1)
            [2.0, 0.0, 0.0],  # on a face
            [1.5, 0.0, 0.0],  # inside, 0.5 m from +x face, 0.75 from y faces
        ],
        dtype=torch.float64,
    )
    expected = torch.tensor([-0.75, 1.0, math.sqrt(2), math.sqrt(3), 0.0, -0.5], dtype=torch.float64)
    torch.testing.assert_close(cuboid_sdf(points, HALF.expand(6, 3)), expected)


@settings(max_examples=60, deadline=None)
@given(
    st.lists(st.floats(-4, 4), min_size=3, max_size=3),
    st.lists(st.floats(0.2, 3), min_size=3, max_size=3),
)
def test_cuboid_sdf_matches_reference_and_has_unit_gradient(point, half):
    point_t = torch.tensor(point, dtype=torch.float64, requires_grad=True)
    half_t = torch.tensor(half, dtype=torch.float64)
    value = cuboid_sdf(point_t, half_t)
    assert abs(value.item() - _reference_box_sdf(point_t.detach(), half_t)) < 1e-9
    (gradient,) = torch.autograd.grad(value, point_t)
    assert abs(float(gradient.norm()) - 1.0) < 1e-9


@pytest.mark.parametrize(
    "point",
    [
        [2.7, 0.3, -0.2],  # outside a face
        [2.6, 1.1, 0.4],  # outside an edge region
        [2.5, -1.2, 1.4],  # outside a corner region
        [0.6, 0.1, -0.3],  # inside
    ],
)
def test_cuboid_sdf_gradcheck_at_generic_points(point):
    points = torch.tensor([point], dtype=torch.float64, requires_grad=True)
    half = HALF[None].clone().requires_grad_(True)
    assert torch.autograd.gradcheck(cuboid_sdf, (points, half))
    assert torch.autograd.gradgradcheck(cuboid_sdf, (points, half))


def _one_sided_gradients(point: torch.Tensor, offsets: list[list[float]]) -> list[torch.Tensor]:
    """Gradients at points displaced a little from ``point`` (limits from each side)."""
    limits = []
    for offset in offsets:
        shifted = (point + 1e-6 * torch.tensor(offset, dtype=torch.float64)).requires_grad_(True)
        (gradient,) = torch.autograd.grad(cuboid_sdf(shifted, HALF), shifted)
        limits.append(gradient)
    return limits


@pytest.mark.parametrize(
    "point",
    [
        [2.0, 0.2, 0.3],  # on the +x face
        [2.0, 0.75, 0.3],  # on the edge between the +x and +y faces
        [2.0, 0.75, 1.0],  # on a corner
        [0.0, 0.0, 0.0],  # centre: |p| has a kink in every coordinate
        [1.25, 0.0, 0.0],  # inner medial surface: as close to the +x face as to the y faces
    ],
)
def test_cuboid_sdf_gradient_at_degenerate_points_is_a_one_sided_limit(point):
    point_t = torch.tensor(point, dtype=torch.float64, requires_grad=True)
    value = cuboid_sdf(point_t, HALF)
    (gradient,) = torch.autograd.grad(value, point_t)
    assert torch.isfinite(gradient).all()
    assert abs(float(gradient.norm()) - 1.0) < 1e-9
    offsets = [[sx, sy, sz] for sx in (-1, 0, 1) for sy in (-1, 0, 1) for sz in (-1, 0, 1)]
    limits = _one_sided_gradients(point_t.detach(), offsets)
    assert any(torch.allclose(gradient, limit, atol=1e-6) for limit in limits)


def test_cuboid_sdf_wrong_shape_raises():
    with pytest.raises(Exception, match="(?i)type-check|shape|dimension|violat"):
        cuboid_sdf(torch.zeros(5, 3), torch.ones(5, 2))


def test_positional_encoding_values_and_shape():
    x = torch.tensor([[0.25, 0.0, -0.5]], dtype=torch.float64)
    encoded = positional_encoding(x, 2)
    assert encoded.shape == (1, 12)
    # Layout: coordinate, octave, (cos, sin); x = 0.25: octave 0 angle pi/4, octave 1 angle pi/2.
    expected_x = [math.cos(math.pi / 4), math.sin(math.pi / 4), 0.0, 1.0]
    torch.testing.assert_close(encoded[0, :4], torch.tensor(expected_x, dtype=torch.float64))
    torch.testing.assert_close(encoded[0, 4:8], torch.tensor([1.0, 0.0, 1.0, 0.0], dtype=torch.float64))
    assert positional_encoding(torch.zeros(4, 7, 3), 8).shape == (4, 7, 48)


def _boxes(centres, sizes, yaws, dtype=torch.float64) -> BoxParameters:
    return BoxParameters(
        len(centres),
        LOCATION_RANGE,
        HALF_SIZE_RANGE,
        torch.tensor(centres, dtype=dtype),
        torch.tensor(sizes, dtype=dtype),
        torch.tensor(yaws, dtype=dtype),
    )


def test_box_parameters_decode_their_initial_values():
    boxes = _boxes([[1.0, 0.5, 12.0], [-3.0, 1.0, 30.0]], [[4.0, 1.75, 1.75], [3.5, 1.6, 1.8]], [0.3, -2.0])
    centre, size, yaw = boxes.decode()
    torch.testing.assert_close(centre, torch.tensor([[1.0, 0.5, 12.0], [-3.0, 1.0, 30.0]], dtype=torch.float64))
    torch.testing.assert_close(size, torch.tensor([[4.0, 1.75, 1.75], [3.5, 1.6, 1.8]], dtype=torch.float64))
    torch.testing.assert_close(yaw, torch.tensor([0.3, -2.0], dtype=torch.float64))


def test_box_parameters_stay_in_their_ranges_whatever_the_raw_values():
    boxes = _boxes([[0.0, 0.675, 50.0]], [[4.0, 1.75, 1.75]], [0.0])
    with torch.no_grad():
        boxes.location.copy_(torch.tensor([[1e3, -1e3, 1e3]]))
        boxes.half_size.copy_(torch.tensor([[-1e3, 1e3, -1e3]]))
    centre, size, _ = boxes.decode()
    torch.testing.assert_close(centre, torch.tensor([[50.0, 1.55 - 0.875 - 5.0, 100.0]], dtype=torch.float64))
    torch.testing.assert_close(size, torch.tensor([[3.0, 2.0, 1.5]], dtype=torch.float64))


def test_box_parameters_to_local_maps_corners_to_signed_half_sizes():
    centres, sizes, yaws = [[1.0, 0.5, 12.0]], [[4.0, 1.75, 1.6]], [0.7]
    boxes = _boxes(centres, sizes, yaws)
    corners = geometry.box_corners(
        torch.tensor(centres[0], dtype=torch.float64),
        torch.tensor(sizes[0], dtype=torch.float64),
        torch.tensor(yaws[0], dtype=torch.float64),
    )
    local = boxes.to_local(corners)[0]
    from vsrd.conventions import CORNER_SIGNS

    expected = torch.tensor(CORNER_SIGNS, dtype=torch.float64) * torch.tensor(sizes[0], dtype=torch.float64) / 2
    torch.testing.assert_close(local, expected)


def test_box_parameters_reject_bad_ranges_and_shapes():
    with pytest.raises(ValueError, match="hi > lo"):
        BoxParameters(1, ((1.0, 0.0),) * 3, HALF_SIZE_RANGE, torch.zeros(1, 3), torch.ones(1, 3), torch.zeros(1))
    with pytest.raises(ValueError, match="shape"):
        BoxParameters(2, LOCATION_RANGE, HALF_SIZE_RANGE, torch.zeros(1, 3), torch.ones(1, 3), torch.zeros(1))


def test_residual_field_layout_bounds_and_symmetry():
    torch.manual_seed(0)
    field = ResidualDistanceField(3)
    assert field.field_parameter_count == 1617  # 48*16+16 + 3*(16*16+16) + 16+1
    assert field.embeddings.shape == (3, 256)
    points = torch.randn(3, 50, 3) * 2
    residual = field(points)
    assert residual.shape == (3, 50)
    assert (residual > 0).all() and (residual < 1).all()
    # Left-right symmetry: the width axis (local z) is mirrored, front/back (local x) is not.
    torch.testing.assert_close(field(points * torch.tensor([1.0, 1.0, -1.0])), residual)
    assert not torch.allclose(field(points * torch.tensor([-1.0, 1.0, 1.0])), residual, atol=1e-4)
    # Shared initial embedding: every instance starts with the same field.
    shared = field(points[1:2].expand(3, -1, -1))
    torch.testing.assert_close(shared[0], residual[1])
    torch.testing.assert_close(shared[2], residual[1])
    assert torch.equal(field.embeddings[0], field.embeddings[2])
    distinct = ResidualDistanceField(2, distinct_embeddings=True)
    assert not torch.equal(distinct.embeddings[0], distinct.embeddings[1])


def test_residual_field_rejects_a_bad_mirror_axis():
    with pytest.raises(ValueError, match="mirror_axis"):
        ResidualDistanceField(1, mirror_axis=3)


def test_residual_field_masked_evaluation_matches_full_where_selected():
    torch.manual_seed(1)
    field = ResidualDistanceField(2, distinct_embeddings=True)
    points = torch.randn(2, 40, 3)
    mask = torch.rand(2, 40) < 0.5
    full = field(points)
    masked = field.forward_masked(points, mask)
    torch.testing.assert_close(masked[mask], full[mask])
    assert (masked[~mask] == 0).all()


def test_residual_field_gradients_reach_embeddings_and_hypernetwork():
    torch.manual_seed(2)
    field = ResidualDistanceField(2)
    field(torch.randn(2, 10, 3)).sum().backward()
    assert field.embeddings.grad is not None and field.embeddings.grad.abs().sum() > 0
    hyper_gradients = [p.grad for p in field.hypernetwork.parameters()]
    assert all(g is not None for g in hyper_gradients)
    assert sum(float(g.abs().sum()) for g in hyper_gradients) > 0


def test_residual_field_gradcheck_float64():
    torch.manual_seed(3)
    field = ResidualDistanceField(
        2, embedding_dim=4, hidden_dim=8, hidden_layers=1, field_hidden_dim=4, field_hidden_layers=2,
        octaves=2, distance_scale=4.0, distinct_embeddings=True,
    ).double()
    points = (torch.randn(2, 3, 3, dtype=torch.float64) + 0.5).requires_grad_(True)
    embeddings = field.embeddings.detach().clone().requires_grad_(True)

    def residual(points, embeddings):
        return torch.func.functional_call(field, {"embeddings": embeddings}, (points,))

    # fast_mode compares random projections v^T J u (analytic vs numerical): still fails on a
    # wrong gradient, in a fraction of the time of the full Jacobian.
    assert torch.autograd.gradcheck(residual, (points, embeddings), fast_mode=True)


def test_cuboid_sdf_second_derivatives_are_finite_inside_the_box():
    """The renderer differentiates the SDF gradient (create_graph): inside a box the clamped
    excess is exactly 0, where a plain vector norm's double backward is 0/0 = NaN."""
    points = torch.tensor([[0.1, 0.2, 0.0], [2.0, 0.0, 0.0], [1.5, 1.5, 0.2]],
                          dtype=torch.float64, requires_grad=True)
    half_size = torch.ones(3, 3, dtype=torch.float64, requires_grad=True)
    distances = cuboid_sdf(points, half_size)
    (gradient,) = torch.autograd.grad(distances.sum(), points, create_graph=True)
    (gradient * torch.arange(9.0, dtype=torch.float64).reshape(3, 3)).sum().backward()
    assert torch.isfinite(points.grad).all() and torch.isfinite(half_size.grad).all()
    torch.testing.assert_close(
        distances.detach(), torch.tensor([-0.8, 1.0, 0.5**0.5], dtype=torch.float64))


def test_positional_encoding_derivatives_are_autograd_cos_and_sin_bit_for_bit():
    """The encoding's own backward (values reused) gives autograd's numbers to the last bit, in
    the first and the second derivative (the residual field's normal and its eikonal term)."""
    torch.manual_seed(3)
    x = torch.randn(50, 3)

    def derivatives(encode):
        points = x.clone().requires_grad_(True)
        weights = torch.randn(50, 24, generator=torch.Generator().manual_seed(4))
        value = (encode(points) * weights).sum()
        (first,) = torch.autograd.grad(value, points, create_graph=True)
        (second,) = torch.autograd.grad((first ** 2).sum(), points)
        return first.detach(), second

    def reference(points):
        angles = points[..., :, None] * (torch.pi * 2.0 ** torch.arange(4.0))
        return torch.stack([torch.cos(angles), torch.sin(angles)], dim=-1).flatten(-3)

    for ours, theirs in zip(derivatives(lambda p: positional_encoding(p, 4)),
                            derivatives(reference)):
        assert torch.equal(ours, theirs)

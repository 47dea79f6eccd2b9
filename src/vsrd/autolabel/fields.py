"""Distance fields of the auto-labeler: the cuboid SDF, the box parameters and the residual
distance field (RDF) whose per-instance weights come from a hypernetwork.

Frames: every box lives in its target's gravity-aligned frame (see :mod:`vsrd.conventions`);
"box-local" points are ``R_y(yaw)^T (p - centre)``, so the box spans ``[-l/2, l/2] x [-h/2, h/2]
x [-w/2, w/2]`` along local (x, y, z). Metres throughout.
"""

from __future__ import annotations

import math

import torch
from jaxtyping import Bool, Float
from torch import Tensor, nn
from torch.nn.utils.parametrizations import weight_norm
from vsrd.autolabel.residual_kernel import compiled_residual
from vsrd.geometry import to_box_local


def cuboid_sdf(
    points: Float[Tensor, "*b 3"], half_size: Float[Tensor, "*b 3"]
) -> Float[Tensor, "*b"]:
    """Exact signed distance to an axis-aligned box centred at the origin (supplementary, Eq.
    "local cuboid SDF"): ``||max(q, 0)|| + min(max_i q_i, 0)`` with ``q = |p| - half_size``.

    Negative inside, zero on the surface, positive outside; metres. Gradients are one-sided limits
    at the degenerate points: on a face they are the face normal, on an edge or a corner (and on
    the inner medial surfaces) they pick one adjacent face normal (``max`` routes the gradient to
    one index), so ``|grad| = 1`` everywhere.

    Args:
        points: box-local points, metres.
        half_size: half extents along local (x, y, z), metres, positive.

    Example:
        >>> cuboid_sdf(torch.tensor([2.0, 0.0, 0.0]), torch.tensor([1.0, 1.0, 1.0]))
        tensor(1.)
    """
    # |p| written so that its gradient at 0 is the one-sided +1 (torch's abs gives 0 there).
    magnitude = torch.where(points >= 0, points, -points)
    excess = magnitude - half_size
    # ||max(q, 0)|| through a where-guarded sqrt: inside a box the clamped vector is exactly 0,
    # where vector_norm's second derivative (the renderer's create_graph backward) is 0/0 = NaN.
    squared = (excess.clamp(min=0.0) ** 2).sum(dim=-1)
    positive = squared > 0
    outside = torch.where(positive, torch.sqrt(torch.where(positive, squared, 1.0)), 0.0)
    inside = excess.max(dim=-1).values.clamp(max=0.0)
    return outside + inside


def positional_encoding(x: Float[Tensor, "*b 3"], octaves: int) -> Float[Tensor, "*b encoded"]:
    """Sinusoidal encoding ``[cos(2^k pi x_i), sin(2^k pi x_i)]`` for ``k = 0 .. octaves - 1``
    (no raw input), flattened per point to ``6 * octaves`` values ordered (coordinate, octave,
    cos/sin).

    Example:
        >>> positional_encoding(torch.zeros(3), 1)
        tensor([1., 0., 1., 0., 1., 0.])
    """
    frequencies = math.pi * 2.0 ** torch.arange(octaves, dtype=x.dtype, device=x.device)
    angles = x[..., :, None] * frequencies
    return _CosSin.apply(angles).flatten(-3)


class _CosSin(torch.autograd.Function):
    """``stack([cos a, sin a], -1)`` whose derivatives reuse the two values instead of computing
    ``sin`` and ``cos`` again in every backward (the residual field's double backward asked for
    them five times per point): the same numbers as autograd's ``cos`` and ``sin`` bit for bit,
    and twice differentiable (the backward is written in differentiable ops on the saved values).
    """

    @staticmethod
    def forward(ctx, angles: Tensor) -> Tensor:
        values = torch.stack([torch.cos(angles), torch.sin(angles)], dim=-1)
        ctx.save_for_backward(values)
        return values

    @staticmethod
    def backward(ctx, grad: Tensor) -> Tensor:
        (values,) = ctx.saved_tensors
        return grad[..., 1] * values[..., 0] - grad[..., 0] * values[..., 1]


def _logit_of_fraction(
    value: Float[Tensor, "N 3"], low: Float[Tensor, "3"], high: Float[Tensor, "3"]
) -> Float[Tensor, "N 3"]:
    """Raw parameter ``p`` with ``lerp(low, high, sigmoid(p)) = value`` (clamped just inside)."""
    fraction = ((value - low) / (high - low)).clamp(1e-4, 1.0 - 1e-4)
    return torch.logit(fraction)


class BoxParameters(nn.Module):
    """``N`` yaw-only boxes in a target's gravity-aligned frame, as raw learnable parameters.

    Decoding: ``centre = lerp(lo, hi, sigmoid(p_location))``, ``half_size = lerp(lo, hi,
    sigmoid(p_half_size))`` per axis, and yaw from the normalised 2-vector ``(cos, sin)``. Bounded
    decoding keeps every box inside a plausible region whatever the optimiser does.

    Parameters (for the optimiser's groups): ``location``, ``half_size``, ``orientation``.
    """

    def __init__(
        self,
        num_boxes: int,
        location_range: tuple[tuple[float, float], ...],
        half_size_range: tuple[tuple[float, float], ...],
        initial_location: Float[Tensor, "N 3"],
        initial_size: Float[Tensor, "N 3"],
        initial_yaw: Float[Tensor, " N"],
    ) -> None:
        """
        Args:
            num_boxes: ``N``.
            location_range: three ``(lo, hi)`` pairs for the centre's (x, y, z), metres.
            half_size_range: three ``(lo, hi)`` pairs for local x = length/2, y = height/2,
                z = width/2, metres.
            initial_location: centres, metres.
            initial_size: (length, height, width), metres.
            initial_yaw: radians about the frame's y axis.
        """
        super().__init__()
        if len(location_range) != 3 or len(half_size_range) != 3:
            raise ValueError("location_range and half_size_range need three (lo, hi) pairs")
        for low, high in (*location_range, *half_size_range):
            if not high > low:
                raise ValueError(f"range ({low}, {high}) must have hi > lo")
        if initial_location.shape != (num_boxes, 3) or initial_size.shape != (num_boxes, 3):
            raise ValueError(f"initial location and size must have shape ({num_boxes}, 3)")
        if initial_yaw.shape != (num_boxes,):
            raise ValueError(f"initial yaw must have shape ({num_boxes},)")
        dtype = initial_location.dtype
        location_bounds = torch.tensor(location_range, dtype=dtype)
        half_size_bounds = torch.tensor(half_size_range, dtype=dtype)
        self.register_buffer("location_low", location_bounds[:, 0])
        self.register_buffer("location_high", location_bounds[:, 1])
        self.register_buffer("half_size_low", half_size_bounds[:, 0])
        self.register_buffer("half_size_high", half_size_bounds[:, 1])
        self.location = nn.Parameter(
            _logit_of_fraction(initial_location, self.location_low, self.location_high)
        )
        self.half_size = nn.Parameter(
            _logit_of_fraction(initial_size / 2, self.half_size_low, self.half_size_high)
        )
        self.orientation = nn.Parameter(
            torch.stack([torch.cos(initial_yaw), torch.sin(initial_yaw)], dim=-1).to(dtype)
        )

    @property
    def num_boxes(self) -> int:
        return self.location.shape[0]

    def decode_centre(self) -> Float[Tensor, "N 3"]:
        """Box centres, gravity-aligned target frame, metres."""
        fraction = torch.sigmoid(self.location)
        return torch.lerp(self.location_low, self.location_high, fraction)

    def decode_half_size(self) -> Float[Tensor, "N 3"]:
        """Half extents along local (x, y, z) = (length, height, width) / 2, metres."""
        fraction = torch.sigmoid(self.half_size)
        return torch.lerp(self.half_size_low, self.half_size_high, fraction)

    def decode_cos_sin(self) -> Float[Tensor, "N 2"]:
        """Unit ``(cos yaw, sin yaw)``."""
        return nn.functional.normalize(self.orientation, dim=-1)

    def decode(self) -> tuple[Float[Tensor, "N 3"], Float[Tensor, "N 3"], Float[Tensor, " N"]]:
        """``(centre, size (l, h, w), yaw)``, gravity-aligned target frame, metres and radians."""
        cos_sin = self.decode_cos_sin()
        yaw = torch.atan2(cos_sin[:, 1], cos_sin[:, 0])
        return self.decode_centre(), 2 * self.decode_half_size(), yaw

    def to_local(self, points: Float[Tensor, "P 3"]) -> Float[Tensor, "N P 3"]:
        """Points of the target frame in every box's local frame: ``R_y(yaw)^T (p - centre)``."""
        cos_sin = self.decode_cos_sin()
        offset = points[None, :, :] - self.decode_centre()[:, None, :]
        return to_box_local(offset, cos_sin[:, 0, None], cos_sin[:, 1, None])


def _field_layer_shapes(
    input_dim: int, hidden_dim: int, hidden_layers: int
) -> list[tuple[int, int]]:
    """``(in, out)`` of each layer of the per-instance MLP ``input -> hidden^k -> 1``."""
    widths = [input_dim] + [hidden_dim] * hidden_layers + [1]
    return list(zip(widths[:-1], widths[1:]))


class ResidualDistanceField(nn.Module):
    """Per-instance residual distance ``R_n(p) >= 0`` (metres) between the instance surface and
    its box, from an MLP whose weights a shared hypernetwork regresses from the instance's
    embedding (paper Sec. 3.1.4, released-code details in DESIGN.md).

    Input of the per-instance MLP: the box-local point mirrored across the car's plane of
    left-right symmetry (the symmetric shape prior: ``|z|``, since local z is the width axis here;
    the released code writes ``|x|`` because its local x is the width axis), divided by
    ``distance_scale`` metres and sinusoidally encoded (``octaves``).
    MLP: ``6*octaves -> field_hidden_dim x field_hidden_layers -> 1``, LayerNorm (no affine) +
    GELU after every hidden layer. Output: ``sigmoid(out - 1)``, in (0, 1) m.
    Hypernetwork: ``embedding_dim -> hidden_dim x hidden_layers -> #MLP weights`` with
    weight-normalised Linear layers, LayerNorm + GELU after every hidden layer.

    Parameters for the optimiser: ``embeddings`` (N x embedding_dim) and ``hypernetwork``.
    """

    upper_bound = 1.0
    """Every residual is below this (metres): the output is a sigmoid."""

    def __init__(
        self,
        num_instances: int,
        embedding_dim: int = 256,
        hidden_dim: int = 256,
        hidden_layers: int = 4,
        field_hidden_dim: int = 16,
        field_hidden_layers: int = 4,
        octaves: int = 8,
        distance_scale: float = 100.0,
        output_offset: float = 1.0,
        distinct_embeddings: bool = False,
        mirror_axis: int = 2,
        compiled: bool = False,
    ) -> None:
        """
        Args:
            num_instances: ``N``.
            distance_scale: metres that map to 1 before the encoding.
            output_offset: the residual is ``sigmoid(out - output_offset)``.
            distinct_embeddings: False (the released code): every instance starts from one shared
                random embedding; True: an independent random embedding each.
            mirror_axis: local axis whose sign the field ignores (2 = width, the left-right
                symmetry of a car; 0 would mirror front and back).
            compiled: evaluate the MLP with gradients through the compiled kernel of
                :mod:`vsrd.autolabel.residual_kernel` (the same numbers to float round-off,
                faster where the renderer takes the point gradient and back-propagates it).
        """
        super().__init__()
        if mirror_axis not in (0, 1, 2):
            raise ValueError(f"mirror_axis must be 0, 1 or 2, got {mirror_axis}")
        self.mirror_axis = mirror_axis
        self.compiled = compiled
        self.octaves = octaves
        self.distance_scale = distance_scale
        self.output_offset = output_offset
        self.field_layers = _field_layer_shapes(6 * octaves, field_hidden_dim, field_hidden_layers)
        self.field_parameter_count = sum(out * (inp + 1) for inp, out in self.field_layers)
        if distinct_embeddings:
            initial = torch.rand(num_instances, embedding_dim)
        else:
            initial = torch.rand(embedding_dim).expand(num_instances, embedding_dim).clone()
        self.embeddings = nn.Parameter(initial)
        layers: list[nn.Module] = []
        width = embedding_dim
        for _ in range(hidden_layers):
            linear = weight_norm(nn.Linear(width, hidden_dim))
            layers += [linear, nn.LayerNorm(hidden_dim), nn.GELU()]
            width = hidden_dim
        layers.append(weight_norm(nn.Linear(width, self.field_parameter_count)))
        self.hypernetwork = nn.Sequential(*layers)

    def field_weights(self) -> Float[Tensor, "N W"]:
        """Flattened per-instance MLP weights ``H(z_n)``; per layer ``out x (in + 1)`` values
        (weight matrix rows, then the bias as the last column)."""
        return self.hypernetwork(self.embeddings)

    def forward(self, local_points: Float[Tensor, "N P 3"]) -> Float[Tensor, "N P"]:
        """Residual distances (metres, in (0, 1)) of ``P`` box-local points for each instance."""
        weights = self.field_weights()
        residuals = [
            self._field(local_points[index], weights[index])
            for index in range(local_points.shape[0])
        ]
        return torch.stack(residuals, dim=0)

    def forward_masked(
        self, local_points: Float[Tensor, "N P 3"], mask: Bool[Tensor, "N P"]
    ) -> Float[Tensor, "N P"]:
        """Like :meth:`forward` but evaluated only where ``mask`` holds; 0 elsewhere.

        The per-instance MLP runs on the selected points of each instance only, which is what
        makes the residual affordable: most ray samples lie far from every box.
        """
        weights = self.field_weights()
        instance_index, point_index = mask.nonzero(as_tuple=True)
        values = []
        for index in range(local_points.shape[0]):
            selected = point_index[instance_index == index]
            values.append(self._field(local_points[index, selected], weights[index]))
        residuals = torch.zeros(mask.shape, dtype=local_points.dtype, device=local_points.device)
        return residuals.index_put((instance_index, point_index), torch.cat(values))

    def _field(
        self, local_points: Float[Tensor, "P 3"], weights: Float[Tensor, " W"]
    ) -> Float[Tensor, " P"]:
        """One instance's residual at its box-local points, compiled or by autograd."""
        if not self.compiled:
            return self._instance_field(local_points, weights)
        return compiled_residual(
            local_points, weights, self._instance_field, layers=tuple(self.field_layers),
            octaves=self.octaves, distance_scale=self.distance_scale,
            output_offset=self.output_offset, mirror_axis=self.mirror_axis,
        )

    def _instance_field(
        self, local_points: Float[Tensor, "P 3"], weights: Float[Tensor, " W"]
    ) -> Float[Tensor, " P"]:
        """One instance's MLP on its box-local points."""
        axis = self.mirror_axis
        before, mirrored_axis, after = (
            local_points[:, :axis], local_points[:, axis : axis + 1], local_points[:, axis + 1 :]
        )
        mirrored = torch.cat([before, mirrored_axis.abs(), after], dim=-1)
        features = positional_encoding(mirrored / self.distance_scale, self.octaves)
        weights = weights.to(features.dtype)
        offset = 0
        for index, (inp, out) in enumerate(self.field_layers):
            block = weights[offset : offset + out * (inp + 1)].unflatten(-1, (out, inp + 1))
            offset += out * (inp + 1)
            if index > 0:
                features = nn.functional.gelu(nn.functional.layer_norm(features, (inp,)))
            features = torch.addmm(block[:, inp], features, block[:, :inp].T)
        return torch.sigmoid(features[:, 0] - self.output_offset)

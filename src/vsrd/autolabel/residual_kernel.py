"""The residual distance field's value and point gradient as one compiled kernel
(``RenderConfig.compiled_residual``).

The dense renderer needs each sample's SDF and its gradient with respect to the sample point
(NeuS's cosine and the eikonal term), and then the gradient of a loss of both. Done by autograd,
that is a double backward through the per-instance MLP (layer norm, GELU, sines), whose
elementwise passes are most of a ``paper`` step on a CPU (bench/autolabel_speed.md). Here the
point gradient ``G = dR/dp`` is written out as the MLP's reverse pass in plain tensor code
(:func:`value_and_gradient`), so that only a *first* backward of ``(R, G)`` is ever needed, and
``torch.compile`` fuses both that function and its backward. Two small autograd functions keep
the rest of the renderer as it is:

- :class:`_ValueAndGradient` runs the compiled kernel and hands autograd its detached ``(R, G)``;
  its backward runs the compiled backward, only when a gradient of ``R`` or ``G`` arrives.
- :class:`_PointGradient` returns ``R``; in a graph-building backward (``create_graph=True``: the
  renderer's ``autograd.grad`` of the SDF with respect to the points) its point gradient is
  ``g G``, a product the final backward can differentiate, and nothing is sent to ``R``'s own
  graph; in a plain backward it sends ``g`` to ``R``'s graph (the kernel's backward then gives
  the point and weight gradients).

The numbers are autograd's up to float round-off (tests: values, point gradients and the
second-order gradients of boxes and weights). The kernel is compiled once per process and field
shape (dynamic point counts; a C++ wrapper on the CPU, which releases the GIL); if compiling
fails (no C++ compiler, say), a warning is logged and the field falls back to autograd's path
for the rest of the process.
"""

from __future__ import annotations

import contextlib
import functools
import inspect
import logging
import math
import threading
from collections.abc import Callable

import torch
from jaxtyping import Float
from torch import Tensor

LOGGER = logging.getLogger(__name__)

_SQRT_HALF = 1.0 / math.sqrt(2.0)
_INV_SQRT_2PI = 1.0 / math.sqrt(2.0 * math.pi)
_LAYER_NORM_EPS = 1e-5  # torch.nn.functional.layer_norm's default, as the eager field uses
MIN_POINTS = 2
"""Fewer points than this take autograd's path (the compiled kernel specialises sizes 0 and 1)."""


def value_and_gradient(
    local_points: Float[Tensor, "P 3"],
    weights: Float[Tensor, " W"],
    layers: tuple[tuple[int, int], ...],
    octaves: int,
    distance_scale: float,
    output_offset: float,
    mirror_axis: int,
) -> tuple[Float[Tensor, " P"], Float[Tensor, "P 3"]]:
    """One instance's residual ``R`` (metres) at box-local points (metres) and its gradient
    ``dR/dp`` (unitless), the MLP of :class:`vsrd.autolabel.fields.ResidualDistanceField`
    written forward and then backward by hand.

    Forward: mirror ``|p_axis|``, scale, encode ``[cos, sin](2^k pi x)``; ``z_1 = W_1 e + b_1``;
    ``z_l = W_l gelu(LN(z_{l-1})) + b_l``; ``R = sigmoid(z_L - offset)``. Backward: ``dR/dz_L =
    R (1 - R)``; through each linear layer ``W^T``, GELU ``Phi(n) + n phi(n)`` and the layer norm
    ``rstd (g - mean(g) - n mean(g n))``, then the encoding and the mirror (``sign``, 0 at 0 as
    autograd's ``abs``).
    """
    axis = mirror_axis
    sign = torch.sign(local_points[:, axis : axis + 1])
    mirrored = torch.cat([local_points[:, :axis], local_points[:, axis : axis + 1].abs(),
                          local_points[:, axis + 1 :]], dim=-1)
    frequencies = math.pi * 2.0 ** torch.arange(octaves, dtype=local_points.dtype,
                                                device=local_points.device)
    angles = (mirrored / distance_scale)[:, :, None] * frequencies
    cos, sin = torch.cos(angles), torch.sin(angles)
    features = torch.stack([cos, sin], dim=-1).flatten(-3)
    matrices, hidden = [], []
    offset = 0
    for index, (inp, out) in enumerate(layers):
        block = weights[offset : offset + out * (inp + 1)].unflatten(-1, (out, inp + 1))
        offset += out * (inp + 1)
        if index > 0:
            centred = features - features.mean(dim=-1, keepdim=True)
            rstd = torch.rsqrt((centred * centred).mean(dim=-1, keepdim=True) + _LAYER_NORM_EPS)
            normed = centred * rstd
            cdf = 0.5 * (1.0 + torch.erf(normed * _SQRT_HALF))
            gelu_slope = cdf + normed * torch.exp(-0.5 * normed * normed) * _INV_SQRT_2PI
            hidden.append((normed, rstd, gelu_slope))
            features = normed * cdf
        matrices.append(block[:, :inp])
        features = torch.addmm(block[:, inp], features, block[:, :inp].T)
    residual = torch.sigmoid(features[:, 0] - output_offset)
    grad = (residual * (1.0 - residual))[:, None] @ matrices[-1]
    for index in range(len(layers) - 1, 0, -1):
        normed, rstd, gelu_slope = hidden[index - 1]
        grad = grad * gelu_slope
        grad = rstd * (grad - grad.mean(dim=-1, keepdim=True)
                       - normed * (grad * normed).mean(dim=-1, keepdim=True))
        grad = grad @ matrices[index - 1]
    per_octave = grad.unflatten(-1, (3, octaves, 2))
    grad = (frequencies * (cos * per_octave[..., 1] - sin * per_octave[..., 0])).sum(dim=-1)
    grad = grad / distance_scale
    gradient = torch.cat([grad[:, :axis], grad[:, axis : axis + 1] * sign, grad[:, axis + 1 :]],
                         dim=-1)
    return residual, gradient


def _value_only(*args, **kwargs) -> Tensor:
    """:func:`value_and_gradient`'s residual alone (the compiler drops the gradient's code)."""
    return inspect.unwrap(value_and_gradient)(*args, **kwargs)[0]


CPU_COMPILE_OPTIONS = {"cpp_wrapper": True}
"""Inductor options of the CPU kernels: a C++ wrapper, which releases the GIL while a kernel
runs, so that ``paper``'s chunk threads render side by side (the default Python wrapper holds
it: two chunk threads ran no faster than one); it also lowers the per-call overhead."""
_COMPILE_LOCK = threading.Lock()
_DISABLED: list[str] = []  # the reason, once compiling failed in this process
_WARM: set[Callable] = set()  # kernels compiled (called once) in this process


@functools.cache
def _compiled(value_only: bool, device_type: str, layers: tuple[tuple[int, int], ...],
              octaves: int, distance_scale: float, output_offset: float,
              mirror_axis: int) -> Callable:
    """The compiled kernel of one field shape: ``(R, G)``, or ``R`` alone for the renderer's
    no-gradient coarse pass (cached per process). The shape is bound as constants, the point
    count is dynamic; on the CPU a C++ wrapper (:data:`CPU_COMPILE_OPTIONS`)."""
    # The undecorated functions: a runtime type checker (the tests' jaxtyping hook) cannot check
    # the fake tensors that dynamo traces with.
    function = inspect.unwrap(_value_only if value_only else value_and_gradient)
    kernel = functools.partial(function, layers=layers, octaves=octaves,
                               distance_scale=distance_scale, output_offset=output_offset,
                               mirror_axis=mirror_axis)
    options = dict(CPU_COMPILE_OPTIONS) if device_type == "cpu" else {}
    return torch.compile(kernel, dynamic=True, options=options)


class _ValueAndGradient(torch.autograd.Function):
    """``(R, G)`` of the compiled kernel; the kernel's own graph is kept for the backward."""

    @staticmethod
    def forward(ctx, local_points: Tensor, weights: Tensor, kernel: Callable):
        ctx.set_materialize_grads(False)
        with torch.enable_grad():
            points = local_points.detach().requires_grad_(local_points.requires_grad)
            leaf_weights = weights.detach().requires_grad_(weights.requires_grad)
            residual, gradient = kernel(points, leaf_weights)
        ctx.graph = (points, leaf_weights, residual, gradient)
        return residual.detach(), gradient.detach()

    @staticmethod
    def backward(ctx, grad_residual: Tensor | None, grad_gradient: Tensor | None):
        if grad_residual is None and grad_gradient is None:
            return None, None, None
        points, weights, residual, gradient = ctx.graph
        pairs = [(out, grad) for out, grad in ((residual, grad_residual), (gradient, grad_gradient))
                 if grad is not None]
        inputs = [leaf for leaf in (points, weights) if leaf.requires_grad]
        grads = iter(torch.autograd.grad([out for out, _ in pairs], inputs,
                                         [grad for _, grad in pairs], allow_unused=True))
        ctx.graph = None
        return (next(grads) if points.requires_grad else None,
                next(grads) if weights.requires_grad else None, None)


class _PointGradient(torch.autograd.Function):
    """``R`` whose point gradient is ``g G`` in a graph-building backward (module docstring)."""

    @staticmethod
    def forward(ctx, local_points: Tensor, residual: Tensor, gradient: list[Tensor]):
        ctx.gradient = gradient[0]  # not an input: autograd must not follow it from here
        return residual.view_as(residual)

    @staticmethod
    def backward(ctx, grad: Tensor):
        if torch.is_grad_enabled():
            return grad[:, None] * ctx.gradient, None, None
        return None, grad, None


def compiled_residual(
    local_points: Float[Tensor, "P 3"],
    weights: Float[Tensor, " W"],
    eager: Callable[[Tensor, Tensor], Tensor],
    *,
    layers: tuple[tuple[int, int], ...],
    octaves: int,
    distance_scale: float,
    output_offset: float,
    mirror_axis: int,
) -> Float[Tensor, " P"]:
    """One instance's residual through the compiled kernel (without gradients: the value-only
    kernel); ``eager(local_points, weights)`` (autograd's path) for fewer than
    :data:`MIN_POINTS` points and once compiling has failed in this process.

    A graph-building backward through the result follows the point gradient only, not the
    value's path to the weights: take it with respect to the points (``autograd.grad(...,
    points, create_graph=True)``), as the renderer does, then back-propagate the loss.
    """
    if local_points.shape[0] < MIN_POINTS or _DISABLED:
        return eager(local_points, weights)
    needs_graph = torch.is_grad_enabled() and (local_points.requires_grad or weights.requires_grad)
    kernel = _compiled(not needs_graph, local_points.device.type, tuple(layers), octaves,
                       float(distance_scale), float(output_offset), mirror_axis)
    try:
        # The first call compiles: one caller at a time (chunk threads); later calls run side by
        # side.
        with _COMPILE_LOCK if kernel not in _WARM else contextlib.nullcontext():
            if not needs_graph:
                return kernel(local_points, weights)
            residual, gradient = _ValueAndGradient.apply(local_points, weights, kernel)
    except Exception as error:  # noqa: BLE001 - any compiler failure: fall back, say so
        _DISABLED.append(repr(error))
        LOGGER.warning("compiled residual kernel unavailable (%s); using autograd's path "
                       "(render.compiled_residual has no effect in this process)", error)
        return eager(local_points, weights)
    finally:
        _WARM.add(kernel)
    return _PointGradient.apply(local_points, residual, [gradient])

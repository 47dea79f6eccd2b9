"""The residual soft-min cutoff (``RenderConfig.residual_softmin_cutoff``): an instance's
residual is evaluated only where its soft-union weight can matter; the render and every
gradient stay equal to the exact render, and points are really skipped."""

import pytest
import torch

from vsrd.autolabel.fields import BoxParameters, ResidualDistanceField
from vsrd.autolabel.scene import SilhouetteScene

K = torch.tensor([[40.0, 0.0, 23.5], [0.0, 40.0, 15.5], [0.0, 0.0, 1.0]], dtype=torch.float64)


def _scene() -> SilhouetteScene:
    """Three boxes 6 m apart across the view, a residual field with distinct embeddings."""
    torch.manual_seed(0)
    centres = torch.tensor([[-6.0, 0.0, 12.0], [0.0, 0.2, 9.0], [6.0, 0.0, 14.0]], dtype=torch.float64)
    sizes = torch.tensor([[4.0, 1.5, 1.8]] * 3, dtype=torch.float64)
    yaws = torch.tensor([0.3, -0.2, 1.0], dtype=torch.float64)
    boxes = BoxParameters(3, ((-10.0, 10.0), (-5.0, 5.0), (0.0, 40.0)),
                          ((1.5, 2.5), (0.5, 1.0), (0.5, 1.0)), centres, sizes, yaws)
    residual = ResidualDistanceField(3, embedding_dim=16, hidden_dim=16, hidden_layers=1,
                                     distinct_embeddings=True).double()
    return SilhouetteScene(boxes, residual)


def _rays() -> tuple[torch.Tensor, torch.Tensor]:
    v, u = torch.meshgrid(torch.arange(4.0, 28.0, 3.0), torch.arange(0.0, 48.0, 3.0), indexing="ij")
    pixels = torch.stack([u.ravel(), v.ravel(), torch.ones(u.numel())], dim=-1).double()
    directions = torch.nn.functional.normalize(pixels @ torch.linalg.inv(K).T, dim=-1)
    return torch.zeros_like(directions), directions


def _render_and_gradients(scene: SilhouetteScene, cutoff: float | None, temperature: float):
    origins, directions = _rays()
    scene.zero_grad(set_to_none=True)
    render = scene.render(
        origins, directions, near=0.0, far=30.0, coarse_samples=24, fine_samples=16, std=0.3,
        temperature=temperature, use_residual=True, eikonal=True, cos_anneal_ratio=0.5,
        generator=torch.Generator().manual_seed(1), residual_cutoff=cutoff,
    )
    (render.labels.square().sum() + render.eikonal).backward()
    gradients = {name: p.grad.clone() for name, p in scene.named_parameters() if p.grad is not None}
    return render, gradients


@pytest.mark.parametrize("temperature", [0.1, 0.5])
def test_cutoff_render_and_gradients_equal_the_exact_render(temperature):
    scene = _scene()
    exact, exact_grads = _render_and_gradients(scene, None, temperature)
    cut, cut_grads = _render_and_gradients(scene, 20.0, temperature)
    assert float(exact.opacity.detach().sum()) > 5  # the boxes are in view
    assert torch.allclose(cut.labels, exact.labels, atol=1e-7, rtol=0)
    assert torch.allclose(cut.opacity, exact.opacity, atol=1e-7, rtol=0)
    assert torch.allclose(cut.eikonal, exact.eikonal, atol=1e-9, rtol=1e-7)
    assert exact_grads.keys() == cut_grads.keys() and len(exact_grads) > 3
    for name, gradient in exact_grads.items():
        assert torch.allclose(cut_grads[name], gradient, rtol=1e-6, atol=1e-9), name


def test_cutoff_skips_points_and_a_tiny_cutoff_changes_the_render(monkeypatch):
    scene = _scene()
    fractions = []
    masked = scene.residual.forward_masked

    def recording(local_points, mask):
        fractions.append(float(mask.double().mean()))
        return masked(local_points, mask)

    monkeypatch.setattr(scene.residual, "forward_masked", recording)
    exact, _ = _render_and_gradients(scene, None, 0.1)
    assert fractions == []  # the default evaluates the residual everywhere
    _render_and_gradients(scene, 20.0, 0.1)
    assert len(fractions) == 2 and max(fractions) < 0.7  # coarse and fine pass skip points
    # A reach below the nearest box itself (bound 0, k < 0) drops the residual everywhere: the
    # render must then differ, or the comparison above could not see a wrong reach.
    monkeypatch.setattr(type(scene.residual), "upper_bound", 0.0)
    cut, _ = _render_and_gradients(scene, -5.0, 0.1)
    assert (cut.labels - exact.labels).abs().max() > 1e-3


def test_residual_reach_is_bound_plus_cutoff_temperatures():
    scene = _scene()
    assert scene.residual_reach(None, 0.5) is None
    assert scene.residual_reach(20.0, 0.5) == pytest.approx(11.0)
    no_residual = SilhouetteScene(scene.boxes, None)
    with pytest.raises(ValueError, match="residual field"):
        no_residual.residual_reach(20.0, 0.5)

"""Rendering: sampling, NeuS alpha, transmittance/weight properties, and the silhouette scene
(rendered silhouette vs rasterised projection, occlusion, gradchecks, a short optimisation)."""

import math

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial import Delaunay

from vsrd import geometry
from vsrd.autolabel import rendering
from vsrd.autolabel.fields import BoxParameters, ResidualDistanceField
from vsrd.autolabel.losses import silhouette_loss
from vsrd.autolabel.scene import SilhouetteScene

WIDTH, HEIGHT = 48, 32
K = torch.tensor([[40.0, 0.0, 23.5], [0.0, 40.0, 15.5], [0.0, 0.0, 1.0]], dtype=torch.float64)
LOCATION_RANGE = ((-10.0, 10.0), (-5.0, 5.0), (0.0, 40.0))
HALF_SIZE_RANGE = ((1.5, 2.5), (0.5, 1.0), (0.5, 1.0))


def _pixel_rays() -> tuple[torch.Tensor, torch.Tensor, np.ndarray]:
    """Rays through every pixel centre of the test camera at the origin (camera = aligned frame)."""
    v, u = np.mgrid[0:HEIGHT, 0:WIDTH]
    pixels = np.stack([u.ravel(), v.ravel()], axis=-1).astype(np.float64)
    homogeneous = torch.tensor(np.concatenate([pixels, np.ones((len(pixels), 1))], axis=-1))
    directions = torch.nn.functional.normalize(homogeneous @ torch.linalg.inv(K).T, dim=-1)
    return torch.zeros_like(directions), directions, pixels


def _rasterised_box(centre, size, yaw, pixels: np.ndarray) -> np.ndarray:
    """Pixels whose centre lies inside the convex hull of the projected corners (independent
    reference of a box's silhouette; every corner must be in front of the camera)."""
    corners = geometry.box_corners(
        torch.tensor(centre, dtype=torch.float64), torch.tensor(size, dtype=torch.float64),
        torch.tensor(yaw, dtype=torch.float64),
    )
    assert (corners[:, 2] > 0.5).all()
    projected = geometry.project_points(corners, K).numpy()
    return Delaunay(projected).find_simplex(pixels) >= 0


def _scene(centres, sizes, yaws, residual=None) -> SilhouetteScene:
    boxes = BoxParameters(
        len(centres), LOCATION_RANGE, HALF_SIZE_RANGE,
        torch.tensor(centres, dtype=torch.float64), torch.tensor(sizes, dtype=torch.float64),
        torch.tensor(yaws, dtype=torch.float64),
    )
    return SilhouetteScene(boxes, residual)


RENDER = dict(near=0.0, far=20.0, coarse_samples=100, fine_samples=100, temperature=0.05)


def test_stratified_samples_one_per_bin_and_sorted():
    generator = torch.Generator().manual_seed(0)
    samples = rendering.stratified_samples(5, 10, 2.0, 12.0, generator=generator)
    assert samples.shape == (5, 10)
    bins = torch.floor(samples - 2.0)
    assert torch.equal(bins, torch.arange(10.0).expand(5, 10))
    assert (samples[:, 1:] > samples[:, :-1]).all()
    with pytest.raises(ValueError, match="far"):
        rendering.stratified_samples(1, 4, 5.0, 5.0)


def test_sample_pdf_follows_the_weights():
    generator = torch.Generator().manual_seed(0)
    bins = torch.tensor([[0.0, 1.0, 2.0, 3.0, 4.0]], dtype=torch.float64)
    weights = torch.tensor([[0.1, 0.0, 0.6, 0.3]], dtype=torch.float64)
    samples = rendering.sample_pdf(bins, weights, 20000, padding=0.0, generator=generator)
    assert (samples[:, 1:] >= samples[:, :-1]).all()
    fractions = torch.histc(samples, bins=4, min=0.0, max=4.0) / samples.numel()
    torch.testing.assert_close(fractions, weights[0], atol=0.02, rtol=0)
    # Inside a bin the density is uniform: the 0.6 bin's samples average its centre.
    in_bin = samples[(samples >= 2) & (samples < 3)]
    assert abs(float(in_bin.mean()) - 2.5) < 0.02


def test_sample_pdf_of_zero_weights_is_uniform():
    bins = torch.linspace(0, 10, 11)[None]
    samples = rendering.sample_pdf(bins, torch.zeros(1, 10), 10, deterministic=True)
    torch.testing.assert_close(samples, torch.arange(10.0)[None] + 0.5)


def test_section_estimates_and_alpha_of_a_head_on_crossing():
    # A ray crossing a plane head-on: sdf at the midpoint 0, slope -1, section 1 m long.
    start, end = rendering.section_sdf_estimates(
        torch.tensor([[0.0]]), torch.tensor([[-1.0]]), torch.tensor([[1.0]])
    )
    torch.testing.assert_close(start, torch.tensor([[0.5]]))
    torch.testing.assert_close(end, torch.tensor([[-0.5]]))
    alpha = rendering.neus_alpha(start, end, 0.1)
    # (sigmoid(5) - sigmoid(-5)) / sigmoid(5)
    expected = (torch.sigmoid(torch.tensor(5.0)) - torch.sigmoid(torch.tensor(-5.0))) / torch.sigmoid(torch.tensor(5.0))
    torch.testing.assert_close(alpha, expected.reshape(1, 1), atol=1e-5, rtol=0)
    # Anneal ratio 0: a ray grazing the surface (cos 0) still sees slope -1/2.
    start, end = rendering.section_sdf_estimates(
        torch.tensor([[0.0]]), torch.tensor([[0.0]]), torch.tensor([[1.0]]), cos_anneal_ratio=0.0
    )
    torch.testing.assert_close(start - end, torch.tensor([[0.5]]))


@settings(max_examples=50, deadline=None)
@given(st.lists(st.floats(0.0, 1.0), min_size=1, max_size=30))
def test_transmittance_never_rises_and_weights_sum_to_at_most_one(alphas):
    alpha = torch.tensor([alphas], dtype=torch.float64)
    transmittance = rendering.transmittance_from_alpha(alpha)
    weights = rendering.weights_from_alpha(alpha)
    assert transmittance[0, 0] == 1.0
    assert (transmittance[:, 1:] <= transmittance[:, :-1] + 1e-12).all()
    assert (weights >= 0).all()
    total = float(weights.sum())
    assert total <= 1.0 + 1e-12
    assert abs(total - (1.0 - float(torch.prod(1.0 - alpha)))) < 1e-9


@settings(max_examples=50, deadline=None)
@given(
    st.lists(st.floats(-5.0, 5.0), min_size=2, max_size=20),
    st.floats(0.01, 2.0),
    st.floats(0.0, 1.0),
)
def test_neus_alpha_is_an_opacity(sdf_values, std, ratio):
    sdf = torch.tensor([sdf_values], dtype=torch.float64)
    cosine = torch.tanh(sdf)  # any value in [-1, 1]
    start, end = rendering.section_sdf_estimates(sdf, cosine, torch.full_like(sdf, 0.3), ratio)
    alpha = rendering.neus_alpha(start, end, std)
    assert ((alpha >= 0) & (alpha <= 1)).all()
    weights = rendering.weights_from_alpha(alpha)
    assert float(weights.sum()) <= 1.0 + 1e-12


@pytest.mark.parametrize("soft", [True, False])
def test_rendered_silhouette_matches_the_rasterised_projection(soft):
    centre, size, yaw = [0.5, 0.3, 8.0], [4.0, 1.5, 1.8], 0.5
    scene = _scene([centre], [size], [yaw])
    origins, directions, pixels = _pixel_rays()
    generator = torch.Generator().manual_seed(0)
    with torch.no_grad():
        render = scene.render(
            origins, directions, std=0.02, use_residual=False, eikonal=True, generator=generator,
            soft=soft, **RENDER,
        )
    rendered = (render.opacity > 0.5).numpy()
    raster = _rasterised_box(centre, size, yaw, pixels)
    iou = (rendered & raster).sum() / (rendered | raster).sum()
    assert raster.sum() > 100
    assert iou > 0.9
    torch.testing.assert_close(render.labels[:, 0], render.opacity)
    assert float(render.eikonal) < 1e-12  # one cuboid: an exact SDF


def test_front_box_owns_the_overlap_and_labels_sum_to_opacity():
    front = ([-0.5, 0.0, 6.0], [4.0, 1.5, 1.8], 0.0)
    back = ([4.0, 0.0, 12.0], [4.0, 1.5, 1.8], 0.3)
    scene = _scene([front[0], back[0]], [front[1], back[1]], [front[2], back[2]])
    origins, directions, pixels = _pixel_rays()
    with torch.no_grad():
        render = scene.render(
            origins, directions, std=0.02, use_residual=False, eikonal=False,
            generator=torch.Generator().manual_seed(1), **RENDER,
        )
    front_mask = _rasterised_box(*front, pixels)
    back_mask = _rasterised_box(*back, pixels)
    overlap = torch.tensor(front_mask & back_mask)
    only_back = torch.tensor(back_mask & ~front_mask)
    assert overlap.sum() > 20 and only_back.sum() > 20
    assert (render.labels[overlap, 0] > render.labels[overlap, 1]).float().mean() > 0.95
    assert (render.labels[only_back, 1] > 0.5).float().mean() > 0.9
    torch.testing.assert_close(render.labels.sum(dim=-1), render.opacity)
    assert (render.opacity <= 1 + 1e-9).all()


def _gradcheck_setup(use_residual: bool):
    torch.manual_seed(0)
    residual = None
    if use_residual:
        residual = ResidualDistanceField(
            2, embedding_dim=4, hidden_dim=8, hidden_layers=1, field_hidden_dim=4, field_hidden_layers=1,
            octaves=2, distance_scale=4.0, distinct_embeddings=True,
        ).double()
    scene = _scene([[-0.4, 0.1, 7.0], [0.9, -0.2, 9.0]], [[4.0, 1.5, 1.8], [3.6, 1.4, 1.7]], [0.4, -0.3], residual)
    directions = torch.nn.functional.normalize(
        torch.tensor([[-0.05, 0.01, 1.0], [0.1, -0.02, 1.0], [0.02, 0.03, 1.0]], dtype=torch.float64), dim=-1
    )
    origins = torch.zeros_like(directions)
    distances = torch.linspace(4.0, 12.0, 17, dtype=torch.float64).expand(3, -1) + 0.013
    names = ["boxes.location", "boxes.half_size", "boxes.orientation"]
    if use_residual:
        names.append("residual.embeddings")
    values = tuple(dict(scene.named_parameters())[name].detach().clone().requires_grad_(True) for name in names)

    wrapper = _RenderSections(scene)

    def labels_and_eikonal(*tensors):
        parameters = {f"scene.{name}": value for name, value in zip(names, tensors)}
        render = torch.func.functional_call(wrapper, parameters, (origins, directions, distances, use_residual))
        return render.labels, render.eikonal

    return labels_and_eikonal, values


class _RenderSections(torch.nn.Module):
    """Module wrapper so functional_call can swap the scene's parameters."""

    def __init__(self, scene: SilhouetteScene):
        super().__init__()
        self.scene = scene

    def forward(self, origins, directions, distances, use_residual):
        return self.scene.render_sections(
            origins, directions, distances, std=0.4, temperature=0.5, use_residual=use_residual,
            eikonal=True, cos_anneal_ratio=0.6,
        )


@pytest.mark.parametrize("use_residual", [False, True])
def test_render_sections_gradcheck_float64(use_residual):
    function, inputs = _gradcheck_setup(use_residual)
    labels, _ = function(*inputs)
    assert labels.sum() > 0.5  # the rays do hit the boxes
    # Full Jacobian for the cuboids; random projections (fast_mode) once the residual is in.
    assert torch.autograd.gradcheck(function, inputs, atol=1e-6, fast_mode=use_residual)


def test_silhouette_loss_pulls_a_shifted_box_onto_the_target():
    true_centre, size, yaw = [0.5, 0.3, 8.0], [4.0, 1.5, 1.8], 0.5
    origins, directions, pixels = _pixel_rays()
    target = torch.tensor(_rasterised_box(true_centre, size, yaw, pixels), dtype=torch.float64)[:, None]
    scene = _scene([[1.3, 0.3, 9.0]], [size], [yaw])
    optimiser = torch.optim.Adam([scene.boxes.location], lr=0.05)
    generator = torch.Generator().manual_seed(0)
    true_centre_t = torch.tensor(true_centre, dtype=torch.float64)
    with torch.no_grad():
        start_error = float((scene.boxes.decode_centre()[0] - true_centre_t).norm())
    steps = 30
    for step in range(steps):
        rays = torch.randint(0, len(pixels), (128,), generator=generator)
        render = scene.render(
            origins[rays], directions[rays], std=0.3 * (1 - step / steps) + 0.05, use_residual=False,
            eikonal=False, generator=generator, near=0.0, far=16.0, coarse_samples=32, fine_samples=32,
            temperature=0.1,
        )
        loss = silhouette_loss(render.labels, target[rays])
        optimiser.zero_grad()
        loss.backward()
        optimiser.step()
    with torch.no_grad():
        end_error = float((scene.boxes.decode_centre()[0] - true_centre_t).norm())
    assert start_error > 1.0
    assert end_error < 0.5 * start_error


def test_residual_margin_changes_the_render_only_slightly_and_residual_carves_the_box():
    torch.manual_seed(0)
    residual = ResidualDistanceField(2, hidden_dim=32, embedding_dim=32, distinct_embeddings=True).double()
    scene = _scene([[-1.0, 0.0, 7.0], [2.5, 0.2, 10.0]], [[4.0, 1.5, 1.8], [4.0, 1.5, 1.8]], [0.2, -0.4], residual)
    origins, directions, _ = _pixel_rays()
    rays = torch.arange(0, WIDTH * HEIGHT, 11)
    settings_ = dict(std=0.1, temperature=0.1, eikonal=False, near=0.0, far=20.0, coarse_samples=48, fine_samples=48)
    renders = {}
    for name, use_residual, margin in [("cuboid", False, None), ("exact", True, None), ("margin", True, 2.0)]:
        with torch.no_grad():
            renders[name] = scene.render(
                origins[rays], directions[rays], use_residual=use_residual, residual_margin=margin,
                generator=torch.Generator().manual_seed(3), **settings_,
            )
    assert (renders["exact"].labels - renders["margin"].labels).abs().max() < 0.02
    # A positive residual only shrinks the instance: never more coverage than the bare box.
    assert float(renders["exact"].opacity.sum()) < float(renders["cuboid"].opacity.sum())
    assert (renders["exact"].opacity <= renders["cuboid"].opacity + 0.05).all()


def test_render_gradients_are_finite_with_residual_and_eikonal():
    torch.manual_seed(1)
    residual = ResidualDistanceField(2, hidden_dim=16, embedding_dim=16, hidden_layers=2)
    scene = _scene([[-1.0, 0.0, 7.0], [2.5, 0.2, 10.0]], [[4.0, 1.5, 1.8], [4.0, 1.5, 1.8]], [0.2, -0.4], residual)
    scene = scene.float()
    origins, directions, _ = _pixel_rays()
    rays = torch.arange(0, WIDTH * HEIGHT, 5)
    render = scene.render(
        origins[rays].float(), directions[rays].float(), std=0.5, temperature=0.5, use_residual=True, eikonal=True,
        cos_anneal_ratio=0.3, near=0.0, far=20.0, coarse_samples=32, fine_samples=32,
        generator=torch.Generator().manual_seed(0), residual_margin=3.0,
    )
    (render.labels.sum() + render.eikonal).backward()
    for name, parameter in scene.named_parameters():
        assert parameter.grad is not None, name
        assert torch.isfinite(parameter.grad).all(), name
    assert float(scene.residual.embeddings.grad.abs().sum()) > 0


def test_render_rejects_too_few_coarse_samples():
    scene = _scene([[0.0, 0.0, 8.0]], [[4.0, 1.5, 1.8]], [0.0])
    origins, directions, _ = _pixel_rays()
    with pytest.raises(ValueError, match="coarse samples"):
        scene.render(
            origins[:4], directions[:4], near=0.0, far=10.0, coarse_samples=1, fine_samples=4, std=0.1,
            temperature=0.1, use_residual=False, eikonal=False,
        )


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
def test_render_on_cuda_matches_the_cpu_render():
    """Same scene, same rays, no jitter (perturb=False, so no random draw differs between the
    devices): labels, eikonal and gradients agree with the CPU's in float64."""
    results = []
    for device in ("cpu", "cuda"):
        torch.manual_seed(0)
        scene = _scene([[0.5, 0.3, 8.0]], [[4.0, 1.5, 1.8]], [0.5],
                       ResidualDistanceField(1).double()).to(device)
        origins, directions, _ = _pixel_rays()
        render = scene.render(
            origins.to(device), directions.to(device), std=0.05, use_residual=True, eikonal=True,
            perturb=False, generator=torch.Generator(device=device).manual_seed(0),
            residual_margin=2.0, **RENDER,
        )
        (render.labels.sum() + render.eikonal).backward()
        assert render.labels.device.type == device
        results.append((render.labels.detach().cpu(), render.eikonal.detach().cpu(),
                        scene.boxes.location.grad.detach().cpu()))
    (cpu_labels, cpu_eikonal, cpu_grad), (cuda_labels, cuda_eikonal, cuda_grad) = results
    assert cuda_labels.shape == (WIDTH * HEIGHT, 1)
    assert float(cpu_labels.sum()) > 1.0  # the box is in view: the comparison is not of zeros
    torch.testing.assert_close(cuda_labels, cpu_labels, atol=1e-6, rtol=1e-5)
    torch.testing.assert_close(cuda_eikonal, cpu_eikonal, atol=1e-6, rtol=1e-5)
    torch.testing.assert_close(cuda_grad, cpu_grad, atol=1e-5, rtol=1e-4)

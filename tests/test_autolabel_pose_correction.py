"""Per-view pose corrections (``RobustConfig.pose_correction``): a source view whose pose is off
is corrected with the boxes, the box moves back, the gradients reach the corrections through
the projections and the rays, the target view never moves, and the record lists them."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

import box_scene as scene
from box_scene import one_thread  # noqa: F401  (autouse fixture)
from vsrd.autolabel.components import RENDERERS, mask_start, static_boxes
from vsrd.autolabel.config import RobustConfig, fast_preset
from vsrd.autolabel.loop import build_scene, loss_terms, optimise_target, project_for_masks, step_schedule
from vsrd.autolabel.pose_correction import (
    PoseCorrections,
    axis_angle_matrix,
    correction_matrix,
    rigid_inverse,
    with_corrections,
)
from vsrd.autolabel.rays import RaySampler, rays_in_frame
from vsrd.autolabel.run import optimise_and_score, plan_targets
from vsrd.autolabel.views import load_views
from vsrd.data.kitti360 import read_kitti360
from vsrd.geometry import project_boxes

CORRECTION = RobustConfig(pose_correction=True, pose_correction_sigma_translation=0.1,
                          pose_correction_sigma_rotation_deg=0.5)


@pytest.fixture(scope="module")
def box_views(tmp_path_factory):
    root = scene.write_box_scene(tmp_path_factory.mktemp("pose_boxes"))
    sequence = read_kitti360(root, scene.SEQUENCE)
    config = dataclasses.replace(scene.scene_config(), fast=fast_preset().fast)
    (target,), _ = plan_targets(sequence, config)
    return sequence, target, config, load_views(sequence, target, target.view_frames, config.targets)


def _perturbation(rotation_deg, translation) -> torch.Tensor:
    matrix = torch.eye(4)
    matrix[:3, :3] = axis_angle_matrix(torch.deg2rad(torch.tensor([rotation_deg])))[0]
    matrix[:3, 3] = torch.as_tensor(translation, dtype=torch.float32)
    return matrix


def _with_pose(views, view: int, perturbation: torch.Tensor):
    transforms = views.aligned_to_view.clone()
    transforms[view] = perturbation @ transforms[view]
    return dataclasses.replace(views, aligned_to_view=transforms)


def _centre_errors(boxes, views, target_frame: int) -> np.ndarray:
    """Distance (m) of each optimised box centre from its car's true centre (evaluation only)."""
    centres = (views.aligned_to_camera.double() @ torch.from_numpy(boxes.centre).T).T.numpy()
    ids = list(boxes.instance_ids)
    return np.array([np.linalg.norm(centres[ids.index(26000 + car[0])]
                                    - scene.car_in_camera(car, target_frame)[0])
                     for car in scene.CARS])


def test_rotation_and_inverse():
    rotation = torch.tensor([[0.3, -0.2, 0.5], [0.0, 0.0, 0.0], [1e-4, 2e-4, -1e-4]],
                            dtype=torch.float64)
    skew = torch.zeros(3, 3, 3, dtype=torch.float64)
    skew[:, 0, 1], skew[:, 0, 2], skew[:, 1, 2] = -rotation[:, 2], rotation[:, 1], -rotation[:, 0]
    skew = skew - skew.transpose(1, 2)
    torch.testing.assert_close(axis_angle_matrix(rotation), torch.linalg.matrix_exp(skew))
    leaf = torch.zeros(1, 3, requires_grad=True)
    axis_angle_matrix(leaf).sum().backward()
    assert torch.isfinite(leaf.grad).all()
    transform = torch.eye(4, dtype=torch.float64).repeat(3, 1, 1)
    transform[:, :3, :3] = axis_angle_matrix(rotation)
    transform[:, :3, 3] = torch.tensor([1.0, -2.0, 3.0], dtype=torch.float64)
    torch.testing.assert_close(rigid_inverse(transform), torch.linalg.inv(transform))


def test_the_target_view_is_fixed_and_the_record_round_trips():
    corrections = PoseCorrections(3, 0.05, 0.2)
    with torch.no_grad():
        corrections.rotation.normal_()
        corrections.translation.normal_()
    matrices = corrections.matrices()
    torch.testing.assert_close(matrices[0], torch.eye(4))
    record = corrections.record((10, 4, 16))
    assert set(record) == {"4", "16"}
    torch.testing.assert_close(correction_matrix(record["16"]).float(), matrices[2])
    expected = ((corrections.rotation[1:] ** 2).sum() + (corrections.translation[1:] ** 2).sum()) / 3
    torch.testing.assert_close(corrections.penalty(), expected)


def test_corrections_apply_to_the_frames_they_belong_to(box_views):
    _, _, _, views = box_views
    record = {str(views.frames[2]): {"translation_m": [0.1, 0.0, 0.0],
                                     "rotation_deg": [0.0, 0.3, 0.0]}}
    corrected = with_corrections(views, record)
    torch.testing.assert_close(corrected.aligned_to_view[2],
                               correction_matrix(record[str(views.frames[2])]).float()
                               @ views.aligned_to_view[2])
    others = [v for v in range(len(views.frames)) if v != 2]
    assert torch.equal(corrected.aligned_to_view[others], views.aligned_to_view[others])
    assert with_corrections(views, None) is views


def test_gradients_reach_the_corrections_through_projections_and_rays(box_views):
    """The projection loss and the silhouette loss (rays cast from the corrected poses) each
    give the source views' corrections a gradient; the target view's stays zero."""
    _, _, config, views = box_views
    config = dataclasses.replace(config, robust=CORRECTION)
    torch.manual_seed(0)
    scene_ = build_scene(mask_start(views, config), config)
    corrections = PoseCorrections(len(views.frames), 0.1, 0.5)
    views = _with_pose(views, 2, _perturbation([0.0, 0.5, 0.0], [0.1, 0.0, 0.0]))
    corrected = corrections.corrected(views)
    schedule = step_schedule(0, config)
    projected, _ = project_for_masks(static_boxes(scene_, corrected), corrected, config)
    batch = RaySampler(views.instance_sdfs, config.rays.soft_mask_temperature).sample(
        512, torch.Generator().manual_seed(0))
    origins, directions = rays_in_frame(rigid_inverse(corrected.aligned_to_view),
                                        views.intrinsics, batch.views, batch.pixels)
    rendered = RENDERERS["in_boxes"](scene_, origins, directions, schedule, config,
                                     torch.Generator().manual_seed(0))
    terms = loss_terms(projected, views, torch.arange(len(views.instance_ids)), rendered, batch,
                       schedule, config)
    for name in ("projection", "silhouette"):
        rotation, translation = torch.autograd.grad(terms[name], list(corrections.parameters()),
                                                    retain_graph=True)
        assert float(rotation[0].abs().max()) == 0.0 and float(translation[0].abs().max()) == 0.0
        assert float(rotation[1:].norm()) > 1e-4 and float(translation[1:].norm()) > 1e-4, name


def test_a_perturbed_view_is_corrected(box_views):
    """One source view's pose off by 1 degree and 15 cm: its correction takes back most of the
    error of its projections (pixels of the cars' true-pose boxes)."""
    _, target, config, views = box_views
    config = dataclasses.replace(config.with_steps(300), robust=dataclasses.replace(
        CORRECTION, pose_correction_sigma_translation=0.2, pose_correction_sigma_rotation_deg=1.0,
        pose_correction_weight=0.1))
    view = 3
    wrong = _with_pose(views, view, _perturbation([0.0, 1.0, 0.0], [0.15, 0.0, 0.0]))
    boxes = optimise_target(wrong, config)
    assert set(boxes.pose_corrections) == {str(f) for f in views.frames[1:]}
    correction = correction_matrix(boxes.pose_corrections[str(views.frames[view])]).float()
    cars = [scene.car_in_camera(car, target.target_frame) for car in scene.CARS]
    to_aligned = views.aligned_to_camera.T
    centre = torch.tensor(np.stack([c for c, _, _ in cars]), dtype=torch.float32) @ to_aligned.T
    size = torch.tensor(np.stack([s for _, s, _ in cars]), dtype=torch.float32)
    # Camera yaw -> aligned yaw: both frames share the vertical axis up to the alignment's tilt,
    # which is zero in this flat scene.
    yaw = torch.tensor([y for _, _, y in cars], dtype=torch.float32)

    def pixels(transform):
        return project_boxes(centre, size, yaw, transform[None], views.intrinsics,
                             views.image_size, 0.1)[0][0]

    truth = pixels(views.aligned_to_view[view])
    before = float((pixels(wrong.aligned_to_view[view]) - truth).abs().mean())
    after = float((pixels(correction @ wrong.aligned_to_view[view]) - truth).abs().mean())
    assert before > 2.0
    assert after < 0.4 * before


def test_noisy_poses_pull_the_boxes_less_with_corrections(box_views):
    """Every source view off by 0.5 degrees and 10 cm (random, per axis): the boxes land
    nearer their cars with the corrections than without."""
    _, target, config, views = box_views
    config = config.with_steps(200)
    generator = torch.Generator().manual_seed(0)
    wrong = views
    for view in range(1, len(views.frames)):
        rotation = (torch.randn(3, generator=generator) * 0.5).tolist()
        wrong = _with_pose(wrong, view, _perturbation(rotation, torch.randn(3, generator=generator) * 0.1))
    off = _centre_errors(optimise_target(wrong, config), views, target.target_frame)
    on = _centre_errors(optimise_target(wrong, dataclasses.replace(config, robust=CORRECTION)),
                        views, target.target_frame)
    assert off.mean() > 0.25
    assert on.mean() < 0.8 * off.mean()


def test_the_record_lists_the_corrections_and_off_adds_nothing(box_views):
    sequence, target, config, _ = box_views
    config = config.with_steps(20)
    on = optimise_and_score(sequence, target, dataclasses.replace(config, robust=CORRECTION))
    assert set(on.record["pose_corrections"]) == {str(f) for f in target.source_frames}
    entry = on.record["pose_corrections"][str(target.source_frames[0])]
    assert len(entry["translation_m"]) == 3 and len(entry["rotation_deg"]) == 3
    off = optimise_and_score(sequence, target, config)
    assert "pose_corrections" not in off.record
    assert not any(key.startswith("pose_corrections") for key in off.boxes.scene_state)


def test_the_dense_renderer_in_ray_chunks_moves_the_corrections(box_views):
    """The chunked dense path (``paper``: each chunk back-propagated on its own, the
    corrections among the scene's parameters) runs with corrections and moves them."""
    _, _, config, views = box_views
    config = dataclasses.replace(config, fast=None, robust=CORRECTION,
                                 render=dataclasses.replace(config.render, ray_chunk=16))
    boxes = optimise_target(views, config.with_steps(3))
    moved = [max(map(abs, entry["translation_m"])) for entry in boxes.pose_corrections.values()]
    assert max(moved) > 0.0
    assert all(np.isfinite(moved))


def test_group_frames_take_the_corrected_pose_unless_told_not_to(box_views):
    sequence, target, config, _ = box_views
    config = dataclasses.replace(config.with_steps(20), robust=CORRECTION)
    shared = [f for f in target.group_frames if f in target.source_frames]
    if not shared:
        pytest.skip("no group frame is an optimisation view in this scene")
    on = optimise_and_score(sequence, target, config)
    off = optimise_and_score(sequence, target, dataclasses.replace(
        config, robust=dataclasses.replace(CORRECTION, pose_correction_group=False)))
    np.testing.assert_array_equal(on.boxes.centre, off.boxes.centre)
    where = lambda labels: [(o.location, o.rotation_y) for o in labels]  # noqa: E731
    # The target frame is the gauge: the same boxes there (the confidence reads the corrected
    # source views, so the scores may differ); a shared frame's boxes follow its correction.
    assert where(on.labels[target.target_frame]) == where(off.labels[target.target_frame])
    assert all(where(on.labels[f]) != where(off.labels[f]) for f in shared)

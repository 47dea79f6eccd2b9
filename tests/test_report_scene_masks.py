"""Rendered masks through the auto-labeler's own SilhouetteScene, rebuilt from a target record."""

from pathlib import Path

import numpy as np
import pytest
import torch

from vsrd.report.build import camera_to_aligned, mask_renderer_for, record_box_renderer
from vsrd.report.masks import pixel_rays, render_label_map
from vsrd.report.records import RecordBox, TargetRecord
from vsrd.report.scene_masks import SceneRenderOptions, record_scene, record_scene_renderer, render_settings

INTRINSICS = np.array([[30.0, 0.0, 24.0], [0.0, 30.0, 12.0], [0.0, 0.0, 1.0]])
WIDTH, HEIGHT = 48, 24
FAST = SceneRenderOptions(far=25.0, coarse_samples=32, fine_samples=32)


def _record(config: dict | None = None) -> TargetRecord:
    pitch = 0.05
    cos, sin = np.cos(pitch), np.sin(pitch)
    boxes = [
        RecordBox(26001, np.array([-1.5, 0.5, 10.0]), np.array([4.0, 1.5, 1.8]), 0.3, 0.9, np.zeros(3), 0.0),
        RecordBox(26002, np.array([3.0, 0.4, 15.0]), np.array([3.8, 1.4, 1.7]), -1.2, 0.5, np.zeros(3), 0.0),
    ]
    return TargetRecord(Path("t.json"), "s", 0, [0], [], [26001, 26002],
                        np.array([[1.0, 0.0, 0.0], [0.0, cos, -sin], [0.0, sin, cos]]), boxes, [],
                        config=config or {})


def test_rebuilt_scene_holds_the_record_boxes():
    record = _record()
    centre, size, yaw = record_scene(record).boxes.decode()
    np.testing.assert_allclose(centre.numpy(), [b.centre for b in record.boxes], atol=1e-4)
    np.testing.assert_allclose(size.numpy(), [b.size_lhw for b in record.boxes], atol=1e-4)
    np.testing.assert_allclose(yaw.numpy(), [b.yaw for b in record.boxes], atol=1e-5)


def test_settings_come_from_the_record_then_the_options():
    record = _record({"render": {"near": 0.5, "far": 60.0, "coarse_samples": 10, "fine_samples": 20,
                                 "std_end": 0.2, "temperature_end": 0.3, "soft_union": False}})
    settings = render_settings(record, SceneRenderOptions(far=40.0))
    assert settings["near"] == 0.5 and settings["far"] == 40.0 and settings["coarse_samples"] == 10
    assert settings["std"] == 0.2 and settings["temperature"] == 0.3 and settings["soft"] is False
    assert settings["use_residual"] is False and settings["perturb"] is False
    assert render_settings(_record(), SceneRenderOptions())["far"] == 100.0  # paper preset


def test_scene_labels_agree_with_the_exact_cuboid_silhouettes():
    record = _record()
    origins, directions, grid = pixel_rays(
        torch.tensor(INTRINSICS), torch.tensor(camera_to_aligned(record.aligned_to_camera)), (WIDTH, HEIGHT), 1
    )
    scene_render, scene_ids = record_scene_renderer(record, FAST)
    exact_render, exact_ids = record_box_renderer(record)
    assert scene_ids == exact_ids == [26001, 26002]
    soft = render_label_map(scene_render, origins, directions, grid, 200).numpy()
    exact = render_label_map(exact_render, origins, directions, grid, 200).numpy()
    assert soft.shape == exact.shape == (HEIGHT, WIDTH, 2)
    assert exact[..., 0].sum() > 40 and exact[..., 1].sum() > 10
    assert ((soft >= -1e-6) & (soft <= 1 + 1e-6)).all()
    agreement = ((soft > 0.5) == (exact > 0.5)).mean()
    assert agreement > 0.95


def test_unknown_renderer_name_is_refused():
    with pytest.raises(ValueError, match="unknown mask renderer"):
        mask_renderer_for("raytrace")
    assert mask_renderer_for("scene") is record_scene_renderer

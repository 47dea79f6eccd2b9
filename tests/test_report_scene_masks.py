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


def _saved_residual(tmp_path: Path, record: TargetRecord) -> TargetRecord:
    """The record moved to ``tmp_path`` with a saved scene state holding a residual field."""
    import dataclasses

    from vsrd.autolabel.fields import ResidualDistanceField

    residual_config = {"embedding_dim": 8, "hidden_dim": 8, "hidden_layers": 1,
                       "field_hidden_dim": 8, "field_hidden_layers": 1, "octaves": 2,
                       "distance_scale": 10.0, "output_offset": -1.0, "distinct_embeddings": True}
    torch.manual_seed(0)
    field = ResidualDistanceField(len(record.boxes), **residual_config)
    state = {f"residual.{key}": value for key, value in field.state_dict().items()}
    torch.save(state, tmp_path / "t.pt")
    return dataclasses.replace(record, path=tmp_path / "t.json",
                               config={**record.config, "residual": residual_config})


def test_saved_residual_field_carves_the_rendered_shapes(tmp_path):
    plain = _record()
    carved = _saved_residual(tmp_path, plain)
    origins, directions, grid = pixel_rays(
        torch.tensor(INTRINSICS), torch.tensor(camera_to_aligned(plain.aligned_to_camera)), (WIDTH, HEIGHT), 1
    )
    plain_render, _ = record_scene_renderer(plain, FAST)  # no .pt beside t.json: cuboids alone
    carved_render, ids = record_scene_renderer(carved, FAST)
    assert ids == [26001, 26002]
    plain_labels = render_label_map(plain_render, origins, directions, grid, 200).numpy()
    carved_labels = render_label_map(carved_render, origins, directions, grid, 200).numpy()
    # The residual is positive (it only removes volume): every instance covers less, none more.
    assert (carved_labels.sum(axis=(0, 1)) < plain_labels.sum(axis=(0, 1)) - 1.0).all()
    assert render_settings(carved, FAST, use_residual=True)["use_residual"] is True


def test_corrupt_saved_scene_state_names_the_file(tmp_path):
    from vsrd.data.sequence import DataError

    record = _saved_residual(tmp_path, _record())
    (tmp_path / "t.pt").write_bytes(b"not a torch file")
    with pytest.raises(DataError, match="t.pt"):
        record_scene_renderer(record, FAST)

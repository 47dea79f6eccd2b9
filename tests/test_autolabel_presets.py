"""The `paper` preset pins every value DESIGN.md lists for the released code (our box axes)."""

import math

import pytest

from vsrd.autolabel.config import paper_preset, preset


def test_paper_preset_matches_design_md():
    config = paper_preset()
    t, r, b, res, ren, loss, opt = (config.targets, config.rays, config.boxes, config.residual,
                                    config.render, config.losses, config.optim)
    assert (t.min_mask_area, t.min_box_side, t.covisibility, t.num_sources) == (128, 16.0, 0.5, 16)
    assert (r.soft_mask_temperature, r.rays_per_step, r.silhouette_targets) == (10.0, 1000, "soft")
    assert b.location_range == ((-50.0, 50.0), (1.55 - 0.875 - 5, 1.55 - 0.875 + 5), (0.0, 100.0))
    # DESIGN.md's half-size box [0.75, 1] x [0.75, 1] x [1.5, 2.5] is (width, height, length) in
    # the released code's axes; ours are (length, height, width).
    assert b.half_size_range == ((1.5, 2.5), (0.75, 1.0), (0.75, 1.0))
    assert b.initial_location == pytest.approx((0.0, 0.675, 50.0))
    assert b.initial_size == (4.0, 1.75, 1.75)
    assert b.initial_yaw == pytest.approx(-math.pi / 2)  # the released yaw 0: along the optical axis
    assert (res.embedding_dim, res.hidden_dim, res.hidden_layers) == (256, 256, 4)
    assert (res.field_hidden_dim, res.field_hidden_layers, res.octaves) == (16, 4, 8)
    assert (res.distance_scale, res.output_offset) == (100.0, 1.0)
    assert (ren.near, ren.far, ren.coarse_samples, ren.fine_samples) == (0.0, 100.0, 100, 100)
    assert (ren.std_start, ren.std_end, ren.temperature_start, ren.temperature_end) == (1.0, 0.1, 1.0, 0.1)
    # Not a released value but a way to compute it: 1000 rays in 8 chunks, the same losses to
    # round-off (tests/test_autolabel_pinned_losses.py).
    assert ren.ray_chunk == 125
    assert (loss.projection_weight, loss.huber_weight, loss.diou_weight) == (1.0, 1.0, 0.1)
    assert (loss.silhouette_weight, loss.eikonal_weight) == (1.0, 0.01)
    assert loss.use_silhouette and loss.use_residual
    assert (opt.steps, opt.warmup_steps, opt.final_lr_factor) == (3000, 1000, 0.01)
    assert (opt.box_lr, opt.embedding_lr, opt.hypernetwork_lr) == (1e-2, 1e-3, 1e-4)
    assert config.fast is None


def test_unknown_preset_lists_the_names():
    with pytest.raises(ValueError, match=r"unknown preset 'slow'.*'fast', 'paper', 'quick'"):
        preset("slow")

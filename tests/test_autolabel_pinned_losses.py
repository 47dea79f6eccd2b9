"""Pinned losses of the first steps of ``paper`` and ``fast`` on the hand-made box scene.

Speed work on the renderer and the residual field (batched per-instance MLPs, analytic cuboid
gradients, compact reachable-box evaluation) must not change the numbers: these values were
computed with the code before that work (commit 4a1c53a) and every later version must
reproduce them to float32 round-off. The paper preset keeps its real residual field (256-d
hypernetwork, 1,617 MLP weights per instance); rays, samples and thresholds are cut to the
small scene.
"""

from __future__ import annotations

import dataclasses
import threading

import numpy as np
import pytest
import torch

from box_scene import SEQUENCE, scene_config, write_box_scene
from vsrd.autolabel import residual_kernel
from vsrd.autolabel.config import fast_preset, paper_preset
from vsrd.autolabel.loop import optimise_target
from vsrd.autolabel.views import load_views
from vsrd.autolabel.targets import find_targets, visible_ids_by_frame
from vsrd.data.kitti360 import read_kitti360

STEPS = 6
"""Two box-only steps, then four with the residual field and the eikonal term (paper)."""

PAPER_TOTALS = [  # (total, projection, silhouette, eikonal) per step
    (37.051780700683594, 31.1837215423584, 5.868058681488037, 0.0),
    (36.14293670654297, 30.69224739074707, 5.450689792633057, 0.0),
    (36.57905197143555, 30.47646141052246, 6.102423667907715, 0.016948167234659195),
    (36.22745132446289, 30.38059425354004, 5.846783638000488, 0.007275698706507683),
    (36.426490783691406, 30.33614158630371, 6.090298175811768, 0.004996440373361111),
    (35.85348129272461, 30.315519332885742, 5.537911415100098, 0.005095365457236767),
]
FAST_TOTALS = [
    (0.3591988682746887, 0.1525706946849823, 0.20662817358970642, 0.0),
    (1.7290425300598145, 1.5076515674591064, 0.22139091789722443, 0.0),
    (1.3948808908462524, 1.1692057847976685, 0.22567515075206757, 0.0),
    (1.0710339546203613, 0.8992881178855896, 0.1717458963394165, 0.0),
    (0.9334526062011719, 0.7512327432632446, 0.18221983313560486, 0.0),
    (0.8081583380699158, 0.6768864393234253, 0.13127191364765167, 0.0),
]


@pytest.fixture(scope="module")
def box_target(tmp_path_factory):
    root = write_box_scene(tmp_path_factory.mktemp("boxes"))
    sequence = read_kitti360(root, SEQUENCE)
    small = scene_config()
    targets, _ = find_targets(visible_ids_by_frame(sequence, small.targets), small.targets,
                              sequence.name)
    target = targets[0]
    return load_views(sequence, target, target.view_frames, small.targets), small


def _on_small_scene(config, small):
    """``config`` with the small scene's thresholds, rays and sample bounds; every step logged."""
    return dataclasses.replace(
        config,
        targets=small.targets,
        rays=dataclasses.replace(config.rays, soft_mask_temperature=2.0, rays_per_step=64),
        render=dataclasses.replace(config.render, near=1.0, far=40.0,
                                   coarse_samples=min(config.render.coarse_samples, 32),
                                   fine_samples=min(config.render.fine_samples, 32)),
        optim=dataclasses.replace(config.optim, log_every=1),
    ).with_steps(STEPS)


def _losses(result):
    return [(r["total"], r["projection"], r["silhouette"], r["eikonal"])
            for r in result.loss_history]


@pytest.fixture(autouse=True)
def one_thread():
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def test_paper_losses_are_pinned(box_target):
    views, small = box_target
    config = _on_small_scene(paper_preset(), small)
    assert config.optim.warmup_steps == 2
    assert config.render.compiled_residual
    losses = _losses(optimise_target(views, config))
    assert not residual_kernel._DISABLED, residual_kernel._DISABLED  # the compiled kernel ran
    assert [s[3] > 0 for s in losses] == [False, False, True, True, True, True]
    torch.testing.assert_close(torch.tensor(losses, dtype=torch.float64),
                               torch.tensor(PAPER_TOTALS, dtype=torch.float64),
                               rtol=2e-4, atol=1e-6)


def test_paper_losses_are_pinned_through_autograd(box_target):
    """The same numbers without the compiled residual kernel (autograd's double backward)."""
    views, small = box_target
    config = _on_small_scene(paper_preset(), small)
    config = dataclasses.replace(config, render=dataclasses.replace(
        config.render, compiled_residual=False))
    torch.testing.assert_close(torch.tensor(_losses(optimise_target(views, config)),
                                            dtype=torch.float64),
                               torch.tensor(PAPER_TOTALS, dtype=torch.float64),
                               rtol=2e-4, atol=1e-6)


def test_fast_losses_are_pinned(box_target):
    views, small = box_target
    # Pinned with the preset's 16 + 16 samples of before issue 13 (the loop's numbers are
    # pinned here, not the preset's values: `fast` draws 8 + 8 since).
    old_samples = dataclasses.replace(fast_preset().render, coarse_samples=16, fine_samples=16)
    config = _on_small_scene(dataclasses.replace(fast_preset(), render=old_samples), small)
    losses = torch.tensor(_losses(optimise_target(views, config)), dtype=torch.float64)
    pinned = torch.tensor(FAST_TOTALS, dtype=torch.float64)
    # The renderer's term to round-off. The boxes start from `fast`'s initialiser, a few hundred
    # Adam steps whose float32 round-off differs between CPU kinds (the sandbox's AMD EPYC starts
    # the boxes apart from the machine these values were pinned on: 1e-3 relative in the first
    # projection loss): the projection term and the total to 2e-3 relative.
    torch.testing.assert_close(losses[:, 2], pinned[:, 2], rtol=2e-4, atol=1e-6)
    torch.testing.assert_close(losses, pinned, rtol=2e-3, atol=1e-6)


def test_paper_losses_are_pinned_in_ray_chunks(box_target):
    """``render.ray_chunk``: 64 rays in chunks of 16, each back-propagated on its own, give the
    losses of one pass over all rays."""
    views, small = box_target
    config = _on_small_scene(paper_preset(), small)
    config = dataclasses.replace(config, render=dataclasses.replace(config.render, ray_chunk=16))
    losses = _losses(optimise_target(views, config))
    torch.testing.assert_close(torch.tensor(losses, dtype=torch.float64),
                               torch.tensor(PAPER_TOTALS, dtype=torch.float64),
                               rtol=2e-4, atol=1e-6)


def test_chunks_on_two_threads_give_the_numbers_of_one_thread(box_target, monkeypatch):
    """``render.chunk_threads=2``: the 4 chunks rendered two at a time on two threads give the
    pinned losses and, bit for bit, the losses and boxes of one thread rendering them one after
    another (each chunk's gradients are added in chunk order); the process's intra-op threads
    are left as they were."""
    from vsrd.autolabel import chunk_threads, loop, scene

    thread_names = set()

    def spying(work, items, workers):
        def named(item):
            thread_names.add(threading.current_thread().name)
            return work(item)
        return chunk_threads.map_in_threads(named, items, workers)

    monkeypatch.setattr(loop, "map_in_threads", spying)
    monkeypatch.setattr(scene, "map_in_threads", spying)
    views, small = box_target
    config = _on_small_scene(paper_preset(), small)
    render = dataclasses.replace(config.render, ray_chunk=16)
    one = dataclasses.replace(config, render=render)
    two = dataclasses.replace(config, render=dataclasses.replace(render, chunk_threads=2))
    first, sequential = optimise_target(views, two), optimise_target(views, one)
    assert torch.get_num_threads() == 1
    assert len({name for name in thread_names if name.startswith("vsrd-chunks")}) == 2
    torch.testing.assert_close(torch.tensor(_losses(first), dtype=torch.float64),
                               torch.tensor(PAPER_TOTALS, dtype=torch.float64),
                               rtol=2e-4, atol=1e-6)
    assert _losses(first) == _losses(sequential)
    for name in ("centre", "size", "yaw"):
        np.testing.assert_array_equal(getattr(first, name), getattr(sequential, name))


@pytest.mark.parametrize("weighting", ["none", "cauchy"])
def test_ray_chunks_give_the_boxes_of_one_pass_with_motion(box_target, weighting):
    """Moving boxes (per-ray poses share the boxes' graph with the projection loss) and robust
    ray weights (normalised over all rays): chunked and one-pass runs end at the same boxes."""
    views, small = box_target
    base = _on_small_scene(paper_preset(), small).with_motion(True)
    base = dataclasses.replace(base, robust=dataclasses.replace(base.robust,
                                                                view_weighting=weighting))
    chunked = dataclasses.replace(base, render=dataclasses.replace(base.render, ray_chunk=24))
    threaded = dataclasses.replace(chunked, render=dataclasses.replace(chunked.render,
                                                                       chunk_threads=2))
    one = optimise_target(views, base)
    for split in (optimise_target(views, chunked), optimise_target(views, threaded)):
        torch.testing.assert_close(torch.tensor(_losses(split)), torch.tensor(_losses(one)),
                                   rtol=1e-4, atol=1e-6)
        for name in ("centre", "size", "yaw"):
            np.testing.assert_allclose(getattr(split, name), getattr(one, name),
                                       rtol=0, atol=1e-4)

"""Seconds per silhouette render (forward + backward) and accuracy of the renderers.

Usage::

    python bench/autolabel_render.py [--repeats 5] [--threads 1] [--boxes 4]

Scene: ``--boxes`` cars 6 to 20 m ahead, 1000 rays aimed near them (as mask-guided rays are),
float32, CPU. Rows:

- ``paper``: :meth:`SilhouetteScene.render`, 100 coarse + 100 fine samples over 0-100 m, cuboids
  only / with the residual field (exact) / residual only within 3 m of a box;
- ``fast``: :meth:`SilhouetteScene.render_in_boxes`, 16 + 16 samples inside the boxes grown by
  ``max(0.5, 3 std)`` m, soft-min over the reachable boxes (and the dense variant).

Accuracy: mean absolute difference of the rendered labels from a reference render of 2000
deterministic samples over 0-40 m (no residual), at the same std.
(Brought in from engineer M's timing script, extended with the fast renderer.)
"""

from __future__ import annotations

import argparse
import statistics
import time

import torch

from vsrd.autolabel.fields import BoxParameters, ResidualDistanceField
from vsrd.autolabel.scene import SilhouetteScene

STD = 0.5
"""NeuS std and union temperature of the timed renders (metres)."""


def build_scene(boxes: int, seed: int = 0) -> SilhouetteScene:
    generator = torch.Generator().manual_seed(seed)
    centres = torch.tensor([[0.0, 0.675, 13.0]] * boxes) + (
        torch.rand(boxes, 3, generator=generator) - 0.5) * torch.tensor([12.0, 0.2, 14.0])
    parameters = BoxParameters(
        boxes, ((-50, 50), (1.55 - 0.875 - 5, 1.55 - 0.875 + 5), (0, 100)),
        ((1.5, 2.5), (0.75, 1.0), (0.75, 1.0)), centres, torch.tensor([[4.0, 1.75, 1.75]] * boxes),
        torch.rand(boxes, generator=generator) * 3,
    )
    return SilhouetteScene(parameters, ResidualDistanceField(boxes))


def aimed_rays(scene: SilhouetteScene, count: int, seed: int = 0) -> tuple[torch.Tensor, torch.Tensor]:
    generator = torch.Generator().manual_seed(seed)
    centres = scene.boxes.decode_centre().detach()
    picks = torch.randint(0, centres.shape[0], (count,), generator=generator)
    aim = centres[picks] + (torch.rand(count, 3, generator=generator) - 0.5) * torch.tensor(
        [5.0, 2.5, 2.5])
    return torch.zeros(count, 3), torch.nn.functional.normalize(aim, dim=-1)


def timed(render, repeats: int) -> tuple[float, float, torch.Tensor]:
    forward, total, labels = [], [], None
    for _ in range(repeats):
        start = time.perf_counter()
        out = render()
        middle = time.perf_counter()
        (out.labels.sum() + out.eikonal).backward()
        end = time.perf_counter()
        forward.append(middle - start)
        total.append(end - start)
        labels = out.labels.detach()
    return statistics.median(forward), statistics.median(total), labels


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--boxes", type=int, default=4)
    parser.add_argument("--rays", type=int, default=1000)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    scene = build_scene(args.boxes)
    origins, directions = aimed_rays(scene, args.rays)
    common = dict(std=STD, temperature=STD)
    with torch.no_grad():
        reference = scene.render(origins, directions, near=0.0, far=40.0, coarse_samples=2000,
                                 fine_samples=100, perturb=False, use_residual=False,
                                 eikonal=False, **common).labels
    paper = dict(near=0.0, far=100.0, coarse_samples=100, fine_samples=100, **common)
    fast = dict(margin=max(0.5, 3 * STD), coarse_samples=16, fine_samples=16, **common)
    cases = [
        ("paper, cuboids only", lambda: scene.render(
            origins, directions, use_residual=False, eikonal=False, **paper), True),
        ("paper, residual exact", lambda: scene.render(
            origins, directions, use_residual=True, eikonal=True, **paper), False),
        ("paper, residual within 3 m", lambda: scene.render(
            origins, directions, use_residual=True, eikonal=True, residual_margin=3.0, **paper),
            False),
        ("fast, cuboids, reachable boxes", lambda: scene.render_in_boxes(
            origins, directions, use_residual=False, eikonal=False, **fast), True),
        ("fast, cuboids, all boxes", lambda: scene.render_in_boxes(
            origins, directions, use_residual=False, eikonal=False, reachable_only=False,
            **fast), True),
        ("fast, residual within 3 std", lambda: scene.render_in_boxes(
            origins, directions, use_residual=True, eikonal=True, residual_margin=3 * STD,
            **fast), False),
    ]
    print(f"{args.rays} rays, {args.boxes} boxes, std {STD}, threads {torch.get_num_threads()}, "
          f"median of {args.repeats}\n")
    print("| renderer | forward s | forward + backward s | mean abs label error vs reference |")
    print("|---|---|---|---|")
    for name, render, comparable in cases:
        forward, total, labels = timed(render, args.repeats)
        error = f"{float((labels - reference).abs().mean()):.4f}" if comparable else "(residual)"
        print(f"| {name} | {forward:.3f} | {total:.3f} | {error} |")


if __name__ == "__main__":
    main()

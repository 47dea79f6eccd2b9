"""Optimisation of one target's boxes from its views' 2D instance masks (paper Sec. 3.1).

:func:`load_views` turns a :class:`~vsrd.autolabel.targets.Target` into tensors (masks, boxes,
poses relative to the target's gravity-aligned frame) reading only the Sequence; then
:func:`optimise_target` runs Adam on the boxes (and, after the warm-up, the residual distance
field) against the multi-view projection loss and the silhouette loss, and
:func:`score_boxes` gives each optimised box its confidence over the target's group.

Frames: boxes live in the target's gravity-aligned frame (``p_camera = aligned_to_camera @
p_aligned``); ``aligned_to_view`` maps such points into each view's camera. Metres, radians,
pixels.
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass, field
from collections.abc import Callable

import numpy as np
import torch
from jaxtyping import Bool, Float
from torch import Tensor

from vsrd.autolabel.config import AutolabelConfig, TargetConfig
from vsrd.autolabel.confidence import confidence_scores
from vsrd.autolabel.fields import BoxParameters, ResidualDistanceField
from vsrd.autolabel.losses import box_diou, hungarian_match, projection_loss, silhouette_loss
from vsrd.autolabel.rays import RaySampler, rays_in_frame, stack_instance_sdfs, visibility
from vsrd.autolabel.scene import SilhouetteScene
from vsrd.autolabel.targets import Target, visible_instances
from vsrd.data.sequence import DataError, Sequence
from vsrd.geometry import gravity_alignment, project_boxes, transform_boxes

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class TargetViews:
    """What one target's optimisation (or scoring) reads, as tensors. No 3D ground truth.

    Attributes:
        frames: the view frames (``V``); for optimisation the target first, then the sources.
        instance_ids: the target's instance ids (``N``), column order of every per-instance tensor.
        intrinsics: (3, 3) pinhole matrix, pixels.
        image_size: (W, H) pixels.
        aligned_to_camera: (3, 3) rotation from the target's aligned frame to its camera.
        aligned_to_view: (V, 4, 4) maps aligned-frame points into each view's camera.
        mask_boxes: (V, N, 4) tight boxes ``(x1, y1, x2, y2)`` of the refined masks (zeros where
            an instance is not visible).
        mask_visible: (V, N) whether the instance is visible in the view.
        instance_sdfs: (V, N, H, W) signed distance (pixels) to each refined mask's contour, or
            None when loaded only for scoring.
    """

    frames: tuple[int, ...]
    instance_ids: tuple[int, ...]
    intrinsics: Float[Tensor, "3 3"]
    image_size: tuple[int, int]
    aligned_to_camera: Float[Tensor, "3 3"]
    aligned_to_view: Float[Tensor, "V 4 4"]
    mask_boxes: Float[Tensor, "V N 4"]
    mask_visible: Bool[Tensor, "V N"]
    instance_sdfs: Float[Tensor, "V N H W"] | None

    def to(self, device: torch.device | str) -> "TargetViews":
        move = lambda tensor: None if tensor is None else tensor.to(device)  # noqa: E731
        return TargetViews(
            self.frames, self.instance_ids, move(self.intrinsics), self.image_size,
            move(self.aligned_to_camera), move(self.aligned_to_view), move(self.mask_boxes),
            move(self.mask_visible), move(self.instance_sdfs),
        )


def _checked_pose(sequence: Sequence, frame: int) -> np.ndarray:
    pose = np.asarray(sequence.frame(frame).cam_to_world, dtype=np.float64)
    if pose.shape != (4, 4) or not np.isfinite(pose).all():
        raise DataError(f"{sequence.name}: frame {frame} has a non-finite or malformed pose")
    return pose


def load_views(
    sequence: Sequence,
    target: Target,
    frames: tuple[int, ...],
    config: TargetConfig,
    with_sdfs: bool = True,
) -> TargetViews:
    """Masks, mask boxes and relative poses of ``frames`` for ``target``'s instances.

    Args:
        frames: the views to load (e.g. ``target.view_frames`` or ``target.group_frames``).
        with_sdfs: also build the per-instance contour distances (needed for ray sampling).
    """
    target_pose = _checked_pose(sequence, target.target_frame)
    aligned_to_camera = gravity_alignment(torch.from_numpy(target_pose)).numpy()
    aligned_to_target = np.eye(4)
    aligned_to_target[:3, :3] = aligned_to_camera
    transforms, masks = [], []
    boxes = np.zeros((len(frames), len(target.instance_ids), 4), dtype=np.float32)
    for view, frame in enumerate(frames):
        view_pose = _checked_pose(sequence, frame)
        transforms.append(np.linalg.inv(view_pose) @ target_pose @ aligned_to_target)
        instances = visible_instances(sequence, frame, config)
        masks.append({i: instances[i].mask for i in target.instance_ids if i in instances})
        for column, instance_id in enumerate(target.instance_ids):
            if instance_id in instances:
                boxes[view, column] = instances[instance_id].box2d
    return TargetViews(
        frames=tuple(frames),
        instance_ids=target.instance_ids,
        intrinsics=torch.from_numpy(np.asarray(sequence.intrinsics, dtype=np.float32)),
        image_size=tuple(sequence.image_size),
        aligned_to_camera=torch.from_numpy(aligned_to_camera.astype(np.float32)),
        aligned_to_view=torch.from_numpy(np.stack(transforms).astype(np.float32)),
        mask_boxes=torch.from_numpy(boxes),
        mask_visible=visibility(masks, target.instance_ids),
        instance_sdfs=stack_instance_sdfs(masks, target.instance_ids, sequence.image_size)
        if with_sdfs else None,
    )


def cosine_anneal(start: float, end: float, progress: float) -> float:
    """``end + (start - end) (1 + cos(pi t)) / 2`` for progress ``t`` in [0, 1]."""
    return end + (start - end) * 0.5 * (1.0 + math.cos(math.pi * min(max(progress, 0.0), 1.0)))


def match_instances(
    projected: Float[Tensor, "N 4"], mask_boxes: Float[Tensor, "N 4"]
) -> Tensor:
    """Instance column of each box: Hungarian matching on ``-DIoU`` in the target view."""
    pairs = (projected.shape[0], mask_boxes.shape[0], 4)
    cost = -box_diou(projected[:, None, :].expand(pairs), mask_boxes[None, :, :].expand(pairs))
    rows, cols = hungarian_match(cost.detach().cpu())
    instance_of_box = torch.empty(projected.shape[0], dtype=torch.long)
    instance_of_box[rows] = cols
    return instance_of_box.to(projected.device)


@dataclass
class OptimisedBoxes:
    """Result of one target's optimisation, boxes in the target's aligned frame.

    Attributes:
        instance_ids: the instance each box was matched to (final matching), per box.
        centre: (N, 3) metres; size: (N, 3) (l, h, w) metres; yaw: (N,) radians.
        loss_history: ``{"step", "total", "projection", "silhouette", "eikonal"}`` every
            ``log_every`` steps and at the last step.
        steps: steps run; seconds: wall time of the loop.
        nonfinite_steps: steps whose gradients held NaN or inf; their update was skipped (the
            parameters stay finite), as mixed-precision loss scalers do.
        scene_state: the optimised scene's ``state_dict`` on the CPU (boxes and residual
            field), saved beside the target record for reports.
    """

    instance_ids: tuple[int, ...]
    centre: np.ndarray
    size: np.ndarray
    yaw: np.ndarray
    loss_history: list[dict[str, float]] = field(default_factory=list)
    steps: int = 0
    seconds: float = 0.0
    nonfinite_steps: int = 0
    scene_state: dict[str, Tensor] | None = None


def ray_sampler(views: TargetViews, config: AutolabelConfig) -> RaySampler | None:
    """The mask-guided ray sampler of a target's views, or None without the silhouette loss."""
    if not config.losses.use_silhouette:
        return None
    return RaySampler(
        views.instance_sdfs, config.rays.soft_mask_temperature,
        hard_targets=config.rays.silhouette_targets == "hard",
    )


def finite_gradients(module: torch.nn.Module) -> bool:
    """Whether every gradient of the module's parameters is finite."""
    return all(
        bool(torch.isfinite(p.grad).all()) for p in module.parameters() if p.grad is not None
    )


def scene_state_on_cpu(scene: SilhouetteScene) -> dict[str, Tensor]:
    """Detached CPU copy of a scene's ``state_dict``."""
    return {name: value.detach().cpu().clone() for name, value in scene.state_dict().items()}


def build_scene(num_boxes: int, config: AutolabelConfig, device: torch.device | str) -> SilhouetteScene:
    """Boxes at the preset's initial pose (and the residual field when enabled) on ``device``."""
    boxes_config = config.boxes
    boxes = BoxParameters(
        num_boxes,
        location_range=boxes_config.location_range,
        half_size_range=boxes_config.half_size_range,
        initial_location=torch.tensor(boxes_config.initial_location).repeat(num_boxes, 1),
        initial_size=torch.tensor(boxes_config.initial_size).repeat(num_boxes, 1),
        initial_yaw=torch.full((num_boxes,), boxes_config.initial_yaw),
    )
    residual = None
    if config.losses.use_residual and config.losses.use_silhouette:
        r = config.residual
        residual = ResidualDistanceField(
            num_boxes, embedding_dim=r.embedding_dim, hidden_dim=r.hidden_dim,
            hidden_layers=r.hidden_layers, field_hidden_dim=r.field_hidden_dim,
            field_hidden_layers=r.field_hidden_layers, octaves=r.octaves,
            distance_scale=r.distance_scale, output_offset=r.output_offset,
            distinct_embeddings=r.distinct_embeddings,
        )
    return SilhouetteScene(boxes, residual).to(device)


def build_optimizer(
    scene: SilhouetteScene, config: AutolabelConfig
) -> tuple[torch.optim.Adam, torch.optim.lr_scheduler.ExponentialLR]:
    """Adam with three groups (boxes, embeddings, hypernetwork), each decaying exponentially to
    ``final_lr_factor`` of its rate over the steps."""
    optim = config.optim
    groups = [{"params": list(scene.boxes.parameters()), "lr": optim.box_lr}]
    if scene.residual is not None:
        groups.append({"params": [scene.residual.embeddings], "lr": optim.embedding_lr})
        groups.append({"params": list(scene.residual.hypernetwork.parameters()),
                       "lr": optim.hypernetwork_lr})
    optimizer = torch.optim.Adam(groups)
    gamma = optim.final_lr_factor ** (1.0 / max(optim.steps, 1))
    return optimizer, torch.optim.lr_scheduler.ExponentialLR(optimizer, gamma=gamma)


def optimise_target(
    views: TargetViews,
    config: AutolabelConfig,
    device: torch.device | str = "cpu",
    on_log: Callable[[dict[str, float]], None] | None = None,
) -> OptimisedBoxes:
    """Fit one box per target instance to the views' masks.

    Per step: decode the boxes; match them to the instances by Hungarian on ``-DIoU`` in the
    target view (view 0); projection loss over all views where the matched instance is visible;
    with ``use_silhouette``, render ``rays_per_step`` mask-guided rays and add the silhouette
    BCE; after ``warmup_steps``, with ``use_residual``, add the residual field and the eikonal
    term. NeuS std and union temperature are cosine-annealed over the steps.

    Args:
        views: from :func:`load_views` with the target first; needs ``instance_sdfs`` when the
            silhouette loss is on.
        on_log: called with each loss-history record (e.g. to update a progress bar).
    """
    if config.losses.use_silhouette and views.instance_sdfs is None:
        raise ValueError("the silhouette loss needs views loaded with with_sdfs=True")
    views = views.to(device)
    optim, render, losses = config.optim, config.render, config.losses
    num_boxes = len(views.instance_ids)
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(optim.seed)
        scene = build_scene(num_boxes, config, device)
    optimizer, scheduler = build_optimizer(scene, config)
    generator = torch.Generator(device=device).manual_seed(optim.seed)
    sampler = ray_sampler(views, config)
    view_to_aligned = torch.linalg.inv(views.aligned_to_view)
    history: list[dict[str, float]] = []
    instance_of_box = torch.arange(num_boxes, device=device)
    nonfinite_steps = 0
    started = time.perf_counter()
    for step in range(optim.steps):
        progress = step / max(optim.steps - 1, 1)
        centre, size, yaw = scene.boxes.decode()
        projected, _ = project_boxes(
            centre, size, yaw, views.aligned_to_view, views.intrinsics, views.image_size,
            optim.projection_near,
        )
        instance_of_box = match_instances(projected[0], views.mask_boxes[0])
        projection = projection_loss(
            projected, views.mask_boxes[:, instance_of_box], views.mask_visible[:, instance_of_box],
            huber_weight=losses.huber_weight, diou_weight=losses.diou_weight,
        )
        total = losses.projection_weight * projection
        silhouette = eikonal = torch.zeros((), device=device)
        if sampler is not None:
            residual_on = losses.use_residual and step >= optim.warmup_steps
            batch = sampler.sample(config.rays.rays_per_step, generator)
            origins, directions = rays_in_frame(
                view_to_aligned, views.intrinsics, batch.views, batch.pixels
            )
            rendered = scene.render(
                origins, directions, near=render.near, far=render.far,
                coarse_samples=render.coarse_samples, fine_samples=render.fine_samples,
                std=cosine_anneal(render.std_start, render.std_end, progress),
                temperature=cosine_anneal(render.temperature_start, render.temperature_end, progress),
                use_residual=residual_on, eikonal=residual_on,
                cos_anneal_ratio=progress if render.cos_anneal else 1.0,
                soft=render.soft_union, residual_margin=render.residual_margin,
                perturb=render.perturb, generator=generator,
            )
            silhouette = silhouette_loss(rendered.labels, batch.targets[:, instance_of_box])
            total = total + losses.silhouette_weight * silhouette
            if residual_on:
                eikonal = rendered.eikonal
                total = total + losses.eikonal_weight * eikonal
        optimizer.zero_grad(set_to_none=True)
        total.backward()
        if finite_gradients(scene):
            optimizer.step()
        else:
            nonfinite_steps += 1
        scheduler.step()
        if step % optim.log_every == 0 or step == optim.steps - 1:
            record = {
                "step": step, "total": float(total.detach()),
                "projection": float(projection.detach()),
                "silhouette": float(silhouette.detach()), "eikonal": float(eikonal.detach()),
            }
            history.append(record)
            if on_log is not None:
                on_log(record)
    seconds = time.perf_counter() - started
    if nonfinite_steps:
        log.warning("%d of %d steps had non-finite gradients and were skipped",
                    nonfinite_steps, optim.steps)
    with torch.no_grad():
        centre, size, yaw = scene.boxes.decode()
    ids = tuple(views.instance_ids[int(i)] for i in instance_of_box.cpu())
    return OptimisedBoxes(
        instance_ids=ids,
        centre=centre.cpu().double().numpy(),
        size=size.cpu().double().numpy(),
        yaw=yaw.cpu().double().numpy(),
        loss_history=history,
        steps=optim.steps,
        seconds=seconds,
        nonfinite_steps=nonfinite_steps,
        scene_state=scene_state_on_cpu(scene),
    )


def score_boxes(
    boxes: OptimisedBoxes, group_views: TargetViews, near: float
) -> np.ndarray:
    """Confidence of each box: Hungarian-matched mean 2D IoU with the mask boxes over the group's
    frames (static world: the boxes are carried there by the poses). (N,) in [0, 1]."""
    projected, valid = project_boxes(
        torch.from_numpy(boxes.centre).float(), torch.from_numpy(boxes.size).float(),
        torch.from_numpy(boxes.yaw).float(), group_views.aligned_to_view.cpu(),
        group_views.intrinsics.cpu(), group_views.image_size, near,
    )
    _, confidence = confidence_scores(
        projected, valid, group_views.mask_boxes.cpu(), group_views.mask_visible.cpu()
    )
    return confidence.double().numpy()


def boxes_in_camera(
    boxes: OptimisedBoxes, aligned_to_view: Float[Tensor, "4 4"]
) -> tuple[np.ndarray, np.ndarray]:
    """Centres (N, 3) and yaws (N,) of the boxes in one view's camera frame."""
    centre, yaw = transform_boxes(
        aligned_to_view.double().cpu(), torch.from_numpy(boxes.centre), torch.from_numpy(boxes.yaw)
    )
    return centre.numpy(), yaw.numpy()

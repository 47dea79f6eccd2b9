"""One target's views as tensors: masks, mask boxes and poses relative to the target's
gravity-aligned frame, read from the Sequence only (never 3D ground truth).

Which instances count in a view (DESIGN.md "Targets"): in the target frame (view 0 of the
optimisation) the target limits (``min_mask_area`` / ``min_box_side``); in every other view the
*source* limits (``source_min_mask_area`` / ``source_min_box_side``, released code: 1 pixel), so
a target car that is small or partly hidden in a long-baseline view still supervises there
instead of turning into a silhouette negative. The target limits stay for choosing targets and
co-visibility (:mod:`vsrd.autolabel.targets`). Group frames (scoring, labels) show every target
instance above the target limits by construction, so both rules agree there.

Masks are refined once per frame: :class:`RefinedMasks` caches the refined instances of the
frames a target reads, shared by the optimisation views and the group views.

Frames: ``aligned_to_view`` maps aligned-frame points into each view's camera
(``p_view = aligned_to_view @ p_aligned``); metres, pixels.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from jaxtyping import Bool, Float
from torch import Tensor

from vsrd.autolabel.config import AutolabelConfig, TargetConfig
from vsrd.autolabel.rays import stack_instance_sdfs, visibility
from vsrd.autolabel.robust import fill_under_body as fill_gap
from vsrd.autolabel.robust import mask_edge_cuts as edge_cuts
from vsrd.autolabel.targets import Target, UprightPieces, passes_limits, refined_instances
from vsrd.data.sequence import DataError, Instance, Sequence
from vsrd.geometry import gravity_alignment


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
        timestamps: (V,) seconds of each view relative to the target frame (0 for the target
            frame), for a motion model; None only for hand-built views.
        mask_edge_cuts: (V, N, 4) whether each mask box edge is cut by a nearer car's mask
            (:func:`vsrd.autolabel.robust.mask_edge_cuts`), or None when not computed.
        unknown: (V, N) masks treated as unknown for their instance (no projection term, no
            silhouette supervision of that instance there; ``RobustConfig.track_outlier_growth``),
            or None when none are.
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
    timestamps: Float[Tensor, " V"] | None = None
    mask_edge_cuts: Bool[Tensor, "V N 4"] | None = None
    unknown: Bool[Tensor, "V N"] | None = None

    def to(self, device: torch.device | str) -> "TargetViews":
        move = lambda tensor: None if tensor is None else tensor.to(device)  # noqa: E731
        return TargetViews(
            self.frames, self.instance_ids, move(self.intrinsics), self.image_size,
            move(self.aligned_to_camera), move(self.aligned_to_view), move(self.mask_boxes),
            move(self.mask_visible), move(self.instance_sdfs), move(self.timestamps),
            move(self.mask_edge_cuts), move(self.unknown),
        )


class RefinedMasks:
    """Refined instances (:func:`~vsrd.autolabel.targets.refined_instances`) per frame,
    computed on first use and kept: one per target labeling, so each frame is refined once.
    ``min_piece_fraction``, ``upright``: keep the pieces of a mask split by a thin occluder
    (:func:`~vsrd.autolabel.targets.refine_mask`; ``RobustConfig.mask_piece_fraction``,
    ``mask_upright_piece_*``); :meth:`of_config` reads them from a configuration."""

    def __init__(
        self, sequence: Sequence, class_name: str, min_piece_fraction: float = 0.0,
        upright: UprightPieces | None = None,
    ) -> None:
        self.sequence = sequence
        self.class_name = class_name
        self.min_piece_fraction = min_piece_fraction
        self.upright = upright
        self._frames: dict[int, dict[int, Instance]] = {}

    @classmethod
    def of_config(cls, sequence: Sequence, config: AutolabelConfig) -> RefinedMasks:
        """The refined masks a run with ``config`` fits and scores its boxes on."""
        robust = config.robust
        upright = None if robust.mask_upright_piece_fraction <= 0 else UprightPieces(
            robust.mask_upright_piece_fraction, robust.mask_upright_piece_min_height,
            robust.mask_upright_piece_max_rise, robust.mask_upright_piece_min_area)
        return cls(sequence, config.targets.class_name, robust.mask_piece_fraction, upright)

    def __call__(self, frame: int) -> dict[int, Instance]:
        if frame not in self._frames:
            self._frames[frame] = refined_instances(self.sequence, frame, self.class_name,
                                                    self.min_piece_fraction, self.upright)
        return self._frames[frame]

    def forget_before(self, frame: int) -> None:
        """Drop the kept frames before ``frame`` (a caller walking a long sequence forwards)."""
        for kept in [f for f in self._frames if f < frame]:
            del self._frames[kept]


def checked_pose(sequence: Sequence, frame: int) -> np.ndarray:
    """The frame's (4, 4) camera-to-world pose; ``DataError`` naming the frame if malformed."""
    pose = np.asarray(sequence.frame(frame).cam_to_world, dtype=np.float64)
    if pose.shape != (4, 4) or not np.isfinite(pose).all():
        raise DataError(f"{sequence.name}: frame {frame} has a non-finite or malformed pose")
    return pose


def view_instances(
    masks: RefinedMasks, frame: int, is_target_frame: bool, config: TargetConfig
) -> dict[int, Instance]:
    """The refined instances that count in one view: target limits in the target frame,
    source limits elsewhere (module docstring)."""
    if is_target_frame:
        limits = (config.min_mask_area, config.min_box_side)
    else:
        limits = (config.source_min_mask_area, config.source_min_box_side)
    return {i: inst for i, inst in masks(frame).items() if passes_limits(inst, *limits)}


def relative_times(
    sequence: Sequence, target_frame: int, frames: tuple[int, ...]
) -> Float[Tensor, " V"]:
    """Seconds from the target frame to each frame (:meth:`Sequence.timestamp`: recorded
    times, else 10 Hz)."""
    origin = sequence.timestamp(target_frame)
    return torch.tensor([sequence.timestamp(frame) - origin for frame in frames],
                        dtype=torch.float32)


def load_views(
    sequence: Sequence,
    target: Target,
    frames: tuple[int, ...],
    config: TargetConfig,
    with_sdfs: bool = True,
    masks: RefinedMasks | None = None,
    fill_under_body: bool = False,
    cut_edge_px: int = 0,
    border_cut_bounds: bool = False,
) -> TargetViews:
    """Masks, mask boxes and relative poses of ``frames`` for ``target``'s instances.

    Args:
        frames: the views to load (e.g. ``target.view_frames`` or ``target.group_frames``).
        with_sdfs: also build the per-instance contour distances (needed for ray sampling).
        masks: the target's refined-mask cache (a fresh one if None); pass the same one to
            every load of a target so each frame is refined once.
        fill_under_body: the contour distances (silhouette targets) come from the masks with
            the gap under the body filled (:func:`vsrd.autolabel.robust.fill_under_body`);
            mask boxes are unchanged.
        cut_edge_px: > 0: also find the mask box edges cut by a nearer car's mask within that
            many pixels (``mask_edge_cuts``; any refined car of the frame can occlude).
        border_cut_bounds: a mask box touching the left or right image border also has its top
            and bottom edges cut (:func:`side_border_cuts`), whatever ``cut_edge_px``.
    """
    masks = masks if masks is not None else RefinedMasks(sequence, config.class_name)
    target_pose = checked_pose(sequence, target.target_frame)
    aligned_to_camera = gravity_alignment(torch.from_numpy(target_pose)).numpy()
    aligned_to_target = np.eye(4)
    aligned_to_target[:3, :3] = aligned_to_camera
    transforms, view_masks = [], []
    boxes = np.zeros((len(frames), len(target.instance_ids), 4), dtype=np.float32)
    cuts = np.zeros((len(frames), len(target.instance_ids), 4), dtype=bool)
    for view, frame in enumerate(frames):
        view_pose = checked_pose(sequence, frame)
        transforms.append(np.linalg.inv(view_pose) @ target_pose @ aligned_to_target)
        instances = view_instances(masks, frame, frame == target.target_frame, config)
        view_masks.append({i: instances[i].mask for i in target.instance_ids if i in instances})
        for column, instance_id in enumerate(target.instance_ids):
            if instance_id in instances:
                boxes[view, column] = instances[instance_id].box2d
                if cut_edge_px > 0:
                    cuts[view, column] = nearer_car_cuts(masks(frame), instance_id, cut_edge_px)
                if border_cut_bounds:
                    cuts[view, column] |= side_border_cuts(instances[instance_id].box2d,
                                                           sequence.image_size)
    return TargetViews(
        frames=tuple(frames),
        instance_ids=target.instance_ids,
        intrinsics=torch.from_numpy(np.asarray(sequence.intrinsics, dtype=np.float32)),
        image_size=tuple(sequence.image_size),
        aligned_to_camera=torch.from_numpy(aligned_to_camera.astype(np.float32)),
        aligned_to_view=torch.from_numpy(np.stack(transforms).astype(np.float32)),
        mask_boxes=torch.from_numpy(boxes),
        mask_visible=visibility(view_masks, target.instance_ids),
        instance_sdfs=stack_instance_sdfs(
            [{i: fill_gap(mask) for i, mask in view.items()} for view in view_masks]
            if fill_under_body else view_masks,
            target.instance_ids, sequence.image_size,
        ) if with_sdfs else None,
        timestamps=relative_times(sequence, target.target_frame, tuple(frames)),
        mask_edge_cuts=torch.from_numpy(cuts) if cut_edge_px > 0 or border_cut_bounds else None,
    )


def side_border_cuts(box: tuple[float, float, float, float], image_size: tuple[int, int]) -> np.ndarray:
    """(4,) bool: the top and bottom edges of a mask box that touches the left or right image
    border are cut: the car goes on beyond the border, where its nearer end may reach higher
    and lower in the image than what the image shows (the box projection's corners out there
    do); the touching edge itself needs no bound (the projection is clipped there too).

    >>> side_border_cuts((0, 230, 315, 375), (1408, 376)).tolist()
    [False, True, False, True]
    >>> side_border_cuts((5, 230, 315, 375), (1408, 376)).tolist()
    [False, False, False, False]
    """
    x1, _, x2, _ = box
    touches = x1 <= 0 or x2 >= image_size[0] - 1
    return np.array([False, touches, False, touches])


def nearer_car_cuts(instances: dict[int, Instance], instance_id: int, reach_px: int) -> np.ndarray:
    """(4,) bool: the edges of ``instance_id``'s mask box cut by the masks of the frame's other
    cars whose box bottom is lower in the image (nearer on a flat road)."""
    own = instances[instance_id]
    occluders = [other.mask for i, other in instances.items()
                 if i != instance_id and other.box2d[3] > own.box2d[3]]
    if not occluders:
        return np.zeros(4, dtype=bool)
    return edge_cuts(own.mask, own.box2d, np.logical_or.reduce(occluders), reach_px)

"""Labels on imperfect masks and poses: the ``fast`` preset against ``fast`` + the robust pieces.

Usage (resumable: finished targets are skipped on rerun)::

    python bench/autolabel_robust.py --work /tmp/vsrd-robust --prepare   # the data sets
    python bench/autolabel_robust.py --work /tmp/vsrd-robust [--data exact pose ...] \
        [--targets 6] [--configs old new +weights ...] [--threads 1]
    python bench/autolabel_robust.py --work /tmp/vsrd-robust --table
    python bench/autolabel_robust.py --work /tmp/vsrd-robust --data segmenter+pose@1 \
        --targets all --configs new ...   # whole plans, evaluated paired on every frame

Per data set (the default ``vsrd synth`` scene, 60 frames, 1408x376, seed 0, or another street
with ``--scene-seed N``; see ``DATA``):

1. generate the sequence unless it exists (``vsrd synth``'s own noise options, ``DATA``);
2. label ``--targets`` targets spread evenly over the sequence with each configuration
   (``CONFIGS``: ``old`` = ``fast``, ``new`` = ``robust``, ``+piece`` = ``fast`` with one robust
   piece on; each plans its own targets);
3. evaluate each on its own targets' group frames, and report the share of the sequence its
   whole plan labels (a grouping that loses groups loses that share) (ground truth by
   ``frame_ground_truth`` with the true poses, read only here): AP40 at 0.5 of static cars,
   BEV and 3D, Easy / Hard; median BEV IoU of the static and of the moving cars' labels
   (predictions paired with GT by :func:`vsrd.calibration.match_labels`); Spearman of confidence
   vs BEV IoU over all labels; groups skipped for lack of sources; per-box errors at the target
   frame (yaw, length, by depth and border cut) for the bias analysis.

``--targets all`` labels each configuration's whole plan and evaluates a run whose whole plan
is finished on every frame of the sequence (the same frames for every data set, so the data
sets compare paired; frames of skipped groups count with no labels); the table then adds the
gap to ``exact`` (same config, same frames) and, for ``name`` / ``name@1`` / ``name@2`` (the same
scene with noise seeds 0, 1, 2: ``SynthConfig.noise_seed``), the mean and min-max over seeds.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from typing import Callable
from pathlib import Path

import numpy as np
import torch

from vsrd.autolabel.config import (
    AutolabelConfig,
    FastConfig,
    InitialisationConfig,
    LossConfig,
    RobustConfig,
    fast_preset,
    robust_preset,
)
from vsrd.autolabel.run import (
    fuse_labels,
    label_path,
    label_target,
    plan_targets,
    as_labeled,
    select_targets,
    target_record_path,
    targets_of,
)
from vsrd.autolabel.targets import visible_ids_by_frame
from vsrd.calibration import calibration_summary, match_labels
from vsrd.data.export_gt import frame_ground_truth, read_true_poses
from vsrd.data.kitti360 import read_kitti360, read_kitti360_ground_truth
from vsrd.data.kitti360_layout import boxes_xml_path
from vsrd.data.kitti_labels import read_kitti_labels
from vsrd.data.synthetic import SynthConfig, generate_sequence
from vsrd.data.synthetic_config import SEGMENTER_MASK_NOISE
from vsrd.evaluation import evaluate_frames

POSE_NOISE = dict(pose_noise_translation=0.05, pose_noise_rotation=0.2)
"""5 cm / 0.2 degrees per frame (the issue's noise level)."""
MILD_MASKS = dict(mask_morphology_px=2, mask_blur_px=1.0)
"""+-2 px morphology, 1 px blur (the issue's mild mask noise)."""


SEGMENTER = SEGMENTER_MASK_NOISE
"""``vsrd synth --mask-noise segmenter``: a 28x28 mask head, 1.5 px smooth boundary jitter, masks
missed with probability exp(-area / 250 px), id switches and splits (1 % per car and frame),
0.3 false-positive blobs per frame, touching neighbours merged 30 % of the time."""
DRIFT = dict(pose_drift_translation=0.01, pose_drift_rotation=0.02)
"""A random walk of 1 cm and 0.02 degrees per frame and axis on top of the per-frame noise."""


NOISE_SEEDS = (1, 2, 3, 4)
"""The extra noise draws (``SynthConfig.noise_seed``) of ``pose@N`` and ``segmenter+pose@N``."""


DATA = {
    "exact": SynthConfig(progress=False),
    "pose": SynthConfig(progress=False, **POSE_NOISE),
    "mild-masks": SynthConfig(progress=False, **MILD_MASKS),
    "segmenter": SynthConfig(progress=False, **SEGMENTER),
    "segmenter+pose": SynthConfig(progress=False, **SEGMENTER, **POSE_NOISE),
    "segmenter+pose+drift": SynthConfig(progress=False, **SEGMENTER, **POSE_NOISE, **DRIFT),
    # The same scene with other noise draws (``noise_seed``; the plain names are noise seed 0):
    **{f"{name}@{seed}": SynthConfig(progress=False, noise_seed=seed, **noise)
       for name, noise in (("pose", POSE_NOISE), ("segmenter+pose", {**SEGMENTER, **POSE_NOISE}),
                           ("segmenter", SEGMENTER))
       for seed in NOISE_SEEDS},
    # The segmenter noise one component at a time (exact data + that component, its preset value):
    "seg-head": SynthConfig(progress=False, mask_head_resolution=SEGMENTER["mask_head_resolution"]),
    "seg-jitter": SynthConfig(progress=False, mask_jitter_px=SEGMENTER["mask_jitter_px"],
                              mask_jitter_scale_px=SEGMENTER["mask_jitter_scale_px"]),
    "seg-miss": SynthConfig(progress=False, mask_miss_area_px=SEGMENTER["mask_miss_area_px"]),
    "seg-ids": SynthConfig(progress=False, mask_id_switch_probability=SEGMENTER["mask_id_switch_probability"],
                           mask_split_probability=SEGMENTER["mask_split_probability"]),
    "seg-fp": SynthConfig(progress=False, mask_false_positives=SEGMENTER["mask_false_positives"]),
    "seg-merge": SynthConfig(progress=False, mask_merge_probability=SEGMENTER["mask_merge_probability"]),
}
"""The bench sequences: the default ``vsrd synth`` scene (60 frames, 1408x376, seed 0) with the
generator's own pose / mask noise options; ``seg-*`` = exact data plus one component of
``--mask-noise segmenter`` (``seg-ids`` = id switches and splits) for the component ablation."""


def fast_with(**pieces) -> Callable[[], AutolabelConfig]:
    """The ``fast`` preset with some :class:`RobustConfig` fields set (one piece of the ablation)."""
    return lambda: dataclasses.replace(fast_preset(), robust=RobustConfig(**pieces))


def static_robust_with(**pieces) -> AutolabelConfig:
    """The ``robust`` preset, motion model off, with some more :class:`RobustConfig` fields set;
    cut edges (``cut_edge_px``, in ``robust`` since the 2026-12-18 evening round) off unless
    set, and the target-frame track fill (``track_fill_window``, in ``robust`` since the
    2026-12-18 night round) likewise, and the near cars' yaw hypotheses (``near_yaw_hypotheses``,
    in ``robust`` since the second night round) too, and the mask pieces, merge bounds and
    any-frame fill (``mask_piece_fraction``, ``merge_overlap``, ``track_fill_any_frame``, in
    ``robust`` since the 2026-12-21 round) and the confidence's mean over views
    (``confidence_view_reduction``, ``robust``: median since the same round) and the track
    fusion and the short groups labeled (``track_fusion``, ``min_sources``, in ``robust`` since
    the second 2026-12-22 round), so the configurations of the earlier rows keep their meaning."""
    pieces = {"cut_edge_px": 0, "track_fill_window": 0, "near_yaw_hypotheses": 0,
              "mask_piece_fraction": 0.0, "merge_overlap": 0.0, "track_fill_any_frame": False,
              "confidence_view_reduction": "mean", "track_fusion": "none", "min_sources": 0,
              **pieces}
    config = robust_preset().with_motion(False)
    return dataclasses.replace(config, robust=dataclasses.replace(config.robust, **pieces))


FILL_YAW = dict(relink_max_gap=3, split_max_gap=2, cut_edge_px=3, track_fill_window=4,
                track_fill_min_views=4, near_yaw_hypotheses=4, near_yaw_depth=10.0,
                near_yaw_margin=0.1)
"""The :class:`RobustConfig` pieces of ``new-static+ids+cut+fill+yaw`` (= ``robust``, motion off)."""


def with_losses(config: AutolabelConfig, **fields) -> AutolabelConfig:
    """``config`` with some :class:`LossConfig` fields replaced."""
    return dataclasses.replace(config, losses=dataclasses.replace(config.losses, **fields))


TODAY = dict(FILL_YAW, mask_piece_fraction=0.2, merge_overlap=0.5, track_fill_any_frame=True,
             confidence_view_reduction="median")
"""The :class:`RobustConfig` pieces of ``...+pieces+merge+any+median`` (= ``robust``, motion off,
as of the 2026-12-21 round)."""


def fill_yaw_with(**parts) -> AutolabelConfig:
    """``new-static+ids+cut+fill+yaw`` with some :class:`AutolabelConfig` fields replaced
    (``losses``, ``fast``, ...: the length-bias ablations of robust9's round)."""
    return dataclasses.replace(static_robust_with(**FILL_YAW), **parts)


CONFIGS = {
    "old": fast_with(),
    "new": robust_preset,
    # The lead's round of 2026-12-22 afternoon: the track fill from 3 views within 6 frames.
    "new+fill3w6": lambda: dataclasses.replace(robust_preset(), robust=dataclasses.replace(
        robust_preset().robust, track_fill_min_views=3, track_fill_window=6)),
    # The lead's round of 2026-12-22 (second street): robust with per-view pose corrections.
    "new+posecorr": lambda: dataclasses.replace(robust_preset(), robust=dataclasses.replace(
        robust_preset().robust, pose_correction=True)),
    # The lead's round of 2026-12-22 (14:30): poses smoothed along the drive (local quadratic over
    # 12 or 6 frames each side); 12 is in robust since, so "new-smooth" is robust as it was before.
    **{f"new+smooth{k}": (lambda k=k: dataclasses.replace(robust_preset(), robust=dataclasses.replace(
        robust_preset().robust, pose_smoothing_frames=k))) for k in (6, 12)},
    "new-smooth": lambda: dataclasses.replace(robust_preset(), robust=dataclasses.replace(
        robust_preset().robust, pose_smoothing_frames=0)),
    # The lead's round of 2026-12-22 (17:10): parked cars also labeled where their masks were
    # merged into a nearer car's (RobustConfig.track_fusion_merged_fill, fusion only).
    **{f"new+merged{k}": (lambda k=k: dataclasses.replace(robust_preset(), robust=dataclasses.replace(
        robust_preset().robust, track_fusion_merged_fill=k / 10))) for k in (3, 5, 7)},
    # ... and merged neighbours split before planning (RobustConfig.merge_max_gap; off in robust).
    **{f"new+mergerep{k}": (lambda k=k: dataclasses.replace(robust_preset(), robust=dataclasses.replace(
        robust_preset().robust, merge_max_gap=k))) for k in (2, 4)},
    # The lead's round of 2026-12-22 (late morning): robust keeping mask pieces down to 2 % of the
    # largest, any shape; then pieces of 2-20 % only where upright (RobustConfig.mask_upright_piece_* defaults).
    "new+pieces0.02": lambda: dataclasses.replace(robust_preset(), robust=dataclasses.replace(
        robust_preset().robust, mask_piece_fraction=0.02, mask_upright_piece_fraction=0.0)),
    "new+upright": lambda: dataclasses.replace(robust_preset(), robust=dataclasses.replace(
        robust_preset().robust, mask_piece_fraction=0.2, mask_upright_piece_fraction=0.02)),
    # robust as of 7ce97ee (pieces of 20 % of the largest, any shape), the baseline of the above.
    "new-pieces0.2": lambda: dataclasses.replace(robust_preset(), robust=dataclasses.replace(
        robust_preset().robust, mask_piece_fraction=0.2, mask_upright_piece_fraction=0.0)),
    "new-nofill": lambda: dataclasses.replace(robust_preset(), robust=dataclasses.replace(
        robust_preset().robust, track_fill_window=0, near_yaw_hypotheses=0)),
    "new+pieces": lambda: dataclasses.replace(robust_preset(), robust=dataclasses.replace(
        robust_preset().robust, mask_piece_fraction=0.2)),
    "new-noyaw": lambda: dataclasses.replace(robust_preset(), robust=dataclasses.replace(
        robust_preset().robust, near_yaw_hypotheses=0)),
    "+weights": fast_with(view_weighting="cauchy", silhouette_view_weights=True),
    "+unknown": fast_with(missing_mask_unknown=True),
    "+clearance": fast_with(ground_clearance=0.25, fill_under_body=True),
    "+groups": fast_with(min_track_frames=3, max_mask_gap=2),
    "+confidence": fast_with(confidence="view-consistency"),
    "old-static": lambda: fast_with()().with_motion(False),
    "new-static": lambda: static_robust_with(relink_max_gap=0, split_max_gap=0),
    "new-static+relink": lambda: static_robust_with(relink_max_gap=3, split_max_gap=0),
    "new-static+merge": lambda: static_robust_with(relink_max_gap=0, split_max_gap=0, merge_max_gap=2),
    "new-static+repair": lambda: static_robust_with(relink_max_gap=3, merge_max_gap=2, split_max_gap=2),
    "new-static+ids": lambda: static_robust_with(relink_max_gap=3, split_max_gap=2),
    "new-static+ids+cut": lambda: static_robust_with(relink_max_gap=3, split_max_gap=2, cut_edge_px=3),
    "new-static+ids+cut+outliers": lambda: static_robust_with(
        relink_max_gap=3, split_max_gap=2, cut_edge_px=3, track_outlier_growth=0.25),
    "new-static+ids+cut+outliers0.5": lambda: static_robust_with(
        relink_max_gap=3, split_max_gap=2, cut_edge_px=3, track_outlier_growth=0.5),
    "new-static+ids+cut+spikes": lambda: static_robust_with(
        relink_max_gap=3, split_max_gap=2, cut_edge_px=3, track_outlier_growth=0.15,
        track_outlier_spike=0.1),
    "new-static+ids+cut+fill": lambda: static_robust_with(
        relink_max_gap=3, split_max_gap=2, cut_edge_px=3, track_fill_window=4,
        track_fill_min_views=4),
    "new-static+ids+cut+fill+yaw+reject": lambda: static_robust_with(
        relink_max_gap=3, split_max_gap=2, cut_edge_px=3, track_fill_window=4,
        track_fill_min_views=4, near_yaw_hypotheses=4, near_yaw_depth=10.0, near_yaw_margin=0.1,
        view_reject_factor=1.5),
    "new-static+ids+cut+fill8": lambda: static_robust_with(
        relink_max_gap=3, split_max_gap=2, cut_edge_px=3, track_fill_window=8,
        track_fill_min_views=4),
    "new-static+ids+cut+pose": lambda: static_robust_with(
        relink_max_gap=3, split_max_gap=2, cut_edge_px=3, pose_correction=True),
    "new-static+ids+cut+pose0.1": lambda: static_robust_with(
        relink_max_gap=3, split_max_gap=2, cut_edge_px=3, pose_correction=True,
        pose_correction_weight=0.1),
    "new-static+ids+cut+pose0.01": lambda: static_robust_with(
        relink_max_gap=3, split_max_gap=2, cut_edge_px=3, pose_correction=True,
        pose_correction_weight=0.01, pose_correction_lr=0.1),
    "new-static+ids+cut+pose0.1-inloop": lambda: static_robust_with(
        relink_max_gap=3, split_max_gap=2, cut_edge_px=3, pose_correction=True,
        pose_correction_weight=0.1, pose_correction_group=False),
    "new-static+ids+cut+poserot": lambda: static_robust_with(
        relink_max_gap=3, split_max_gap=2, cut_edge_px=3, pose_correction=True,
        pose_correction_weight=0.1, pose_correction_sigma_translation=1e-4),
    "new-static+ids+cut+fill+few": lambda: static_robust_with(
        relink_max_gap=3, split_max_gap=2, cut_edge_px=3, track_fill_window=4,
        track_fill_min_views=4, few_view_min_sources=8, few_view_max_extra=4),
    "new-static+ids+cut+fill+yaw": lambda: static_robust_with(**FILL_YAW),
    # Robust9's length-bias ablations (+fill+yaw with one piece changed):
    "new-static+ids+cut+fill+yaw+nosil": lambda: fill_yaw_with(
        losses=LossConfig(use_residual=False, use_silhouette=False)),
    "new-static+ids+cut+fill+yaw+sil0.3": lambda: fill_yaw_with(
        losses=LossConfig(use_residual=False, silhouette_weight=0.3)),
    "new-static+ids+cut+fill+yaw+nofillbody": lambda: static_robust_with(
        **FILL_YAW, fill_under_body=False),
    "new-static+ids+cut+fill+yaw+clear0": lambda: static_robust_with(
        **FILL_YAW, ground_clearance=0.0),
    "new-static+ids+cut+fill+yaw+start4.6": lambda: fill_yaw_with(
        fast=FastConfig(initialisation=InitialisationConfig(car_size=(4.6, 1.6, 1.8)))),
    "new-static+ids+cut+fill+yaw+steps500": lambda: fill_yaw_with(fast=FastConfig(min_steps=500)),
    "new-static+ids+cut+fill+yaw+start4.6+steps500": lambda: fill_yaw_with(fast=FastConfig(
        min_steps=500, initialisation=InitialisationConfig(car_size=(4.6, 1.6, 1.8)))),
    "new-static+ids+cut+fill+yaw+nosearch": lambda: fill_yaw_with(
        fast=FastConfig(initialisation=InitialisationConfig(search_steps=0))),
    "new-static+ids+cut+fill+yaw+search300": lambda: fill_yaw_with(
        fast=FastConfig(initialisation=InitialisationConfig(search_steps=300))),
    "new-static+ids+cut+fill+yaw+prior": lambda: fill_yaw_with(
        losses=LossConfig(use_residual=False, size_prior_weight=1.0)),
    "new-static+ids+cut+fill+yaw+search300+wsearch": lambda: dataclasses.replace(
        static_robust_with(**FILL_YAW, weighted_start_search=True),
        fast=FastConfig(initialisation=InitialisationConfig(search_steps=300))),
    "new-static+ids+cut+fill+yaw+prior+search300": lambda: fill_yaw_with(
        losses=LossConfig(use_residual=False, size_prior_weight=1.0),
        fast=FastConfig(initialisation=InitialisationConfig(search_steps=300))),
    "new-static+ids+cut+fill+yaw+merge": lambda: static_robust_with(**FILL_YAW, merge_overlap=0.5),
    "new-static+ids+cut+fill+yaw+merge+any": lambda: static_robust_with(
        **FILL_YAW, merge_overlap=0.5, track_fill_any_frame=True),
    "new-static+ids+cut+fill+yaw+pieces": lambda: static_robust_with(**FILL_YAW, mask_piece_fraction=0.2),
    "new-static+ids+cut+fill+yaw+pieces0.1": lambda: static_robust_with(
        **FILL_YAW, mask_piece_fraction=0.1),
    "new-static+ids+cut+fill+yaw+pieces+merge+any": lambda: static_robust_with(
        **FILL_YAW, mask_piece_fraction=0.2, merge_overlap=0.5, track_fill_any_frame=True),
    "new-static+ids+cut+fill+yaw+pieces+merge+any+startcut": lambda: static_robust_with(
        **FILL_YAW, mask_piece_fraction=0.2, merge_overlap=0.5, track_fill_any_frame=True,
        start_cut_bounds=True),
    # Confidence variants on today's robust (static world; the boxes are the same, only the scores differ):
    "new-static+ids+cut+fill+yaw+pieces+merge+any+median": lambda: static_robust_with(**TODAY),
    # robust11: no re-matching in the target view (box n stays on the column it was started from)
    "new-static+ids+cut+fill+yaw+pieces+merge+any+median+hold": lambda: static_robust_with(
        **TODAY, hold_start_matching=True),
    # ... and near cars whose own-yaw refit turned by more than 22.5 degrees take it (target 5)
    "new-static+ids+cut+fill+yaw+pieces+merge+any+median+hold+turn": lambda: static_robust_with(
        **TODAY, hold_start_matching=True, near_yaw_refit_turn=22.5),
    # The lead's round of 2026-12-22 on today's robust (static world): a mask box's top and
    # bottom at the image's side border as bounds (+ a weak size prior). Measured and removed:
    # +vis (visible_projection), +strip (cut_edge_anywhere), +occl (nearer_occluder_unknown).
    "new-static+ids+cut+fill+yaw+pieces+merge+any+median+border": lambda: static_robust_with(
        **TODAY, border_cut_bounds=True),
    "new-static+ids+cut+fill+yaw+pieces+merge+any+median+border+prior0.1": lambda: with_losses(
        static_robust_with(**TODAY, border_cut_bounds=True), size_prior_weight=0.1),
    # The lead's second round of 2026-12-22: each parked car's boxes fused over its targets
    # (track_fusion: the medoid box in every frame; confidence its own, or times its agreement).
    "new-static+ids+cut+fill+yaw+pieces+merge+any+median+fuse": lambda: static_robust_with(
        **TODAY, track_fusion="medoid"),
    "new-static+ids+cut+fill+yaw+pieces+merge+any+median+fuse+minsrc8": lambda: static_robust_with(
        **TODAY, track_fusion="medoid", min_sources=8),
    "new-static+ids+cut+fill+yaw+pieces+merge+any+median+fuse+agree": lambda: static_robust_with(
        **TODAY, track_fusion="medoid", track_fusion_confidence="agreement"),
    # The lead's round of 2026-12-22 afternoon: the fused box chosen by its agreement times its
    # fit to the car's masks over the whole track (track_fusion="medoid-masks", now in robust).
    "new-static+ids+cut+fill+yaw+pieces+merge+any+median+fuse+minsrc8+masks": lambda: static_robust_with(
        **TODAY, track_fusion="medoid-masks", min_sources=8),
    # Measured and removed: +fuse+colcut (cut_order="column-bottom": the nearer car of a cut
    # edge judged by the lower mask bottom where the two masks meet, not by the box bottoms).
    "new-static+ids+cut+fill+yaw+pieces+merge+any+median+border+prior0.1+fuse": lambda: with_losses(
        static_robust_with(**TODAY, border_cut_bounds=True, track_fusion="medoid"),
        size_prior_weight=0.1),
    "new-static+ids+cut+fill+yaw+pieces+merge+any+cut0.5": lambda: static_robust_with(
        **FILL_YAW, mask_piece_fraction=0.2, merge_overlap=0.5, track_fill_any_frame=True,
        confidence_cut_power=0.5),
    "new-static+ids+cut+fill+yaw+pieces+merge+any+seen0.5": lambda: static_robust_with(
        **FILL_YAW, mask_piece_fraction=0.2, merge_overlap=0.5, track_fill_any_frame=True,
        confidence_visible_power=0.5),
    "new-static+ids+cut+fill+yaw+pieces+merge+any+pose": lambda: static_robust_with(
        **FILL_YAW, mask_piece_fraction=0.2, merge_overlap=0.5, track_fill_any_frame=True,
        pose_correction=True),
    "new-static+ids+edges": lambda: static_robust_with(relink_max_gap=3, split_max_gap=2,
                                                       edge_weights=True),
    "old-static+ids": lambda: dataclasses.replace(fast_with(relink_max_gap=3, split_max_gap=2)(),
                                                  motion=None),
    "old-static+repair": lambda: dataclasses.replace(fast_with(
        relink_max_gap=3, merge_max_gap=2, split_max_gap=2)(), motion=None),
}
"""old = the ``fast`` preset with every robust piece off (``fast`` before this bench's decision);
new = the ``robust`` preset (``fast`` + every robust piece);
``+piece`` = ``fast`` with one piece of ``robust`` on (the per-piece ablation);
``*-static``: the same with the motion model off (a static world: 4x cheaper here, for the
component ablation of the static cars' AP); ``new-static`` = the ``robust`` preset of the
2026-12-15 round (no track repair), ``new-static+ids`` = today's ``robust`` preset (id switches
relinked, split pieces joined), ``+relink`` / ``+merge`` / ``+repair`` (all three) the
:mod:`vsrd.autolabel.tracks` pieces measured one by one; ``+cut`` = mask box edges cut by a
nearer car as bounds (``cut_edge_px=3``: today's ``robust`` preset, motion off), ``+edges`` =
per-edge view weights (2026-12-18 evening round); ``+outliers`` / ``+outliers0.5`` /
``+spikes`` = ``+cut`` with track-outlier source views unknown (``track_outlier_growth`` 0.25 /
0.5 / 0.15 with ``track_outlier_spike`` 0.1; late-evening round, not kept); ``+fill`` /
``+fill8`` = ``+cut`` with the target-frame track fill (``track_fill_window`` 4 / 8 frames,
``track_fill_min_views`` 4; ``+fill`` = today's ``robust`` preset, motion off); ``+fill+few`` =
``+fill`` with extra source views for cars seen in fewer than 8 sources
(``few_view_min_sources`` 8, ``few_view_max_extra`` 4; 2026-12-18 night round 2, not kept);
``+fill+yaw`` = ``+fill`` with yaw hypotheses for near cars (``near_yaw_hypotheses`` 4,
``near_yaw_depth`` 10 m, ``near_yaw_margin`` 0.1; same round, then put in ``robust``);
``+fill+yaw+pieces`` = ``+fill+yaw`` with the pieces of a mask split by a thin occluder kept
(``mask_piece_fraction`` 0.2; ``+pieces0.1``: 0.1; ``new+pieces``: ``robust`` with 0.2, motion
on; 2026-12-21 round, helper robust8);
``new-noyaw`` = ``robust`` without those yaw hypotheses (motion on); ``new-nofill`` =
``robust`` without the track fill (motion on; nor the near yaw hypotheses: the night round's
``robust`` before the fill); ``+pose`` /
``+pose0.1`` / ``+pose0.01`` = ``+cut`` with per-view pose corrections (``pose_correction``,
penalty weight 1 / 0.1 / 0.01 (that one with learning rate 0.1), sigmas 5 cm / 0.2 degrees),
``+poserot`` = rotations only (weight 0.1, translation sigma 0.1 mm: held), ``+pose0.1-inloop``
= ``+pose0.1`` with the group's labels and the confidence on the uncorrected poses
(``pose_correction_group=False``); helper pose5's round. ``+fill+yaw+...`` (robust9's round,
the length bias; none kept): ``+nosil`` / ``+sil0.3`` / ``+nofillbody`` / ``+clear0`` /
``+steps500`` / ``+nosearch`` the ablations (silhouette off / weight 0.3, under-body fill off,
ground clearance 0, no early stop, no start search), ``+start4.6`` the start's car length
4.6 m (``InitialisationConfig.car_size``), ``+search300`` 300 start search steps, ``+prior``
the size prior (``LossConfig.size_prior_weight`` 1), ``+wsearch`` the view-weighted start
search (``RobustConfig.weighted_start_search``)."""


def frame_truth(exact_sequence, ground_truth, true_poses, frames):
    """GT labels and moving flags of ``frames``: every car with a mask in the *exact* instance
    maps (the noise-free twin of the same scene; a noisy map's missed, switched or merged ids
    would drop cars from the ground truth and flatter the labels), by the true poses."""
    truth, moving = [], []
    for frame in frames:
        labels, flags, _ = frame_ground_truth(exact_sequence, ground_truth, frame, true_poses.get(frame))
        truth.append(labels)
        moving.append(flags)
    return truth, moving


def evaluate(truth, moving, out: Path, sequence_name: str, frames: list[int]) -> dict:
    """AP40 at 0.5 (static cars; BEV and 3D, Easy and Hard) and the calibration summary."""
    predictions = []
    for frame in frames:
        path = label_path(out, sequence_name, frame)
        predictions.append(read_kitti_labels(path) if path.is_file() else [])
    ap = evaluate_frames(truth, predictions, gt_moving=moving, objects="static").ap["AP40"]
    matched = match_labels(truth, predictions, moving)
    summary = calibration_summary(matched)
    summary.pop("table")
    return {
        "static_ap": {metric: (ap[metric]["0.5"]["easy"], ap[metric]["0.5"]["hard"])
                      for metric in ("bev", "3d")},
        **summary,
        "easy_breakdown": easy_breakdown(truth, moving, predictions, matched),
    }


EASY_MIN_HEIGHT = 40.0
"""KITTI Easy: 2D box (here the exact mask's) more than 40 px high (the GT has occlusion 0)."""


def easy_breakdown(truth, moving, predictions, matched) -> dict:
    """Where static Easy AP_BEV@0.5 goes, per static Easy GT car of the evaluated frames: ``hit``
    (paired, BEV IoU >= 0.5), ``poor`` (paired, IoU < 0.5), ``unlabeled`` (no prediction paired);
    for the poor ones the median absolute depth / lateral / yaw (deg, folded to [0, 90]) /
    length error, and the share with a depth error over 1 m or a yaw error over 30 degrees;
    ``extra``: predictions paired with no GT car at all (fitted to a false blob, a split half).
    Pairs from :func:`vsrd.calibration.match_labels` (Hungarian on BEV IoU, each frame)."""
    pair = {(m.frame, m.truth): (m.prediction, m.bev_iou) for m in matched if m.truth >= 0}
    counts = {"easy_gt": 0, "hit": 0, "poor": 0, "unlabeled": 0,
              "extra": sum(m.truth < 0 for m in matched)}
    errors = []
    for frame, (gt, flags) in enumerate(zip(truth, moving)):
        for index, (label, is_moving) in enumerate(zip(gt, flags)):
            if is_moving or label.box2d[3] - label.box2d[1] <= EASY_MIN_HEIGHT:
                continue
            counts["easy_gt"] += 1
            if (frame, index) not in pair:
                counts["unlabeled"] += 1
                continue
            prediction, iou = pair[(frame, index)]
            if iou >= 0.5:
                counts["hit"] += 1
                continue
            counts["poor"] += 1
            p, t = predictions[frame][prediction], label
            turn = abs((p.rotation_y - t.rotation_y + np.pi / 2) % np.pi - np.pi / 2)
            errors.append((abs(p.centre[2] - t.centre[2]), abs(p.centre[0] - t.centre[0]),
                           float(np.degrees(turn)), p.size_lhw[0] - t.size_lhw[0], iou))
    if errors:
        e = np.array(errors)
        counts["poor_median"] = {"depth": float(np.median(e[:, 0])), "lateral": float(np.median(e[:, 1])),
                                 "yaw_deg": float(np.median(e[:, 2])), "length": float(np.median(e[:, 3])),
                                 "iou": float(np.median(e[:, 4]))}
        counts["poor_depth_over_1m"] = float(np.mean(e[:, 0] > 1.0))
        counts["poor_yaw_over_30"] = float(np.mean(e[:, 2] > 30.0))
    return counts


def box_errors(records: list[dict], ground_truth, true_poses, image_width: int) -> list[dict]:
    """Per labeled box at its target frame: errors against the GT box of the same instance
    (camera frame of the image; yaw error folded to [0, 90] degrees since a box is symmetric
    under a half turn), depth, and whether the projected GT box is cut by the image border."""
    rows = []
    for record in records:
        frame = record["target_frame"]
        truth = {box.instance_id: box for box in ground_truth.in_camera(frame, true_poses[frame])}
        for box in record["boxes"]:
            gt = truth.get(box["instance_id"])
            if gt is None:
                continue
            turn = abs((box["yaw_camera"] - gt.yaw + np.pi / 2) % np.pi - np.pi / 2)
            rows.append({
                "frame": frame, "instance_id": box["instance_id"], "moving": bool(gt.moving),
                "depth": float(gt.centre[2]),
                "yaw_error_deg": float(np.degrees(turn)),
                "length_error": float(box["size_lhw"][0] - gt.size_lhw[0]),
                "height_error": float(box["size_lhw"][1] - gt.size_lhw[1]),
                "width_error": float(box["size_lhw"][2] - gt.size_lhw[2]),
                "depth_error": float(box["centre_camera"][2] - gt.centre[2]),
                "lateral_error": float(box["centre_camera"][0] - gt.centre[0]),
                "confidence": box["confidence"],
            })
    return rows


def bias_summary(rows: list[dict]) -> dict:
    """Static boxes: median length error per depth band and the share of near (< 10 m) boxes
    with a yaw error above 30 degrees."""
    static = [r for r in rows if not r["moving"]]
    near = [r for r in static if r["depth"] < 10]
    bands = {"<10": (0, 10), "10-20": (10, 20), "20-40": (20, 40), ">=40": (40, 1e9)}
    by_band = {}
    for name, (lo, hi) in bands.items():
        inside = [r["length_error"] for r in static if lo <= r["depth"] < hi]
        by_band[name] = (float(np.median(inside)), len(inside)) if inside else (None, 0)
    return {
        "static_boxes": len(static),
        "near_yaw_over_30": (sum(r["yaw_error_deg"] > 30 for r in near) / len(near)) if near else None,
        "near_boxes": len(near),
        "yaw_over_30": (sum(r["yaw_error_deg"] > 30 for r in static) / len(static)) if static else None,
        "median_length_error": float(np.median([r["length_error"] for r in static])) if static else None,
        "median_width_error": float(np.median([r["width_error"] for r in static])) if static else None,
        "median_height_error": float(np.median([r["height_error"] for r in static])) if static else None,
        "median_length_error_by_depth": by_band,
    }


def run_config(
    sequence, config: AutolabelConfig, count: int, out: Path, label: bool = True, ids=None,
    shard: tuple[int, int] = (0, 1),
) -> tuple[list, list, float]:
    """Label ``count`` targets (spread evenly over ``shard`` of the plan) with ``config``;
    returns (the records of every target finished in ``out``, from this run or an earlier one
    with another shard; skipped groups; seconds). With ``label`` False, nothing is labeled and
    the plan comes from the visible ids computed once (``ids``)."""
    if label:
        targets, skipped = plan_targets(sequence, config, shard=shard, max_targets=count, spread=True)
    else:
        read = as_labeled(sequence, config)
        if read is not sequence:  # the ids its plan reads (repaired tracks)
            ids = visible_ids_by_frame(read, config.targets)
        planned, skipped = targets_of(ids, config, sequence.name)
        targets = select_targets(planned, shard, count, spread=True)
    started = time.perf_counter()
    for target in targets:
        path = target_record_path(out, sequence.name, target.target_frame)
        if not path.is_file() and label:
            label_target(sequence, target, out, config)
    if config.robust.track_fusion != "none":  # as ``vsrd autolabel`` does once the plan is labeled
        fuse_labels(sequence, out, config)
    seconds = time.perf_counter() - started
    folder = target_record_path(out, sequence.name, 0).parent
    records = [json.loads(path.read_text()) for path in sorted(folder.glob("*.json"))]
    return records, skipped, seconds


ALL_FRAMES = "[all frames]"
"""``--table``: the suffix of a row evaluated on every frame of the sequence (``--targets all``)."""


def target_count(text: str) -> int | None:
    """``--targets``: a count, or ``all`` (None: the whole plan)."""
    return None if text == "all" else int(text)


def evaluation_frames(sequence, config: AutolabelConfig, records: list[dict],
                      whole_plan: bool) -> tuple[list[int], str]:
    """The frames a run is evaluated on and their name: with ``whole_plan`` (``--targets all``)
    and every target of the config's whole plan finished, every frame of the sequence
    (``sequence``: frames a skipped group leaves unlabeled count with no labels); else the group
    frames of its finished targets (``own targets``, the rows of the earlier rounds)."""
    if whole_plan:
        plan = {t.target_frame for t in plan_targets(sequence, config)[0]}
        if plan <= {r["target_frame"] for r in records}:
            return list(sequence.frame_indices), "sequence"
    return sorted({f for r in records for f in r["group_frames"]}), "own targets"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--work", type=Path, default=Path("/tmp/vsrd-robust"))
    parser.add_argument("--data", nargs="+", default=list(DATA), choices=list(DATA))
    parser.add_argument("--configs", nargs="+", default=["old", "new"], choices=list(CONFIGS))
    parser.add_argument("--targets", type=target_count, default=6,
                        help="targets per data set and config, or 'all': each plan's every target, "
                             "and a run whose whole plan is labeled is evaluated on every frame of "
                             "the sequence (the same frames for every data set: paired)")
    parser.add_argument("--shard", type=int, nargs=2, default=[0, 1], metavar=("I", "N"),
                        help="pick the targets from shard I of N of each plan (every N-th target "
                             "from the I-th): a second run with another shard adds targets, and "
                             "every finished target in the output folder is evaluated")
    parser.add_argument("--threads", type=int, default=1, help="torch intra-op threads")
    parser.add_argument("--report", type=Path, default=None, help="default: WORK/report-<data>.json")
    parser.add_argument("--finished-only", action="store_true",
                        help="evaluate the targets already labeled; label nothing")
    parser.add_argument("--scene-seed", type=int, default=0,
                        help="another street: every data set's SynthConfig.seed (noise seeds as "
                             "they are); use a work folder of its own")
    parser.add_argument("--prepare", action="store_true",
                        help="only generate the data sets (one process, before the labeling runs)")
    parser.add_argument("--table", action="store_true",
                        help="only print one table of every WORK/report-*.json (runs split over "
                             "processes, one per data set)")
    args = parser.parse_args()
    if args.table:
        merged = {"data": {}}
        for path in sorted(args.work.glob("report-*.json"), key=lambda p: p.stat().st_mtime):
            part = json.loads(path.read_text())
            merged.update({k: part[k] for k in ("date", "machine", "targets")})
            for data, entry in part["data"].items():  # a later report wins
                for name, row in entry.items():  # whole-plan rows beside the own-targets ones
                    key = f"{name} {ALL_FRAMES}" if row.get("evaluated_on") == "sequence" else name
                    merged["data"].setdefault(data, {})[key] = row
        merged["data"] = {name: merged["data"][name] for name in DATA if name in merged["data"]}
        print_table(merged)
        return
    torch.set_num_threads(args.threads)
    report = {"date": time.strftime("%a %b %d %H:%M:%S UTC %Y", time.gmtime()),
              "machine": "2-core CPU sandbox, no GPU, shared",
              "targets": "all" if args.targets is None else args.targets,
              "scene_seed": args.scene_seed, "data": {}}
    data_sets = args.data if args.prepare or "exact" in args.data else ["exact", *args.data]
    exact_sequence = None
    for data in data_sets:
        synth = dataclasses.replace(DATA[data], seed=args.scene_seed)  # DATA: street 0
        root = args.work / "data" / data
        ready = root / "bench-ready"  # written last: a killed generation is redone
        if not ready.is_file():
            generate_sequence(root, dataclasses.replace(synth, workers=1))
            ready.write_text("ok\n")
        if args.prepare:
            continue
        sequence = read_kitti360(root, synth.sequence_name)
        if data == "exact":
            exact_sequence = sequence  # the ground truth's masks for every data set (same scene)
        if data not in args.data:
            continue
        same_scene = boxes_xml_path(root, synth.sequence_name).read_bytes() == boxes_xml_path(
            args.work / "data" / "exact", synth.sequence_name).read_bytes()
        assert same_scene, f"{data}: not the exact data set's scene; its ground truth needs its masks"
        ground_truth = read_kitti360_ground_truth(root, synth.sequence_name)  # evaluation only
        true_poses = read_true_poses(root, synth.sequence_name)  # evaluation only
        runs = {}
        ids = visible_ids_by_frame(sequence, fast_preset().targets) if args.finished_only else None
        for name in args.configs:
            out = args.work / f"{data}-{name}"
            runs[name] = (out, *run_config(sequence, CONFIGS[name](), args.targets, out,
                                           label=not args.finished_only, ids=ids,
                                           shard=tuple(args.shard)))
        all_ids = visible_ids_by_frame(sequence, fast_preset().targets)
        entry = {}
        for name, (out, records, skipped, seconds) in runs.items():
            # Each configuration on the frames its own targets label (plans differ once the
            # grouping differs); "labeled share" says how much of the sequence its full plan covers.
            config = CONFIGS[name]()
            frames, evaluated_on = evaluation_frames(sequence, config, records, args.targets is None)
            if not frames:
                print(f"{data} {name}: no target finished yet", flush=True)
                continue
            read = as_labeled(sequence, config)  # the ids its plan reads
            ids_read = all_ids if read is sequence else visible_ids_by_frame(read, fast_preset().targets)
            planned, _ = targets_of(ids_read, config, sequence.name)
            truth, moving = frame_truth(exact_sequence, ground_truth, true_poses, frames)
            errors = box_errors(records, ground_truth, true_poses, sequence.image_size[0])
            entry[name] = {
                "targets": [r["target_frame"] for r in records],
                "boxes": sum(len(r["boxes"]) for r in records),
                "frames": len(frames),
                "evaluated_on": evaluated_on,
                "config": name,
                "labeled_share": len({f for t in planned for f in t.group_frames}) / len(all_ids),
                "skipped_groups": len(skipped),
                "dropped_ids": sorted({i for r in records for i in r.get("dropped_ids", [])}),
                "gap_filled_ids": sorted({i for r in records for i in r.get("gap_filled_ids", [])}),
                "track_filled": sum(len(r.get("track_filled_ids", [])) for r in records),
                "seconds": seconds,
                **evaluate(truth, moving, out, sequence.name, frames),
                "bias": bias_summary(errors),
            }
            (out / "box_errors.json").write_text(json.dumps(errors, indent=1))
        report["data"][data] = entry
        print(json.dumps({data: entry}, indent=1), flush=True)
    if args.prepare:
        return
    shard = "" if args.shard == [0, 1] else f"-shard{args.shard[0]}of{args.shard[1]}"
    shard += "-all" if args.targets is None else ""
    path = args.report or args.work / f"report-{'-'.join(args.data)}-{'-'.join(args.configs)}{shard}.json"
    path.write_text(json.dumps(report, indent=1))
    print_table(report)


def print_table(report: dict) -> None:
    cell = lambda pair: "/".join("-" if v is None else f"{v:.1f}" for v in pair)  # noqa: E731
    num = lambda v, f=".2f": "-" if v is None else format(v, f)  # noqa: E731
    print(f"\n{report['machine']}, {report['date']}, up to {report['targets']} targets per row\n")
    print("| data | config | targets (boxes) | frames | static BEV@0.5 E/H | static 3D@0.5 E/H | "
          "median BEV IoU static / moving | Spearman | skipped groups / dropped ids | labeled share | "
          "near (< 10 m) yaw > 30 deg | median length error |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    for data, entry in report["data"].items():
        for name, r in entry.items():
            bias = r["bias"]
            print(f"| {data} | {name} | {len(r['targets'])} ({r.get('boxes', '-')}) | {r['frames']} | "
                  f"{cell(r['static_ap']['bev'])} | {cell(r['static_ap']['3d'])} | "
                  f"{num(r['median_bev_iou_static'])} / {num(r['median_bev_iou_moving'])} | "
                  f"{num(r['spearman'])} | {r['skipped_groups']} / {len(r['dropped_ids'])} | "
                  f"{num(r.get('labeled_share'), '.0%')} | "
                  f"{num(bias['near_yaw_over_30'], '.0%')} of {bias['near_boxes']} | "
                  f"{num(bias['median_length_error'], '+.2f')} m |")
    print("\nStatic Easy GT cars of the evaluated frames (``easy_breakdown``): hit = paired with "
          "BEV IoU >= 0.5, poor = paired below 0.5 (median |depth| / |lateral| / yaw error / "
          "length error of those), unlabeled = no label paired; extra = labels paired with no car\n")
    print("| data | config | Easy GT | hit | poor | unlabeled | extra labels | poor: depth / lateral m, "
          "yaw deg, length m | poor with depth > 1 m / yaw > 30 deg |")
    print("|---|---|---|---|---|---|---|---|---|")
    for data, entry in report["data"].items():
        for name, r in entry.items():
            b = r.get("easy_breakdown")
            if b is None:
                continue
            m = b.get("poor_median")
            errors = (f"{m['depth']:.2f} / {m['lateral']:.2f}, {m['yaw_deg']:.0f}, {m['length']:+.2f}"
                      if m else "-")
            shares = (f"{b['poor_depth_over_1m']:.0%} / {b['poor_yaw_over_30']:.0%}" if m else "-")
            print(f"| {data} | {name} | {b['easy_gt']} | {b['hit']} | {b['poor']} | {b['unlabeled']} | "
                  f"{b['extra']} | {errors} | {shares} |")
    print_gaps(report)


def seed_groups(names: list[str]) -> dict[str, list[str]]:
    """Data sets by noise draw: ``segmenter+pose`` (noise seed 0), ``segmenter+pose@1``, ... under
    ``segmenter+pose``, in the order given."""
    groups: dict[str, list[str]] = {}
    for name in names:
        groups.setdefault(name.split("@")[0], []).append(name)
    return groups


def gap_rows(report: dict) -> tuple[list[tuple], list[tuple]]:
    """The paired comparison of the runs evaluated on every frame (``evaluated_on`` sequence):
    per (data set, config) static Easy AP_BEV@0.5 and its gap to ``exact`` with the same config
    (exact minus it, points; None without such an exact row), and per data set with several
    noise seeds and config: (base, config, seeds, mean, min, max of the AP, mean, min, max of
    the gap)."""
    rows, by_config = [], {}
    for data, entry in report["data"].items():
        for r in entry.values():
            if r.get("evaluated_on") == "sequence":
                by_config.setdefault(r["config"], {})[data] = r["static_ap"]["bev"][0]
    for config, aps in by_config.items():
        exact = aps.get("exact")
        for data, ap in aps.items():
            rows.append((data, config, ap, None if exact is None else exact - ap))
    spreads = []
    for config, aps in by_config.items():
        for base, members in seed_groups(list(aps)).items():
            if len(members) < 2:
                continue
            values = np.array([aps[m] for m in members])
            gaps = aps["exact"] - values if "exact" in aps else None
            spreads.append((base, config, len(members), values.mean(), values.min(), values.max(),
                            *((None,) * 3 if gaps is None else (gaps.mean(), gaps.min(), gaps.max()))))
    return rows, spreads


def print_gaps(report: dict) -> None:
    """The gap-to-exact table of :func:`gap_rows` (nothing without whole-plan runs)."""
    rows, spreads = gap_rows(report)
    if not rows:
        return
    num = lambda v: "-" if v is None else f"{v:.1f}"  # noqa: E731
    print("\nPaired (``--targets all``, every frame of the sequence): static Easy AP_BEV@0.5 and "
          "the gap to exact (same config, same frames; exact minus the row, points)\n")
    print("| data | config | static BEV@0.5 Easy | gap to exact |")
    print("|---|---|---|---|")
    for data, config, ap, gap in rows:
        print(f"| {data} | {config} | {num(ap)} | {num(gap)} |")
    if spreads:
        print("\nOver noise seeds (``name`` = noise seed 0, ``name@N`` = ``--noise-seed N``; same scene)\n")
        print("| data | config | seeds | Easy BEV@0.5 mean (min-max) | gap mean (min-max) |")
        print("|---|---|---|---|---|")
        for base, config, seeds, mean, low, high, gap, gap_low, gap_high in spreads:
            print(f"| {base} | {config} | {seeds} | {num(mean)} ({num(low)}-{num(high)}) | "
                  f"{num(gap)} ({num(gap_low)}-{num(gap_high)}) |")


if __name__ == "__main__":
    main()

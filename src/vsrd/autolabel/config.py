"""Configuration of multi-view 3D auto-labeling: frozen dataclasses and the named presets.

Every tunable constant of the labeling pipeline lives here; modules receive these objects (or
plain values taken from them) as explicit arguments. Four presets of the one loop
(:func:`vsrd.autolabel.loop.optimise_target`; its parts are picked by
:func:`vsrd.autolabel.components.components_for`):

``fast`` (the default)
    The paper's target rules, losses, box parameterisation, learning rates and annealing ends on
    a short, bounded optimisation (measured in ``bench/autolabel_speed.md``).

``paper``
    The released code's values (DESIGN.md, "Auto-labeling: the faithful preset"), unchanged.
``quick``
    A tiny configuration for tests and smoke runs: few steps, few samples, small networks.
``robust``
    ``fast`` with the pieces for segmenter masks and odometry poses on (``RobustConfig``,
    :mod:`vsrd.autolabel.robust`; measured in ``bench/autolabel_robust.md``).

Conventions translated from the released code (whose box length runs along local z): our box
local axes are (x, y, z) = (length, height, width) with heading +x (see :mod:`vsrd.conventions`),
so the released half-size ranges ``[0.75, 1] x [0.75, 1] x [1.5, 2.5]`` (width, height, length)
become ``((1.5, 2.5), (0.75, 1.0), (0.75, 1.0))`` here, the initial size 1.75 x 1.75 x 4.0
becomes (l, h, w) = (4.0, 1.75, 1.75), and the released initial yaw 0 (length along the optical
axis) becomes yaw = -pi/2 (heading along camera +z).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any, Literal

from vsrd.conventions import CAR

_CAMERA_HEIGHT = 1.55
"""Typical camera height above the road in metres (centre of the released y range)."""
_HALF_CAR_HEIGHT = 0.875
"""Half of the typical car height in metres."""


@dataclass(frozen=True)
class TargetConfig:
    """Which instances are labeled and which frames supervise them."""

    class_name: str = CAR
    """Instance class that is labeled."""
    min_mask_area: int = 128
    """Smallest refined mask area (pixels) of an instance that counts as visible in a frame."""
    min_box_side: float = 16.0
    """Smallest side (pixels) of the refined mask's tight 2D box for the instance to count."""
    source_min_mask_area: int = 1
    """Smallest refined mask area (pixels) for a target instance to count as visible in a
    *source* view (released code: 1 pixel). The 128 px / 16 px limits above choose targets and
    measure co-visibility only; 128 here restores the old rule (every view filtered alike)."""
    source_min_box_side: float = 1.0
    """Smallest tight-box side (pixels) of a target instance in a source view (released: 1)."""
    covisibility: float = 0.5
    """eta: a source frame must show at least this fraction of the target's instances."""
    num_sources: int = 16
    """Source frames per target (spread evenly over the co-visibility window); fewer = skip."""


@dataclass(frozen=True)
class RayConfig:
    """Mask-guided ray sampling (supplementary, "Ray sampling")."""

    soft_mask_temperature: float = 10.0
    """tau (pixels) of the soft mask ``sigmoid(-sdf_polygon / tau)`` used to draw rays."""
    rays_per_step: int = 1000
    """Rays drawn per optimisation step, over all views together."""
    silhouette_targets: Literal["soft", "hard"] = "soft"
    """Per-ray silhouette targets: the per-instance soft masks (DESIGN.md) or the binary masks."""


@dataclass(frozen=True)
class BoxConfig:
    """Box parameterisation in the target's gravity-aligned frame (metres, radians)."""

    location_range: tuple[tuple[float, float], tuple[float, float], tuple[float, float]] = (
        (-50.0, 50.0),
        (_CAMERA_HEIGHT - _HALF_CAR_HEIGHT - 5.0, _CAMERA_HEIGHT - _HALF_CAR_HEIGHT + 5.0),
        (0.0, 100.0),
    )
    """(lo, hi) of the box centre along aligned x, y (down), z (forward)."""
    half_size_range: tuple[tuple[float, float], tuple[float, float], tuple[float, float]] = (
        (1.5, 2.5),
        (0.75, 1.0),
        (0.75, 1.0),
    )
    """(lo, hi) of the half-size along local x (length/2), y (height/2), z (width/2)."""
    initial_location: tuple[float, float, float] = (0.0, _CAMERA_HEIGHT - _HALF_CAR_HEIGHT, 50.0)
    """Initial centre of every box (aligned frame)."""
    initial_size: tuple[float, float, float] = (4.0, 1.75, 1.75)
    """Initial (length, height, width) of every box."""
    initial_yaw: float = -math.pi / 2
    """Initial yaw of every box: heading along the optical axis (the released code's yaw 0)."""


@dataclass(frozen=True)
class ResidualConfig:
    """Residual distance field (hypernetwork-generated per-instance MLP)."""

    embedding_dim: int = 256
    """Size of each instance embedding."""
    hidden_dim: int = 256
    """Width of the hypernetwork's hidden layers."""
    hidden_layers: int = 4
    """Hidden layers of the hypernetwork."""
    field_hidden_dim: int = 16
    """Width of the generated per-instance MLP."""
    field_hidden_layers: int = 4
    """Hidden layers of the generated per-instance MLP."""
    octaves: int = 8
    """Octaves of the sinusoidal encoding of the box-local point."""
    distance_scale: float = 100.0
    """Box-local points are divided by this (metres) before encoding."""
    output_offset: float = 1.0
    """The residual is ``sigmoid(out - output_offset)`` metres."""
    distinct_embeddings: bool = False
    """False (released code): all instances start from one shared random embedding."""


@dataclass(frozen=True)
class RenderConfig:
    """NeuS-style volumetric silhouette rendering along each ray (metres)."""

    near: float = 0.0
    """Start of the sampled ray segment."""
    far: float = 100.0
    """End of the sampled ray segment."""
    coarse_samples: int = 100
    """Stratified coarse samples per ray (no gradient)."""
    fine_samples: int = 100
    """Fine samples per ray drawn by inverse CDF from the coarse weights."""
    std_start: float = 1.0
    """NeuS standard deviation (metres) at step 0; cosine-annealed to ``std_end``."""
    std_end: float = 0.1
    """NeuS standard deviation at the last step."""
    temperature_start: float = 1.0
    """Soft-union temperature (metres) at step 0; cosine-annealed to ``temperature_end``."""
    temperature_end: float = 0.1
    """Soft-union temperature at the last step."""
    cos_anneal: bool = True
    """NeuS cos-anneal ratio rises linearly 0 -> 1 over the steps (False: 1 throughout)."""
    soft_union: bool = True
    """Scene SDF = softmin-weighted sum of instance SDFs (released code); False: exact min."""
    perturb: bool = True
    """Jitter the stratified coarse samples."""
    residual_margin: float | None = None
    """Evaluate the residual field only where the cuboid SDF is below this (metres), 0 farther
    out (a speed approximation); None = everywhere (paper)."""
    residual_softmin_cutoff: float | None = None
    """k: evaluate an instance's residual at a sample only where its cuboid SDF is below the
    nearest cuboid's + 1 m + k x temperature, 0 farther out: there its soft-union weight is below
    e^-k of the nearest instance's (a speed approximation, about 4e-8 m of scene SDF at k = 20;
    ``SilhouetteScene.residual_reach``). None = everywhere (the released code); ``paper`` sets
    :data:`PAPER_RESIDUAL_CUTOFF`."""
    ray_chunk: int | None = None
    """Rays per chunk of the dense renderer (``paper``): the no-gradient coarse pass evaluates
    that many rays at a time, and each chunk's silhouette and eikonal terms are rendered and
    back-propagated on their own, the gradients accumulated (the loss, its gradient and the
    random samples are those of one pass over all rays, up to float round-off). Smaller tensors:
    less memory and a faster step on a CPU (bench/autolabel_speed.md). None = all rays at once.
    The in-box renderer (``fast``, a few hundred rays) ignores it."""
    chunk_threads: int | None = None
    """CPU threads rendering ``ray_chunk`` chunks side by side, one intra-op thread each
    (:mod:`vsrd.autolabel.chunk_threads`); None = the process's intra-op threads
    (``--threads``), 1 = one chunk after another. Speed only: the same floats as one thread
    rendering the chunks in turn (each chunk's gradients are added in chunk order). Ignored off
    the CPU and without chunks."""
    compiled_residual: bool = False
    """Evaluate the residual field with gradients through one compiled kernel of its value and
    point gradient (:mod:`vsrd.autolabel.residual_kernel`, ``torch.compile``) instead of
    autograd's double backward through the MLP: the same numbers to float round-off, faster
    (bench/autolabel_speed.md, "Compiled residual kernel"), a one-off compile of under a minute
    per process; falls back to autograd (with a warning) where compiling fails. False = autograd
    (the released code's way)."""


@dataclass(frozen=True)
class LossConfig:
    """Loss weights (paper: alpha, beta, lambda_proj, lambda_slh, lambda_reg)."""

    projection_weight: float = 1.0
    """lambda_proj: multi-view projection loss."""
    huber_weight: float = 1.0
    """alpha: smooth-L1 (pixels) part of the projection loss."""
    diou_weight: float = 0.1
    """beta: 1 - DIoU part of the projection loss."""
    silhouette_weight: float = 1.0
    """lambda_slh: multi-view silhouette BCE."""
    eikonal_weight: float = 0.01
    """lambda_reg: eikonal regularisation of the instance SDFs (after the warm-up)."""
    use_silhouette: bool = True
    """Ablation switch: render silhouettes and add the silhouette loss."""
    use_residual: bool = True
    """Ablation switch: add the residual distance field (after the warm-up)."""
    size_prior_weight: float = 0.0
    """Weight of the size prior (:func:`vsrd.autolabel.losses.size_prior_penalty`: per box
    ``sum_d ((log size_d - log size_prior_d) / size_prior_sigma_d)^2 / 2``, averaged over the
    boxes) in the loop's loss and, per box, in the projection-only start search (the fast mask
    start and the near cars' yaw hypotheses). 0 = off (every preset). A car's length is a slow
    direction of the projection fit (seen from behind it trades against the depth), so the
    boxes keep roughly their start's length; the prior pulls a box whose masks say little
    about its size towards ``size_prior``."""
    size_prior: tuple[float, float, float] = (4.6, 1.6, 1.84)
    """Prior (length, height, width), metres: the mean car of the synthetic generator's body
    types (:data:`vsrd.data.synthetic_cars.BODY_TYPES`; KITTI's cars average about
    3.9 x 1.5 x 1.6 m)."""
    size_prior_sigma: tuple[float, float, float] = (0.1, 0.1, 0.1)
    """Standard deviation of ``log size`` per axis (0.1: a box 10 % off the prior costs 0.5)."""


@dataclass(frozen=True)
class OptimConfig:
    """Adam with exponential learning-rate decay, warm-up and logging."""

    steps: int = 3000
    """Optimisation steps per target."""
    box_lr: float = 1e-2
    """Initial learning rate of the box parameters."""
    embedding_lr: float = 1e-3
    """Initial learning rate of the instance embeddings."""
    hypernetwork_lr: float = 1e-4
    """Initial learning rate of the hypernetwork."""
    final_lr_factor: float = 0.01
    """Each learning rate decays exponentially to this fraction of itself over ``steps``."""
    warmup_steps: int = 1000
    """Steps with boxes only; the residual field and eikonal loss start after them."""
    log_every: int = 50
    """Record the losses every this many steps (and at the last step)."""
    projection_near: float = 0.1
    """Near plane (metres) at which box edges are clipped before projecting."""
    seed: int = 0
    """Seed of the network initialisation and of the ray sampling."""


@dataclass(frozen=True)
class InitialisationConfig:
    """Priors and search of the fast preset's box initialisation from the masks (metres,
    radians, pixels; :mod:`vsrd.autolabel.initialisation`)."""

    camera_height: float = _CAMERA_HEIGHT
    """Height of the camera above the road along gravity (KITTI-360's rig: about 1.55 m)."""
    car_size: tuple[float, float, float] = (4.0, 1.6, 1.8)
    """Prior (length, height, width) of a car: every start box's size. The length of a car
    seen from behind is a slow direction of the projection fit (it trades against the depth),
    so the boxes keep much of this length: on the bench's synthetic cars (mean length 4.6 m)
    the labels' median length error is -0.3 m with 4.0 and 0.0 with 4.6
    (bench/autolabel_robust.md, robust9's round)."""
    initial_yaw: float = -math.pi / 2
    """Yaw of the single-view estimate: heading along the optical axis (cars along the road)."""
    border_px: float = 2.0
    """A mask box edge this close to the image border counts as cut by it."""
    min_ground_slope: float = 0.02
    """The bottom-edge ray must descend at least this much per unit length to meet the ground."""
    yaw_hypotheses: int = 1
    """Yaws tried per box, spread evenly over [0, pi) starting at ``initial_yaw`` (a box is
    symmetric under a half turn, so its projection is too). 1 = refine the initial yaw only:
    on the bench scene 4 hypotheses were worse (a car turned by 90 degrees with its length
    squeezed fits the 2D boxes as well; bench/autolabel_speed.md)."""
    search_steps: int = 60
    """Adam steps of the projection-only fit of each hypothesis (0 = single-view estimate)."""
    search_lr: float = 0.05
    """Learning rate of that fit (raw box parameters)."""


@dataclass(frozen=True)
class FastConfig:
    """The fast parts of the loop (:mod:`vsrd.autolabel.components`: ``mask_start``,
    ``in_boxes``, ``settled``, re-matching every ``rematch_every`` steps)."""

    initialisation: InitialisationConfig = field(default_factory=InitialisationConfig)
    """Box initialisation from the masks (priors, yaw search)."""
    margin_std_factor: float = 3.0
    """Boxes are grown by ``max(margin_min, margin_std_factor * std)`` metres before the ray-box
    slab test that bounds the samples; the residual (if on) is evaluated within that distance
    of the cuboids, or within ``RenderConfig.residual_margin`` where that is set."""
    margin_min: float = 0.5
    """Smallest growth of the boxes for the slab test (metres)."""
    reachable_only: bool = True
    """Soft-min each ray's points over the boxes it reaches only (cuboids without residual)."""
    rematch_every: int = 10
    """Recompute the Hungarian matching every this many steps."""
    min_steps: int = 100
    """Never stop before this many steps."""
    stop_window: int = 50
    """Steps over which the box motion is measured for the stopping test."""
    stop_translation: float = 0.02
    """A box counts as moving if its centre moved more than this (metres) over the window..."""
    stop_rotation: float = 0.01
    """...or its yaw turned more than this (radians)."""
    stop_moving_fraction: float = 0.2
    """Stop once at most this fraction of the boxes is still moving (a car that really moves
    never settles under the static-world assumption and must not keep the others working)."""


@dataclass(frozen=True)
class RobustConfig:
    """Robust fitting of boxes to imperfect masks and poses (:mod:`vsrd.autolabel.robust`).
    ``RobustConfig()`` turns nothing on (the released code's behaviour)."""

    view_weighting: Literal["none", "cauchy", "geman-mcclure", "trimmed"] = "none"
    """Projection loss over views: plain mean ("none"), or an M-estimator whose weights fall as a
    view's residual exceeds ``scale_factor`` x the instance's median residual over its views."""
    scale_factor: float = 2.0
    """Robust scale = max(``min_scale``, this x the instance's median per-view residual)."""
    min_scale: float = 2.0
    """Smallest robust scale, in units of the per-view projection loss (about pixels)."""
    trim_fraction: float = 0.25
    """"trimmed": the worst this fraction of an instance's views get weight 0."""
    view_reject_factor: float = 0.0
    """Cauchy / Geman-McClure: a view whose residual exceeds this x the robust scale gets weight
    0 (a merged or bad mask box that disagrees with the box the other views fit is dropped,
    not only down-weighted; :func:`vsrd.autolabel.robust.robust_view_weights`). 0 = off."""
    mask_piece_fraction: float = 0.0
    """A car mask split into pieces by a thin occluder in front of it (a pole or a tree trunk of
    the street: two pieces with a gap of a few pixels) keeps, in the views the boxes are fitted
    to and scored on, every piece whose area is at least this fraction of the largest
    piece's (:func:`vsrd.autolabel.targets.refine_mask`); the mask box then spans the whole
    car instead of its largest piece, which put the box short, nearer and off sideways. The
    target planning (:func:`vsrd.autolabel.run.plan_targets`) reads the masks as before. 0 = off
    (released code: the largest piece only). Smaller pieces: ``mask_upright_piece_fraction``."""
    mask_upright_piece_fraction: float = 0.0
    """Smaller pieces (at least this fraction of the largest piece's area, below
    ``mask_piece_fraction``) kept too where they look like the car's own end behind an upright
    occluder: a tree trunk in front of a car's end cuts off a piece of 2-20 % of the largest
    (the second bench street's parked cars), while a fragment of a merged neighbour left by the
    mask head can be as large, and segmenter jitter's specks are under 2 %; so such a piece
    must also pass the shape rules below (:class:`vsrd.autolabel.targets.UprightPieces`). Larger
    pieces keep ``mask_piece_fraction``'s rule whatever their shape (a piece whose bottom a
    nearer car hides is still the car). 0 = off."""
    mask_upright_piece_min_height: float = 0.35
    """Such a piece's bounding box is at least this fraction of the largest piece's height."""
    mask_upright_piece_max_rise: float = 0.25
    """Such a piece's bottom row is at most this fraction of the largest piece's height above
    the largest piece's bottom row (a farther neighbour's piece ends higher)."""
    mask_upright_piece_min_area: float = 100.0
    """Such a piece has at least this many pixels (most of the bench's segmenter fragments are
    9-90 px)."""
    edge_weights: bool = False
    """The smooth-L1 part of the projection loss weighed per box *edge* (x1, y1, x2, y2): each
    edge's weight comes from that edge's residual against the instance's median residual of the
    same edge over its views (the same M-estimator and scale rule), so one bad edge of one view
    (a merged neighbour's side, an occluder's cut) does not discard that view's other edges; the
    DIoU part keeps the per-view weight. False: one weight per view (the 2026-12-15 round)."""
    cut_edge_px: int = 0
    """Mask box edges cut by a nearer car: an edge of an instance's mask box whose extreme
    pixels have, within this many pixels outward, pixels of another car's mask whose box
    bottom is lower in the image (nearer, on a flat road), is a bound, not a value, for the
    projection loss: the box may reach beyond it (behind the occluder) at no cost, only falling
    short of it costs (:func:`bounded_mask_boxes`). 0 = off (released code: every edge a value)."""
    border_cut_bounds: bool = False
    """The top and bottom edges of a mask box touching the left or right image border are
    bounds as cut edges are (:func:`vsrd.autolabel.views.side_border_cuts`): the clipped box of
    the whole projection reaches as high and low as the car's out-of-image part does, which the
    mask cannot show; released code: values."""
    confidence_cut_edges: bool = True
    """With ``cut_edge_px``: the view-consistency confidence compares a cut edge as the loss does,
    as a bound (a box reaching behind its occluder is not marked down); False: with the mask
    boxes as they are."""
    confidence_cut_power: float = 0.25
    """With cut edges in the confidence: it is multiplied by ``(1 - c) ** confidence_cut_power``,
    ``c`` the box's share of cut edges over its views with a mask (a car seen only in part is
    less certain; bounds let a wrong box through). 0.25 chosen on the exact and segmenter + pose
    runs of the 2026-12-18 evening round by rescoring their boxes offline (Spearman 0.62 / 0.73
    at 0 -> 0.72 / 0.73)."""
    track_outlier_growth: float = 0.0
    """Source views whose mask of an instance is an outlier of its own track (box width or
    height more than ``1 + this`` times, and ``track_outlier_min_px`` pixels more than, the
    Theil-Sen trend of the same id's boxes in the other optimisation views within
    ``track_outlier_window`` frames: a merge that swallowed a neighbour;
    :func:`vsrd.autolabel.robust.track_outlier_views`) are unknown for that instance: no
    projection term there, silhouette weight 0 for it in that view. Logged at WARNING and listed
    in the record (``track_outlier_views``). 0 = off (every mask counts)."""
    track_outlier_window: int = 8
    """...the neighbouring views' reach, in frames."""
    track_outlier_min_px: float = 4.0
    """...and the smallest growth in pixels that counts."""
    track_outlier_spike: float = 0.0
    """> 0: only a spike counts: the grown side must also exceed that of the nearest view before
    and of the nearest view after it by the factor ``1 + this`` (a merge comes and goes; a car
    seen whole after an occluder or the border cut it, or one the camera nears fast, stays
    large); 0 = any growth beyond the trend."""
    merge_overlap: float = 0.0
    """Masks that swallowed a neighbour (:func:`vsrd.autolabel.robust.merged_mask_targets`):
    where instance ``j`` has no mask in a view but more than this share of its projected box
    lies inside another instance ``i``'s mask box (its pixels merged into ``i``'s id, or hidden
    behind ``i``), ``j``'s projection there must stay inside ``i``'s mask box (a projection
    term with all four edges as inward bounds: only reaching beyond costs), and the edges of
    ``i``'s mask box that ``j``'s projection reaches (``merge_edge_px``) are inward bounds for
    ``i`` (its box may fall short of them at no cost: the mask there may be ``j``'s). Re-decided
    every step from the current boxes. 0 = off (a missing mask carries no projection term)."""
    merge_edge_px: float = 4.0
    """An edge of ``i``'s mask box is reached by ``j`` when ``j``'s projected edge on that side
    lies within this many pixels plus ``merge_edge_fraction`` of ``j``'s projected side of it."""
    merge_edge_fraction: float = 0.15
    """...see ``merge_edge_px``."""
    missing_mask_unknown: bool = False
    """An instance without a mask in a view is unknown there for the silhouette loss (weight 0),
    unless :func:`silhouette_known` says it would have been seen."""
    inside_margin_px: float = 20.0
    """A box counts as well inside a view if its projection keeps this far from the borders."""
    occlusion_overlap: float = 0.1
    """...and no other instance's mask box covers more than this share of it."""
    min_box_side_px: float = 16.0
    """...and its projection is at least this large (the visibility threshold)."""
    ground_clearance: float = 0.0
    """Height (m) of the car body above the box bottom for the projection loss
    (:func:`clearance_projected_boxes`); 0 = the box's own 2D box (released code)."""
    wheel_inset_length: float = 0.18
    """Wheel contacts sit this fraction of the length in from the box's ends."""
    wheel_inset_width: float = 0.1
    """Wheel contacts sit this many metres in from the box's sides."""
    fill_under_body: bool = False
    """Silhouette targets with the gap between the wheels filled (:func:`fill_under_body`)."""
    silhouette_view_weights: bool = False
    """Weigh each ray's silhouette BCE for instance ``n`` by the robust weight of its view's
    projection residual for ``n`` (a mask that disagrees with the other views pulls less)."""
    min_track_frames: int = 1
    """Ids visible in fewer frames are dropped from the group keys
    (:func:`vsrd.autolabel.targets.drop_short_tracks`); 1 = the released rule."""
    max_mask_gap: int = 0
    """An id missing in at most this many consecutive frames between frames where it has a mask
    counts as present for the group keys and co-visibility
    (:func:`vsrd.autolabel.targets.fill_gaps`); 0 = the released rule (exact id tuples)."""
    track_fill_window: int = 0
    """Target-frame track fill: an id with no mask in the target frame (merged into a
    neighbour's id there, or missed) whose masks in the target's source views (target limits)
    reach within this many frames before *and* after the target, in at least
    ``track_fill_min_views`` source views, becomes an instance of the target anyway
    (:func:`vsrd.autolabel.targets.track_fill_ids`): it starts from its mask box interpolated
    between those nearest views, the target view is unknown for it (no projection term, no
    silhouette supervision; it may still occlude the others), it keeps its column in the
    matching, and its box is labeled. Logged at WARNING, listed in the record
    (``track_filled_ids``). 0 = off (released code: only ids with a target-frame mask)."""
    track_fill_min_views: int = 4
    """...the fewest source views with the id's mask."""
    track_fill_any_frame: bool = False
    """...and the masks within the window before and after the target may be in any frame of
    the sequence, not only in source frames (the sources of a long co-visibility window are
    spread several frames apart, so a car merged into a neighbour around the target often has
    no source mask within the window although its track has masks right next to it)."""
    few_view_min_sources: int = 0
    """Extra source views for cars the target's evenly spread sources barely see (a near car
    seen only in the few frames around the target): an instance of the target with a mask
    (target limits) in fewer than this many source frames gets the frames of the co-visibility
    window where it has one, nearest the target first, as extra source views of the target
    (:func:`vsrd.autolabel.targets.few_view_sources`; at most ``few_view_max_extra`` per
    target; every instance is fitted to them as to any source view). Logged at INFO; the
    record's ``source_frames`` list them. 0 = off (released code: ``num_sources`` spread
    evenly)."""
    few_view_max_extra: int = 4
    """...the most extra source frames per target."""
    min_sources: int = 0
    """A group whose co-visibility window holds fewer than ``targets.num_sources`` frames but at
    least this many is labeled from all of them instead of skipped (logged at WARNING; with
    segmenter noise the groups cut finer, and one near the start or end of a sequence can fall
    a frame short, losing its labels; ``robust``: 8). 0 = off (released code: the group is
    skipped)."""
    start_cut_bounds: bool = False
    """The mask start's projection-only search (and the near cars' yaw hypotheses) reads the
    mask box edges cut by a nearer car (``cut_edge_px``) as bounds, as the loop does
    (:func:`vsrd.autolabel.robust.with_cut_bounds`): a car seen only in part behind a nearer one
    in some views is not pulled smaller and farther. False: every edge a value (the
    2026-12-18 rounds)."""
    near_yaw_hypotheses: int = 0
    """Yaw hypotheses for near cars: the mask start's boxes nearer than ``near_yaw_depth`` are
    refitted from their yaw plus ``k pi / near_yaw_hypotheses`` (projection loss only) and take
    the hypothesis of lowest loss where it beats their own yaw's by more than the relative
    ``near_yaw_margin`` (:func:`vsrd.autolabel.loop.with_near_yaw_hypotheses`). 0 = off
    (released code: the start's one yaw)."""
    near_yaw_depth: float = 10.0
    """...the start box's distance (metres, aligned frame x-z) below which a box is near."""
    near_yaw_margin: float = 0.0
    """...the relative loss decrease a turned hypothesis needs (0.1 = 10 % lower)."""
    near_yaw_refit_turn: float = 0.0
    """...near boxes whose own yaw wins (hypothesis 0) but whose own-yaw refit (its
    ``search_steps`` more projection-only steps from the start) turned by more than this many
    degrees take that refit instead of the start (the start search stopped mid-turn: target 5's
    near car of the pose data, 4 views cut by the border, started 52 degrees off and its refit
    turned back; robust11's round). 0 = off: the start unless a turned hypothesis wins."""
    hold_start_matching: bool = False
    """With the mask start: box ``n`` stays matched to instance column ``n`` (the column whose
    masks it was started from and fitted to) through the loop, instead of the Hungarian
    ``-DIoU`` re-matching in the target view every ``rematch_every`` steps
    (:func:`vsrd.autolabel.loop.match_target_view` with every column fixed). Two cars whose
    target-view projections overlap (a near car cut by the border in front of another) can
    swap boxes at every re-matching; each box is then pulled toward the other car's masks for
    ``rematch_every`` steps at a time and the returned ids depend on the parity of the step the
    loop stops at (pose noise changes that step). False: re-matching as released (every
    preset)."""
    weighted_start_search: bool = False
    """The projection-only start search (the fast mask start, the near cars' yaw hypotheses)
    weighs each box's views by ``view_weighting`` as the loop does
    (:func:`vsrd.autolabel.robust.robust_projection_loss_per_instance`) instead of the plain
    mean over its views.
    False = the plain mean (every preset). A longer search (``InitialisationConfig.
    search_steps``) sets the length of cars seen from behind (bench/autolabel_robust.md,
    robust9's round), but with plain means it follows merged or cut source masks."""
    relink_max_gap: int = 0
    """Id switches relinked before planning (:mod:`vsrd.autolabel.tracks`): an id whose track
    starts within this many frames after another's ended, boxes overlapping by at least
    ``relink_min_iou``, is read as that id; 0 = off (released code: every id its own car)."""
    relink_min_iou: float = 0.3
    """...the IoU of the old track's last and the new track's first mask box."""
    merge_max_gap: int = 0
    """Merged neighbours split before planning (:func:`vsrd.autolabel.tracks.merge_repairs`): a
    car missing in a frame, with masks within this many frames before and after, whose
    interpolated box lies inside a grown mask of another id, gets its pixels back; 0 = off."""
    split_max_gap: int = 0
    """Split pieces joined back before planning (:func:`vsrd.autolabel.tracks.split_repairs`):
    an id of at most 2 frames joins the car whose box, interpolated from its masks within this
    many frames, it completes; 0 = off."""
    pose_smoothing_frames: int = 0
    """The poses smoothed along the drive before labeling (:mod:`vsrd.autolabel.pose_smoothing`):
    each frame's camera centre and rotation replaced by a local quadratic fit in time over this
    many frames on each side, so per-frame odometry jitter shrinks (about threefold at 12) while
    a smooth drive stays as it is; planning, the loop, the labels' camera frames and the fusion
    use the smoothed poses. A sharp turn's onset is bent (up to 0.8-1.9 degrees at 12, 0.1-0.5
    at 6: ``bench/pose_smoothing.py``), so accurate poses want 0. The records say the setting,
    and fusing a folder whose targets were fitted with another one is refused
    (:func:`vsrd.autolabel.run.check_pose_smoothing`). 12 in ``robust``; 0 = the poses as given
    (released code)."""
    pose_correction: bool = False
    """Each source view's pose gets a small rigid correction (axis-angle + translation in its
    camera frame, zero at the start) optimised with the boxes under a Gaussian penalty
    (:mod:`vsrd.autolabel.pose_correction`); the target view fixes the gauge. Listed per frame
    in the record (``pose_corrections``) and applied to the group's and the confidence's views
    of those frames. False: the poses as given (released code)."""
    pose_correction_group: bool = True
    """...the group's frames (labels) and the confidence's views that were optimisation views
    take their corrected pose; False: the corrections stay inside the loop."""
    pose_correction_weight: float = 1.0
    """...the penalty's weight: ``weight sum_v |p_v|^2 / V``, ``p`` in sigma units."""
    pose_correction_lr: float = 0.05
    """...Adam's initial learning rate of the corrections, in sigma units (decays as the boxes')."""
    pose_correction_sigma_translation: float = 0.05
    """...metres per unit of translation (the expected per-frame noise)."""
    pose_correction_sigma_rotation_deg: float = 0.2
    """...degrees per unit of rotation."""
    confidence: Literal["paper", "view-consistency"] = "paper"
    """"paper": mean 2D IoU over the group's frames (Sec. 3.2.1); "view-consistency": mean IoU
    over the optimisation and group views x sqrt(share of views with a mask)
    (:mod:`vsrd.autolabel.view_confidence`)."""
    confidence_visible_power: float = 0.25
    """"view-consistency": the exponent of the share of views with a mask (0.5 before the
    segmenter-noise bench: a missed mask then costs a right box too much)."""
    confidence_view_reduction: Literal["mean", "median"] = "mean"
    """"view-consistency": how the per-view IoUs of a box are reduced: their mean, or their
    median (a few views that a robust weighting let the box disagree with do not mark it down)."""
    track_fusion: Literal["none", "medoid", "medoid-masks"] = "none"
    """A parked car labeled by several targets: "medoid" gives it, in every frame, the box of
    the target it agrees with best over all the car's targets (the medoid by bird's-eye-view
    IoU, each box weighted by the frames its target labels), once the plan is labeled
    (:mod:`vsrd.autolabel.track_fusion`); "medoid-masks" (``robust``): the box whose agreement
    with the others times its fit to the car's masks in every frame of its track (the
    view-consistency score over the whole track, :mod:`vsrd.autolabel.track_mask_fit`) is
    largest; "none": each group keeps its own target's boxes (the paper, the released code).
    Fusion changes no target's fit: a folder labeled with one fusion resumes with the other
    and is fused again."""
    track_fusion_confidence: Literal["own", "agreement"] = "own"
    """With fusion: the fused labels' confidence: the winning box's own, or its own times its
    agreement (its weighted mean BEV IoU with the car's other boxes)."""
    track_fusion_moving_vote: float = 0.0
    """With fusion and the motion model: a car found moving by fewer than this share of the
    targets that label it (and parked by the others) is taken as parked: its fused static box
    labels every frame of those targets, the moving boxes' frames too (0.5 in ``robust``: the
    motion model calls a parked car moving in a few targets on noisy masks; segmenter + pose,
    five draws, 89.5 -> 90.9). 0: a moving box always keeps its own labels."""
    track_fusion_merged_fill: float = 0.0
    """With fusion: a parked car is also labeled, with its fused box, in the labeled frames where
    it has no mask but its box lies at least a quarter outside the nearer labels' 2D boxes and
    at least this share of that part is covered by those nearer cars' masks: the segmenter
    merged it into a neighbour's id there (:mod:`vsrd.autolabel.merged_fill`; a car hidden
    behind nearer cars lies within their boxes and stays unlabeled). 0 = off (the paper labels a
    car only where its mask is)."""


@dataclass(frozen=True)
class AutolabelConfig:
    """Everything that determines a labeling run."""

    preset: str = "paper"
    """Name of the preset these values came from (recorded with the outputs)."""
    targets: TargetConfig = field(default_factory=TargetConfig)
    rays: RayConfig = field(default_factory=RayConfig)
    boxes: BoxConfig = field(default_factory=BoxConfig)
    residual: ResidualConfig = field(default_factory=ResidualConfig)
    render: RenderConfig = field(default_factory=RenderConfig)
    losses: LossConfig = field(default_factory=LossConfig)
    optim: OptimConfig = field(default_factory=OptimConfig)
    fast: FastConfig | None = None
    """None: the loop with the paper's parts; else its fast parts with these settings
    (:func:`vsrd.autolabel.components.components_for`)."""
    motion: MotionConfig | None = None
    """None: static world (the paper); else moving cars get a CTRV motion model
    (:mod:`vsrd.autolabel.motion`), decided per box from the masks."""
    robust: RobustConfig = field(default_factory=RobustConfig)
    """Robust fitting to imperfect masks and poses (all off by default: the released code)."""

    def to_dict(self) -> dict[str, Any]:
        """The resolved configuration as plain JSON-able values."""
        return dataclasses.asdict(self)

    def with_motion(self, on: bool) -> "AutolabelConfig":
        """The same configuration with the motion model on (its defaults, or the preset's own
        settings where it has them) or off (static world)."""
        return dataclasses.replace(self, motion=(self.motion or MotionConfig()) if on else None)

    def with_steps(self, steps: int) -> "AutolabelConfig":
        """The same configuration with another step count; the warm-up keeps its share."""
        if steps < 1:
            raise ValueError(f"steps must be >= 1, got {steps}")
        share = self.optim.warmup_steps / self.optim.steps
        optim = dataclasses.replace(
            self.optim, steps=steps, warmup_steps=int(round(share * steps))
        )
        return dataclasses.replace(self, optim=optim)


PAPER_RAY_CHUNK = 125
"""``paper``'s ``render.ray_chunk``: its 1000 rays in 8 chunks. The same losses as one pass (within
4e-6 relative over 20 steps) at 3.5x less peak memory (6.1 -> 1.7 GB at 8 cars); on a CPU a
residual step is 1.07x faster with one thread on a quiet machine (1.27x under load), the same
with two (bench/autolabel_speed.md, "Ray chunks")."""


PAPER_RESIDUAL_CUTOFF = 20.0
"""``paper``'s ``render.residual_softmin_cutoff``: an instance's residual is skipped where its
soft-union weight is below e^-20 of the nearest instance's, which moves the scene SDF by at most
about 4e-8 m (below float32 resolution at 0.5 m) and the rendered labels by less than 2e-9. The
same losses as evaluating everywhere (within 3e-7 relative at six points of the schedule) while
a residual step's CPU seconds fall as the temperature anneals: 1.14x right after the warm-up,
3.2x at the last steps, 1.67x on average over the residual phase (one thread, 8 cars, 17 views;
bench/autolabel_speed.md, "Residual cutoff over the schedule")."""


def paper_preset() -> AutolabelConfig:
    """The released code's values (DESIGN.md), unchanged; its 1000 rays are rendered and
    back-propagated :data:`PAPER_RAY_CHUNK` at a time and a residual is skipped where its
    soft-union weight is below e^-20 (:data:`PAPER_RESIDUAL_CUTOFF`), and the residual's double
    backward runs as one compiled kernel (``render.compiled_residual``): the same numbers to
    float round-off, faster and leaner."""
    return AutolabelConfig(preset="paper", render=RenderConfig(
        ray_chunk=PAPER_RAY_CHUNK, residual_softmin_cutoff=PAPER_RESIDUAL_CUTOFF,
        compiled_residual=True))


def quick_preset() -> AutolabelConfig:
    """Tiny and fast, for tests and smoke runs; not meant for label quality."""
    return AutolabelConfig(
        preset="quick",
        targets=TargetConfig(num_sources=4),
        rays=RayConfig(rays_per_step=128),
        residual=ResidualConfig(embedding_dim=16, hidden_dim=16, hidden_layers=1, octaves=4),
        render=RenderConfig(coarse_samples=24, fine_samples=16),
        optim=OptimConfig(steps=40, warmup_steps=20, log_every=10),
    )


def fast_preset() -> AutolabelConfig:
    """The default: the paper's target rules, losses, box parameterisation, learning rates and
    annealing ends on a short, bounded optimisation (measured in bench/autolabel_speed.md):
    boxes start from their masks; 256 rays per step of 8 + 8 samples inside the boxes grown
    by a few NeuS std (512 rays of 16 + 16 until issue 13: the same AP at half the time); at
    most 500 steps (learning rates decay to 1/100, std and temperature anneal over them),
    usually stopped earlier by the motion test; no residual distance field (it shapes the
    silhouette, not the box, and costs about 3x per step); moving cars by the motion model
    (:class:`MotionConfig`, bench/autolabel_moving.md, with wheel contacts for the boxes it
    calls moving: ``moving_ground_clearance=0.25``; since round 6 the moving fit must beat the
    grounded static fit where the free static fit floats over 0.25 m above the road
    (``decision_static="grounded"``, ``grounded_decision_float=0.25``) and a moving box turns
    only where turning gains over 1.0 (``turn_min_gain=1.0``); ``config.motion:none`` for the static
    world); the view-consistency confidence (ranks labels by their error better than the
    paper's group IoU on exact and noisy data, boxes unchanged: bench/autolabel_robust.md,
    docs/decisions.md)."""
    return AutolabelConfig(
        preset="fast",
        rays=RayConfig(rays_per_step=256),
        render=RenderConfig(coarse_samples=8, fine_samples=8),
        losses=LossConfig(use_residual=False),
        optim=OptimConfig(steps=500, warmup_steps=500, log_every=25),
        fast=FastConfig(),
        # Wheel contacts for moving boxes (round 5); the decision against the grounded static
        # fit where the free one floats, a turn only where it pays (round 6; docs/decisions.md
        # "Moving cars").
        motion=MotionConfig(moving_ground_clearance=0.25, decision_static="grounded",
                            grounded_decision_float=0.25, turn_min_gain=1.0),
        robust=RobustConfig(confidence="view-consistency"),
    )


def robust_preset() -> AutolabelConfig:
    """``fast`` with every robust piece on, for segmenter masks and odometry poses
    (bench/autolabel_robust.md): Cauchy-weighted views (projection and silhouette), missed masks
    unknown, 0.25 m ground clearance with wheel contacts, under-body fill, ids seen in fewer
    than 3 frames dropped from the group keys, mask gaps of up to 2 frames filled,
    view-consistency confidence (the one piece ``fast`` has too), and the track repair before
    planning: id switches relinked across up to 3 frames, one- or two-frame split pieces
    joined back to their car (:mod:`vsrd.autolabel.tracks`; segmenter + pose noise, static
    Easy BEV@0.5 50.3 -> 63.9 on 18 targets; merged-neighbour splitting measured no gain and
    stays off), and mask box edges cut by a nearer car read as bounds (``cut_edge_px=3``, in
    the loss and the confidence; static Easy BEV@0.5 on 18 targets 63.9 -> 68.6 on segmenter +
    pose, 83.9 -> 89.3 on exact data), and cars with no mask of their own in the target frame
    (merged into a neighbour's id there, or missed) labeled from their track's masks around it
    (``track_fill_window=4``, ``track_fill_min_views=4``; segmenter + pose 68.6 -> 75.7, exact
    89.3 unchanged), and near cars' starts (< 10 m) refitted from 4 yaws, taking one of 10 %
    lower projection loss (``near_yaw_hypotheses=4``; segmenter + pose 75.7 -> 78.7, exact
    89.3 -> 91.9), and car masks split by a thin occluder (a pole) kept whole
    (``mask_piece_fraction=0.2``), a car with no mask inside a neighbour's mask box held
    inside it with the neighbour's edges it reaches as inward bounds (``merge_overlap=0.5``),
    the track fill bracketed by any frame (``track_fill_any_frame``; the three together: static
    Easy BEV@0.5 on 18 targets 78.7 -> 91.2 on segmenter + pose, 91.9 -> 100.0 on exact data),
    and the view-consistency confidence's median over views (``confidence_view_reduction``;
    Spearman >= 0.70 on every noisy data set again, 0.68 -> 0.71 on segmenter + pose), and
    each parked car's boxes fused over the targets that label it (``track_fusion="medoid"``:
    every frame gets the box its other targets agree with best; whole plans on all 60 frames,
    static world, five noise draws: segmenter + pose 71.6 -> 86.5, exact 96.8 -> 99.5; pose
    noise alone 93.6 -> 91.5, one draw 92.4 -> 79.0), and a group whose co-visibility window
    is a few frames short of ``num_sources`` labeled from at least 8 (``min_sources=8``: no
    group skipped on the bench; segmenter + pose seed 0 / draw 3 94.8 / 69.3 -> 97.3 / 71.4),
    and the fused box chosen by its fit to the car's masks over its whole track too
    (``track_fusion="medoid-masks"``: segmenter + pose, five draws, 87.4 -> 90.8; exact
    99.5 -> 99.1; the preset itself, motion model on, 89.5 over five draws against exact
    96.8, 83.3 -> 89.0 on the three draws measured before), and a car most of whose targets
    find it parked labeled parked in every frame (``track_fusion_moving_vote=0.5``: the preset,
    five draws, 89.5 -> 90.9), and a car's end cut off by a tree trunk kept where the piece
    looks like one (``mask_upright_piece_fraction=0.02``: second street exact 85.9 -> 95.5,
    segmenter + pose 55.6 -> 72.5, pose 66.4 -> 86.2; bench street unchanged but for one
    draw, 83.8 -> 76.4), and the poses smoothed along the drive (``pose_smoothing_frames=12``,
    :mod:`vsrd.autolabel.pose_smoothing`: per-frame jitter about threefold smaller; pose noise
    alone 96.5 / 85.3 -> 99.6 / 97.1 on two draws, segmenter + pose 89.5 -> 89.9 over five
    draws against exact 96.8, unchanged; it bends a sharp turn's poses by up to 0.8-1.9
    degrees where accurate poses need none: lower it or set 0 there), and a parked car also
    labeled where the segmenter merged its mask into a nearer car's (``track_fusion_merged_fill=0.5``,
    :mod:`vsrd.autolabel.merged_fill`: segmenter + pose over five draws 89.9 -> 90.8, Hard
    +1.8, exact data unchanged on both streets).
    Not the default: in the per-piece bench only the confidence gained on noisy data without a
    loss on exact data."""
    fast = fast_preset()
    return dataclasses.replace(fast, preset="robust", robust=RobustConfig(
        view_weighting="cauchy", silhouette_view_weights=True, missing_mask_unknown=True,
        ground_clearance=0.25, fill_under_body=True, min_track_frames=3,
        max_mask_gap=2, confidence="view-consistency", relink_max_gap=3, split_max_gap=2,
        cut_edge_px=3, track_fill_window=4, track_fill_min_views=4,
        near_yaw_hypotheses=4, near_yaw_depth=10.0, near_yaw_margin=0.1,
        mask_piece_fraction=0.2, mask_upright_piece_fraction=0.02, merge_overlap=0.5,
        track_fill_any_frame=True,
        confidence_view_reduction="median", track_fusion="medoid-masks", min_sources=8,
        track_fusion_moving_vote=0.5, pose_smoothing_frames=12, track_fusion_merged_fill=0.5,
    ))


PRESETS = {"fast": fast_preset, "paper": paper_preset, "quick": quick_preset,
           "robust": robust_preset}
"""Named presets, by the name the CLI accepts."""


def preset(name: str) -> AutolabelConfig:
    """A named preset; raises ``ValueError`` listing the names for an unknown one."""
    try:
        return PRESETS[name]()
    except KeyError:
        raise ValueError(f"unknown preset {name!r}; choose from {sorted(PRESETS)}") from None


@dataclass(frozen=True)
class MotionConfig:
    """The motion model of moving cars (:mod:`vsrd.autolabel.motion`); metres, seconds, radians."""

    camera_height: float = _CAMERA_HEIGHT
    """Height of the camera above the road along gravity; a moving box's bottom rests there."""
    max_speed: float = 30.0
    """Bound of the speed along the heading (m/s): ``v = max_speed tanh(raw)``."""
    max_yaw_rate: float = 0.6
    """Bound of the yaw rate (rad/s): ``omega = max_yaw_rate tanh(raw)``."""
    max_curvature: float = 0.0
    """Bound of the turn's curvature (1/m; the inverse of the smallest turning radius), 0: off.
    When on, the turn is fitted as a curvature, ``omega = v max_curvature tanh(raw)``
    (:class:`~vsrd.autolabel.motion.MotionParameters`): a car cannot turn in place, so a parked
    car's fit cannot spin at zero speed, and ``max_yaw_rate`` no longer bounds the yaw rate (a
    car turning at 0.63 rad/s and 4.6 m/s has a curvature of 0.14 1/m, a 7.3 m radius)."""
    min_speed: float = 1.0
    """A box is moving only if its fitted speed exceeds this (m/s)."""
    saturated_yaw_rate: float = 0.8
    """...and its fitted yaw rate stays below this share of ``max_yaw_rate`` (0: off). A moving
    hypothesis that turns the box (nearly) as fast as the model allows is taken for what it
    was where measured, a fit of the changing 2D boxes of a near parked car the camera passes
    (the demo scene's parked car at 10 m: moving at 2-3 m/s turning at 0.51-0.58 rad/s), not a
    car's travel; the moving cars of ``bench/autolabel_moving.py`` called moving with a usable
    box turn at most 0.31 rad/s (docs/decisions.md, "Moving cars"). On in ``fast`` (the motion
    model's default) since 2026-12-18. The threshold scales with ``max_yaw_rate``: a real turn
    fitted at the bound is held static too. With ``max_curvature`` > 0 the share applies to the
    curvature ``|omega| / |v|`` against ``max_curvature`` instead."""
    static_when_cut: bool = False
    """A box whose mask in the target view is cut by the image border stays static (its cut 2D
    boxes change as the camera moves past, which a moving hypothesis can mimic)."""
    loss_ratio: float = 0.6
    """...and its moving hypothesis's projection loss is below this fraction of the static one's..."""
    min_loss_gain: float = 1.5
    """...and at least this much lower (projection-loss units, about pixels): a parked car whose
    static fit is already good never switches for a small gain bought by two more parameters."""
    search_steps: int = 200
    """Adam steps of the projection-only fit of each hypothesis."""
    search_lr: float = 0.02
    """Learning rate of that fit (raw parameters)."""
    yaw_hypotheses: int = 4
    """Yaws tried for the moving hypothesis, spread over [0, pi) from the initial yaw (the
    direction of travel says which way a car faces; a crossing car starts 90 degrees off)."""
    use_yaw_rate: bool = True
    """Fit a yaw rate (CTRV); False: constant velocity along a fixed heading."""
    grounded_static: bool = True
    """The decision also fits a parked car on the ground (the moving fit with speed and yaw rate
    held at zero) and compares the moving hypothesis with the better static one, so a box is
    called moving for moving, not for the ground plane (False: against the initialiser's free
    static fit only)."""
    decision_static: Literal["best", "grounded"] = "best"
    """With ``grounded_static``: which static fit the moving hypothesis must beat. best: the
    lower-loss of the initialiser's free fit and the grounded fit. grounded: the grounded fit
    only, so both hypotheses rest on the ground and differ only by moving; a free static fit
    of a moving car can trade its motion for a wrong depth and size (an oncoming car fitted
    nearer and smaller, floating above the road) and explain the masks nearly as well as the
    moving fit, which keeps a slow oncoming car static. Boxes kept static still start from the
    free fit (unless ``grounded_static_start``)."""
    grounded_decision_float: float = 0.0
    """With ``decision_static="grounded"``: only boxes whose free static fit's bottom floats
    more than this (metres) above the ground plane are compared with the grounded fit alone;
    the others with the better of both, as ``"best"`` (0: every box against the grounded fit).
    Measured: the slow oncoming car's free fits float 0.27-0.38 m above the road, the demo
    scene's parked car 0.16-0.19 m (and parked cars of the bench up to 0.48 m)."""
    turn_min_gain: float = 0.0
    """A moving box keeps a free yaw rate in the loop only where the decision's turning fit
    explains the mask boxes more than this much better (projection-loss units) than the same
    fit driving straight (a third copy in the decision's batched fit, yaw rate held at 0); the
    others drive straight from that straight fit (yaw rate fixed at 0). 0: off, every moving box
    turns freely. The static-or-moving decision is the turning fit's either way. A free yaw rate
    can buy a small gain by bending a straight car's path around a mask cut by an occluder,
    which turns its heading."""
    grounded_static_start: float = 0.0
    """With ``grounded_static``: a box kept static starts the loop from the grounded static fit
    (resting on the ground plane) instead of the initialiser's free one where the grounded fit's
    projection loss is at most this factor times the free fit's (0: never). A free projection
    fit can float above the road at the wrong depth (a car that moved during part of the views,
    the mask bottom read as the box's end); on the ground its depth is fixed by the mask's
    bottom edge."""
    grounded_static_start_float: float = 0.0
    """...and only where the free fit's bottom is more than this far (metres) off the ground
    plane (``camera_height`` below the camera): a free fit already on the ground keeps its
    place (0: wherever the loss test passes)."""
    moving_ground_clearance: float = 0.0
    """Wheel contacts for moving boxes only: the loop compares the masks of the boxes the
    decision calls moving with the body-and-wheel-contacts box of this ground clearance
    (metres, as ``RobustConfig.ground_clearance``, with its wheel insets), where a moving car's
    mask bottom is its nearest wheel's contact, not its box's end; boxes kept static keep the
    plain projection (0: off; a nonzero ``RobustConfig.ground_clearance`` already holds for
    every box and wins)."""
    confidence: Literal["paper", "ground-contact"] = "paper"
    """Confidence of moving boxes: paper (the mean 2D IoU of the boxes at each frame's time, as
    static boxes) or ground-contact (that times the expected BEV overlap under the depth
    uncertainty of the box's ground contact: :mod:`vsrd.autolabel.motion_confidence`; a far
    moving car whose depth the road barely fixes ranks low; measured worse on the moving bench:
    moving AP 54.2 against 62.9, static AP the same). Static boxes always keep the paper one."""
    bottom_edge_px: float = 1.0
    """Floor of a mask bottom edge's precision (pixels) in the ground-contact confidence."""

"""A sequence report: pictures per target and one static HTML page linking them.

Inputs (documented formats, see DESIGN.md and :mod:`vsrd.report.records`):

- ``labels_dir``: the auto-labeler's output folder, holding ``labels/<sequence>/<frame>.txt``
  (KITTI, 16 columns, score = confidence) and ``targets/<sequence>/<frame>.json``. A folder that
  holds ``<sequence>/<frame>.txt`` directly is accepted too (then there are no target records).
- ``predictions_dir``: detector predictions ``<sequence>/<frame>.txt``.
- ``ground_truth``: 3D boxes for drawing only (cars with a mask in the frame, as the evaluator).
- ``evaluation``: the evaluator's JSON (a path or the parsed object).
"""

from __future__ import annotations

import json
import logging
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
import torch
from PIL import Image

from vsrd.conventions import CAR
from vsrd.data.export_gt import frame_ground_truth
from vsrd.data.kitti_labels import LabelFormatError, read_kitti_labels
from vsrd.data.sequence import DataError, GroundTruth, Sequence
from vsrd.report.animation import AnimationConfig, write_animation
from vsrd.report.bev import BevStyle, draw_bev
from vsrd.report.boxes import DrawnBox, box_from_kitti
from vsrd.report.diagnostics import DiagnosticsStyle, draw_diagnostics
from vsrd.report.html import Picture, Section, report_page, write_page
from vsrd.report.masks import MaskRenderConfig, RenderLabels, box_silhouette_renderer, rendered_mask_figure
from vsrd.report.overlay import BoxLayer, OverlayStyle, draw_overlay
from vsrd.report.palette import (
    GROUND_TRUTH_COLOUR,
    MOVING_GROUND_TRUTH_COLOUR,
    PREDICTION_COLOUR,
    PSEUDO_LABEL_COLOUR,
)
from vsrd.report.records import TargetRecord, read_target_record

log = logging.getLogger(__name__)

LabelRendererFactory = Callable[[TargetRecord], tuple[RenderLabels, list[int]]]
"""Given a target record: a label renderer in the target's gravity-aligned frame and the
instance id of each label column. The default draws the record's cuboids exactly."""

IMAGES_DIR = "images"
"""Folder of the pictures, beside ``index.html``."""


@dataclass(frozen=True)
class ReportConfig:
    """Settings of a sequence report.

    Attributes:
        overlay: how boxes are drawn on frames.
        masks: rendered-mask resolution and chunking.
        bev: bird's-eye-view plot settings.
        diagnostics: loss / confidence plot settings.
        animation: the animated overview of the labelled frames.
        mask_renderer: how masks are rendered from a target record: ``"cuboids"`` = exact
            silhouettes of the boxes (fast), ``"scene"`` = the auto-labeler's NeuS renderer on the
            record's cuboids (soft labels as the optimiser saw them; slow on CPU).
        group_overlays: overlays of this many other frames of each target's group, spread over
            the group (0 = none).
        ego_path_window: without a target record, the ego path spans the target frame +- this
            many sequence frames.
        page_name: file name of the page.
    """

    overlay: OverlayStyle = field(default_factory=OverlayStyle)
    masks: MaskRenderConfig = field(default_factory=MaskRenderConfig)
    bev: BevStyle = field(default_factory=BevStyle)
    diagnostics: DiagnosticsStyle = field(default_factory=DiagnosticsStyle)
    animation: AnimationConfig = field(default_factory=AnimationConfig)
    mask_renderer: Literal["cuboids", "scene"] = "cuboids"
    group_overlays: int = 2
    ego_path_window: int = 10
    page_name: str = "index.html"


@dataclass(frozen=True)
class _Inputs:
    sequence: Sequence
    label_folder: Path | None
    prediction_folder: Path | None
    ground_truth: GroundTruth | None
    ground_truth_poses: Mapping[int, np.ndarray]
    label_renderer: LabelRendererFactory
    images: Path
    config: ReportConfig


def build_report(
    sequence: Sequence,
    labels_dir: Path,
    out_dir: Path,
    *,
    predictions_dir: Path | None = None,
    ground_truth: GroundTruth | None = None,
    ground_truth_poses: Mapping[int, np.ndarray] | None = None,
    evaluation: Path | Mapping[str, Any] | None = None,
    max_targets: int | None = None,
    label_renderer: LabelRendererFactory | None = None,
    config: ReportConfig = ReportConfig(),
) -> Path:
    """Draw the pictures of a sequence's targets and write the page; returns the page's path.

    Targets are the frames with a target record, else the frames with a pseudo-label file;
    ``max_targets`` keeps that many spread evenly over the sequence. Ground truth goes into each
    frame by ``ground_truth_poses`` (true camera-to-world poses, e.g. of a synthetic sequence with
    pose noise) where given, else by the sequence's poses. A target whose image or
    files are missing or corrupt gets a note on the page and a logged warning; the rest of the
    report is still written.
    """
    labels_dir, out_dir = Path(labels_dir), Path(out_dir)
    images = out_dir / IMAGES_DIR
    images.mkdir(parents=True, exist_ok=True)
    records, broken_records = _read_records(labels_dir / "targets" / sequence.name)
    label_folder = _label_folder(labels_dir, sequence.name)
    prediction_folder = None if predictions_dir is None else Path(predictions_dir) / sequence.name
    if not records and label_folder is None:
        raise DataError(f"{labels_dir}: no target records and no labels for {sequence.name}")
    labelled = [] if label_folder is None else _label_frames(label_folder)
    frames = sorted(records) or labelled
    inputs = _Inputs(
        sequence, label_folder, prediction_folder, ground_truth, dict(ground_truth_poses or {}),
        label_renderer or mask_renderer_for(config.mask_renderer), images, config,
    )
    sections = [_target_section(inputs, frame, records.get(frame)) for frame in spread(frames, max_targets)]
    if isinstance(evaluation, (str, Path)):
        evaluation = _read_evaluation(Path(evaluation))
    overview = _overview_section(inputs, labelled or frames)
    if broken_records:
        sections.insert(0, Section("broken-records", "Unreadable target records", notes=broken_records))
    if overview is not None:
        sections.insert(0, overview)
    summary = [
        ("sequence", sequence.name),
        ("targets shown", f"{len(spread(frames, max_targets))} of {len(frames)}"),
        ("pseudo labels", str(label_folder or "-")),
        ("predictions", str(prediction_folder or "-")),
        ("ground truth", "drawn" if ground_truth is not None else "not given"),
        ("rendered masks", MASK_RENDERER_NAMES.get(config.mask_renderer, config.mask_renderer)
         if label_renderer is None else "caller's renderer"),
    ]
    legend = (
        "Colours: pseudo labels green, detector predictions blue, ground truth red (moving cars "
        "orange); the cross marks "
        "the front (heading) face; numbers are confidences / scores. Rendered masks: instance "
        "colours weighted by the rendered soft labels (below) beside the input masks (above)."
    )
    page = report_page(f"vsrd report: {sequence.name}", summary, sections, evaluation, legend)
    return write_page(out_dir / config.page_name, page)


def spread(frames: list[int], count: int | None) -> list[int]:
    """At most ``count`` frames spread evenly over ``frames`` (all of them when None)."""
    if count is None or count >= len(frames):
        return list(frames)
    if count <= 0:
        return []
    picks = np.unique(np.round(np.linspace(0, len(frames) - 1, count)).astype(int))
    return [frames[i] for i in picks]


def record_box_renderer(record: TargetRecord) -> tuple[RenderLabels, list[int]]:
    """Exact silhouettes of a record's cuboids (aligned frame), one label per box."""
    boxes = record.boxes
    centres = torch.tensor(np.array([b.centre for b in boxes]).reshape(-1, 3), dtype=torch.float64)
    sizes = torch.tensor(np.array([b.size_lhw for b in boxes]).reshape(-1, 3), dtype=torch.float64)
    yaws = torch.tensor([b.yaw for b in boxes], dtype=torch.float64)
    return box_silhouette_renderer(centres, sizes, yaws), [b.instance_id for b in boxes]


MASK_RENDERER_NAMES = {
    "cuboids": "exact silhouettes of the record's cuboids",
    "scene": "SilhouetteScene (NeuS) on the record's cuboids, carved by its saved residual field if any",
}


def _overview_section(inputs: _Inputs, frames: list[int]) -> Section | None:
    """The animated overview: every labelled frame (spread to at most ``max_frames``) with its
    boxes; None when disabled or nothing could be drawn. Undrawable frames are skipped and
    counted in one warning."""
    config = inputs.config.animation
    if not config.enabled or not frames:
        return None
    available = set(inputs.sequence.frame_indices)
    pictures, failed = [], 0
    for frame in spread([f for f in frames if f in available], config.max_frames):
        try:
            layers, _, _, _ = _frame_layers(inputs, frame, None)
            pictures.append(draw_overlay(inputs.sequence.image(frame), inputs.sequence.intrinsics,
                                         layers, inputs.config.overlay))
        except (DataError, LabelFormatError, FileNotFoundError, OSError) as error:
            failed += 1
            log.debug("report: animation frame %d skipped: %s", frame, error)
    if failed:
        log.warning("report: %d frames left out of the animation (unreadable files)", failed)
    if not pictures:
        return None
    name = "sequence.webp"
    write_animation(pictures, inputs.images / name, config)
    return Section(
        anchor="overview",
        title="Sequence overview",
        facts=[("frames", str(len(pictures))), ("rate", f"{config.frames_per_second:g} frames/s")],
        pictures=[Picture(f"{IMAGES_DIR}/{name}", "labelled frames with their boxes (animated)")],
        notes=[f"{failed} frames could not be drawn"] if failed else [],
    )


def mask_renderer_for(name: str) -> LabelRendererFactory:
    """The label-renderer factory a :class:`ReportConfig` names."""
    if name == "cuboids":
        return record_box_renderer
    if name == "scene":
        from vsrd.report.scene_masks import record_scene_renderer

        return record_scene_renderer
    raise ValueError(f"unknown mask renderer {name!r}: expected 'cuboids' or 'scene'")


def camera_to_aligned(aligned_to_camera: np.ndarray) -> np.ndarray:
    """(4, 4) transform from the target camera to its gravity-aligned frame (same origin)."""
    transform = np.eye(4)
    transform[:3, :3] = np.asarray(aligned_to_camera).T
    return transform


def _read_records(folder: Path) -> tuple[dict[int, TargetRecord], list[str]]:
    """Target records by target frame, and one message per unreadable record (logged, shown)."""
    records, broken = {}, []
    for path in sorted(folder.glob("*.json")) if folder.is_dir() else []:
        try:
            record = read_target_record(path)
        except DataError as error:
            log.warning("report: skipped %s", error)
            broken.append(str(error))
            continue
        records[record.target_frame] = record
    return records, broken


def _label_frames(folder: Path) -> list[int]:
    return sorted(int(path.stem) for path in folder.glob("*.txt") if path.stem.isdigit())


def _label_folder(labels_dir: Path, sequence: str) -> Path | None:
    for folder in (labels_dir / "labels" / sequence, labels_dir / sequence):
        if folder.is_dir():
            return folder
    return None


def _read_evaluation(path: Path) -> Mapping[str, Any]:
    try:
        return json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as error:
        raise DataError(f"{path}: cannot read the evaluation JSON ({error})") from None


def _boxes_from_file(path: Path | None) -> list[DrawnBox] | None:
    """Car boxes of a KITTI label file; None when there is no such file."""
    if path is None or not path.is_file():
        return None
    return [box_from_kitti(obj) for obj in read_kitti_labels(path) if obj.type == CAR]


def _save(inputs: _Inputs, picture: np.ndarray, name: str) -> str:
    Image.fromarray(picture).save(inputs.images / name)
    return f"{IMAGES_DIR}/{name}"


def _target_section(inputs: _Inputs, frame: int, record: TargetRecord | None) -> Section:
    stem = f"{frame:010d}"
    section = Section(anchor=f"frame-{stem}", title=f"Target frame {frame}")
    try:
        _fill_section(inputs, frame, stem, record, section)
    except (DataError, LabelFormatError, FileNotFoundError, OSError) as error:
        log.warning("report: frame %d: %s", frame, error)
        section.notes.append(f"not drawn: {error}")
    return section


def _frame_layers(
    inputs: _Inputs, frame: int, record: TargetRecord | None
) -> tuple[list[BoxLayer], list[DrawnBox] | None, list[DrawnBox] | None, list[DrawnBox] | None]:
    """Box layers of one frame (ground truth, pseudo labels, predictions, whichever exist) and
    the three box lists (None = not available). Without a label file, a target frame falls back
    to its record's boxes."""
    stem = f"{frame:010d}"
    pseudo = _boxes_from_file(inputs.label_folder and inputs.label_folder / f"{stem}.txt")
    if pseudo is None and record is not None and record.target_frame == frame:
        pseudo = [box.in_camera() for box in record.boxes]
    predictions = _boxes_from_file(inputs.prediction_folder and inputs.prediction_folder / f"{stem}.txt")
    truth = None
    layers = []
    if inputs.ground_truth is not None:
        pose = inputs.ground_truth_poses.get(frame, inputs.sequence.frame(frame).cam_to_world)
        labels, moving, _ = frame_ground_truth(inputs.sequence, inputs.ground_truth, frame, pose)
        truth = [box_from_kitti(obj) for obj in labels]
        layers.append(BoxLayer("ground truth", GROUND_TRUTH_COLOUR,
                               [box for box, flag in zip(truth, moving) if not flag]))
        if any(moving):
            layers.append(BoxLayer("ground truth, moving", MOVING_GROUND_TRUTH_COLOUR,
                                   [box for box, flag in zip(truth, moving) if flag]))
    if pseudo is not None:
        layers.append(BoxLayer("pseudo labels", PSEUDO_LABEL_COLOUR, pseudo))
    if predictions is not None:
        layers.append(BoxLayer("predictions", PREDICTION_COLOUR, predictions,
                               score_below=True, fill_by_score=False))
    return layers, pseudo, predictions, truth


def _fill_section(
    inputs: _Inputs, frame: int, stem: str, record: TargetRecord | None, section: Section
) -> None:
    sequence, config = inputs.sequence, inputs.config
    layers, pseudo, predictions, truth = _frame_layers(inputs, frame, record)
    section.facts.extend(_facts(record, pseudo, predictions, truth))

    overlay = draw_overlay(sequence.image(frame), sequence.intrinsics, layers, config.overlay)
    section.pictures.append(Picture(_save(inputs, overlay, f"{stem}_overlay.png"),
                                    f"frame {frame}: boxes projected on the image"))
    if record is not None and record.boxes:
        render_labels, instance_ids = inputs.label_renderer(record)
        ids, _ = sequence.instance_ids(frame)
        figure = rendered_mask_figure(render_labels, instance_ids, ids, sequence.intrinsics,
                                      camera_to_aligned(record.aligned_to_camera), config.masks)
        section.pictures.append(Picture(_save(inputs, figure, f"{stem}_masks.png"),
                                        "input instance masks (top), rendered instance masks (bottom)"))
    path = _ego_path(sequence, frame, record, config.ego_path_window)
    bev = draw_bev(layers, path, f"frame {frame}, bird's-eye view (target camera)", config.bev)
    section.pictures.append(Picture(_save(inputs, bev, f"{stem}_bev.png"),
                                    "bird's-eye view: boxes, ego path (camera centres)"))
    if record is not None:
        diagnostics = draw_diagnostics(record, config.diagnostics)
        section.pictures.append(Picture(_save(inputs, diagnostics, f"{stem}_diagnostics.png"),
                                        "loss curves and confidence per instance"))
        _add_group_overlays(inputs, record, section)


def _add_group_overlays(inputs: _Inputs, record: TargetRecord, section: Section) -> None:
    """Overlays of a few other frames of the target's group (labels carried there by the poses),
    spread over the group; a frame that cannot be drawn gets a note."""
    available = set(inputs.sequence.frame_indices)
    others = [f for f in record.group_frames if f != record.target_frame and f in available]
    for frame in spread(others, inputs.config.group_overlays):
        try:
            layers, _, _, _ = _frame_layers(inputs, frame, record)
            overlay = draw_overlay(inputs.sequence.image(frame), inputs.sequence.intrinsics, layers,
                                   inputs.config.overlay)
        except (DataError, LabelFormatError, FileNotFoundError, OSError) as error:
            log.warning("report: group frame %d of target %d: %s", frame, record.target_frame, error)
            section.notes.append(f"group frame {frame} not drawn: {error}")
            continue
        name = f"{record.target_frame:010d}_group_{frame:010d}.png"
        section.pictures.append(Picture(_save(inputs, overlay, name),
                                        f"frame {frame} of the target's group: boxes carried by the poses"))


def _facts(
    record: TargetRecord | None,
    pseudo: list[DrawnBox] | None,
    predictions: list[DrawnBox] | None,
    truth: list[DrawnBox] | None,
) -> list[tuple[str, str]]:
    facts = [
        ("pseudo labels", "-" if pseudo is None else str(len(pseudo))),
        ("predictions", "-" if predictions is None else str(len(predictions))),
        ("ground-truth cars", "-" if truth is None else str(len(truth))),
    ]
    if record is not None:
        mean = record.mean_confidence
        facts += [
            ("group frames", f"{len(record.group_frames)} ({min(record.group_frames)}..{max(record.group_frames)})"
             if record.group_frames else "-"),
            ("source frames", str(len(record.source_frames))),
            ("mean confidence", "-" if mean is None else f"{mean:.3f}"),
            ("steps", "-" if record.steps is None else str(record.steps)),
            ("seconds", "-" if record.seconds is None else f"{record.seconds:.1f}"),
            ("preset", record.preset or "-"),
        ]
    return facts


def _ego_path(sequence: Sequence, frame: int, record: TargetRecord | None, window: int) -> np.ndarray:
    """(P, 3) camera centres (in time order) in the target camera frame."""
    available = sequence.frame_indices
    if record is not None:
        wanted = sorted(set(record.group_frames) | set(record.source_frames) | {frame})
        frames = [f for f in wanted if f in set(available)]
    else:
        position = available.index(frame) if frame in available else None
        frames = [] if position is None else available[max(position - window, 0): position + window + 1]
    world_to_target = np.linalg.inv(sequence.frame(frame).cam_to_world)
    centres = np.array([sequence.frame(f).cam_to_world[:3, 3] for f in frames]).reshape(-1, 3)
    return centres @ world_to_target[:3, :3].T + world_to_target[:3, 3]

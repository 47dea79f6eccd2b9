"""The demo pipeline: synthetic scene -> auto-labels -> ground truth -> evaluation -> report.

Everything a new user needs to see vsrd work, on the scene that ships with the package
(:data:`vsrd.data.synthetic.DEFAULT_DEMO_CONFIG`). Labeling reads only the sequence (images,
masks, poses, intrinsics); ground truth is exported afterwards, for the evaluation and pictures.
"""

from __future__ import annotations

import dataclasses
import json
import logging
from dataclasses import dataclass
from pathlib import Path

from vsrd.data.kitti_labels import read_kitti_labels, write_text_atomic

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class DemoResult:
    """Where the demo put things, and the evaluation it printed."""

    data: Path
    labels: Path
    ground_truth: Path
    evaluation: Path
    report: Path | None
    table: str
    targets_labeled: int
    frames_evaluated: int


def labeled_frame_stems(labels_dir: Path) -> list[str]:
    """Stems of the pseudo-label files of a sequence's label folder, sorted."""
    return sorted(path.stem for path in labels_dir.glob("*.txt"))


def evaluate_labeled_frames(gt_dir: Path, labels_dir: Path) -> dict:
    """AP of the pseudo labels over the frames that have labels (all, static and moving cars).

    A partial run (``--max-targets``) labels only some groups; frames it never touched are left
    out rather than counted as misses.
    """
    from vsrd.evaluation import evaluate_frames, read_moving_flags

    stems = labeled_frame_stems(labels_dir)
    gt = [read_kitti_labels(gt_dir / f"{stem}.txt") for stem in stems]
    pred = [read_kitti_labels(labels_dir / f"{stem}.txt") for stem in stems]
    moving = [read_moving_flags(gt_dir / f"{stem}.txt", len(labels)) for stem, labels in zip(stems, gt)]
    results = {"frames": len(stems)}
    for objects in ("all", "static", "moving"):
        result = evaluate_frames(gt, pred, gt_moving=moving, objects=objects)
        results[objects] = result.to_json()
    return results


def run_demo(
    out: Path,
    *,
    preset_name: str,
    max_targets: int | None,
    device: str = "cpu",
    report: bool = True,
    synth_config=None,
    config=None,
    progress: bool = True,
) -> DemoResult:
    """Run the whole pipeline into ``out`` and return what it made.

    ``config`` (an :class:`~vsrd.autolabel.config.AutolabelConfig`) replaces the named preset
    when given; ``progress`` shows the progress bars.

    Reuses a scene already generated in ``out/data`` with the same configuration, and finished
    targets of an earlier run (labeling resumes).
    """
    from vsrd.autolabel.config import preset
    from vsrd.autolabel.run import label_sequence
    from vsrd.data.export_gt import export_ground_truth, read_true_poses
    from vsrd.data.kitti360 import read_kitti360, read_kitti360_ground_truth
    from vsrd.data.synthetic import DEFAULT_DEMO_CONFIG, generate_unless_present
    from vsrd.evaluation import format_table

    out = Path(out)
    synth_config = synth_config or DEFAULT_DEMO_CONFIG
    data = out / "data"
    name = synth_config.sequence_name
    if not generate_unless_present(data, dataclasses.replace(synth_config, progress=progress)):
        log.info("reusing the synthetic scene in %s", data)

    sequence = read_kitti360(data, name)
    config = config or preset(preset_name)
    labels_root = out / "autolabel"
    summary = label_sequence(
        sequence, labels_root, config, device=device, max_targets=max_targets, spread=True,
        progress=progress,
    )
    labels_dir = labels_root / "labels" / name

    gt_root = out / "ground_truth"
    export_ground_truth(data, name, gt_root, progress=progress)
    evaluation = evaluate_labeled_frames(gt_root / name, labels_dir)
    evaluation_path = out / "evaluation.json"
    write_text_atomic(evaluation_path, json.dumps(evaluation, indent=1))
    table = _summary_table(evaluation, format_table)

    report_path = None
    if report:
        from vsrd.report.build import build_report

        report_path = build_report(
            sequence,
            labels_root,
            out / "report",
            ground_truth=read_kitti360_ground_truth(data, name),
            ground_truth_poses=read_true_poses(data, name) or None,
            evaluation=evaluation["all"],
        )
    return DemoResult(
        data=data,
        labels=labels_dir,
        ground_truth=gt_root / name,
        evaluation=evaluation_path,
        report=report_path,
        table=table,
        targets_labeled=summary.labeled + summary.existing,
        frames_evaluated=evaluation["frames"],
    )


def _summary_table(evaluation: dict, format_table) -> str:
    lines = [f"All cars ({evaluation['all']['gt']} ground-truth boxes in {evaluation['frames']} frames):",
             format_table(evaluation["all"])]
    for objects in ("static", "moving"):
        ap = evaluation[objects]["Car"]["AP40"]
        lines.append(
            f"{objects.capitalize()} cars: AP_BEV@0.5 easy {_fmt(ap['bev']['0.5']['easy'])}, "
            f"AP_3D@0.5 easy {_fmt(ap['3d']['0.5']['easy'])} (R40)"
        )
    return "\n".join(lines)


def _fmt(value: float | None) -> str:
    return "n/a" if value is None else f"{value:.2f}"

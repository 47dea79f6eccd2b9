"""Timing of the report's pictures on the hand-made example scene at KITTI-360 resolution.

Run: ``python bench/report_bench.py [--repeats 3]``. Prints a markdown table (median seconds per
picture); results are recorded in ``bench/report_bench.md``.
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

from vsrd.report.bev import draw_bev
from vsrd.report.build import ReportConfig, build_report, camera_to_aligned, record_box_renderer
from vsrd.report.diagnostics import draw_diagnostics
from vsrd.report.example import write_example
from vsrd.report.masks import MaskRenderConfig, rendered_mask_figure
from vsrd.report.overlay import BoxLayer, draw_overlay
from vsrd.report.records import target_records
from vsrd.report.scene_masks import record_scene_renderer


def _median_seconds(work, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        started = time.perf_counter()
        work()
        times.append(time.perf_counter() - started)
    return statistics.median(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3)
    arguments = parser.parse_args()
    with tempfile.TemporaryDirectory() as folder:
        scene = write_example(Path(folder) / "scene")
        sequence = scene.sequence
        record = target_records(scene.labels_dir / "targets" / sequence.name)[0]
        frame = record.target_frame
        image = sequence.image(frame)
        boxes = [box.in_camera() for box in record.boxes]
        layers = [BoxLayer("pseudo labels", (40, 200, 60), boxes)]
        ids, _ = sequence.instance_ids(frame)
        transform = camera_to_aligned(record.aligned_to_camera)

        def masks(factory, downsample):
            render, instance_ids = factory(record)
            return lambda: rendered_mask_figure(render, instance_ids, ids, sequence.intrinsics, transform,
                                                MaskRenderConfig(downsample=downsample))

        rows = [
            ("overlay (1408x376, 4 boxes)", lambda: draw_overlay(image, sequence.intrinsics, layers)),
            ("masks, exact cuboids, 1 ray / 4x4 px", masks(record_box_renderer, 4)),
            ("masks, SilhouetteScene (100+100 samples), 1 ray / 8x8 px", masks(record_scene_renderer, 8)),
            ("masks, SilhouetteScene (100+100 samples), 1 ray / 4x4 px", masks(record_scene_renderer, 4)),
            ("bird's-eye view (600x600)", lambda: draw_bev(layers, None, "bench")),
            ("diagnostics (1000x350)", lambda: draw_diagnostics(record)),
            ("build_report: 2 targets, all pictures (cuboid masks)",
             lambda: build_report(sequence, scene.labels_dir, Path(folder) / "report",
                                  predictions_dir=scene.predictions_dir, ground_truth=scene.ground_truth,
                                  evaluation=scene.evaluation_path, config=ReportConfig())),
        ]
        print("| picture | median seconds |\n|---|---|")
        for name, work in rows:
            print(f"| {name} | {_median_seconds(work, arguments.repeats):.3f} |")


if __name__ == "__main__":
    main()

"""How the cost of labeling one target grows: seconds against cars per target, views and
resolution, for ``fast`` (per target) and ``paper`` (per step), with the peak memory of each
process.

Usage::

    python bench/autolabel_scaling.py [--threads 2] [--fast-steps 100] [--paper-steps 2] \
        [--json /tmp/vsrd-scaling.json]

Scenes are built for the purpose, in memory: ``cars`` cuboid cars (4.2 x 1.5 x 1.8 m) parked in
two rows 3.5 m either side of a straight road, 6 m apart from 8 m ahead; ``views`` cameras
1.55 m above the road, 1 m apart along it, the target in the middle; masks = filled hulls of
the projected cuboids painted far to near (occlusion), at full (1408 x 376, KITTI-360's
intrinsics) or half resolution. No file is read; no ground truth is used by the optimisation.

Each (scene, preset) runs in a fresh process (``--one``), so its ``ru_maxrss`` is that run's
peak memory. What is timed:

- load: the per-view, per-instance contour distances (``stack_instance_sdfs``), the part of
  loading that grows with views, cars and pixels;
- ``fast``: its initialisation (60 projection-only steps) and ``--fast-steps`` steps (its stop
  rule needs >= 150 steps, so none stops early): seconds of both together, as measured (no
  extrapolation to a whole target's 150 to 500 steps);
- ``paper``: ``--paper-steps`` box-only steps and as many with the residual field (warm-up
  over), timed apart.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import resource
import subprocess
import sys
import time

import cv2
import numpy as np
import torch

FULL = (1408, 376)
KITTI360_K = np.array([[552.554261, 0.0, 682.049453], [0.0, 552.554261, 238.769549],
                       [0.0, 0.0, 1.0]])
CAR_SIZE = (4.2, 1.5, 1.8)  # length, height, width
CAMERA_HEIGHT = 1.55
GRID = [  # (cars, views, resolution): one axis at a time around 10 cars, 16 views, full
    (2, 16, "full"), (5, 16, "full"), (10, 16, "full"), (20, 16, "full"),
    (10, 8, "full"), (10, 32, "full"), (10, 16, "half"),
]


def car_boxes(cars: int) -> tuple[np.ndarray, np.ndarray]:
    """The scene's cars: centres (cars, 3), aligned frame (x right, y down, z forward; the
    target camera at the origin, 1.55 m above the road) and yaws (cars,), radians."""
    length, car_height, car_width = CAR_SIZE
    centres = np.array([[(-3.5 if i % 2 == 0 else 3.5), CAMERA_HEIGHT - car_height / 2,
                         8.0 + 6.0 * (i // 2)] for i in range(cars)])
    yaws = np.where(np.arange(cars) % 2 == 0, -math.pi / 2, math.pi / 2) + 0.05
    return centres, yaws


def scene_views(cars: int, views: int, resolution: str):
    """The synthetic target's :class:`TargetViews` (camera frame = gravity-aligned frame)."""
    from vsrd.autolabel.views import TargetViews
    from vsrd.autolabel.rays import stack_instance_sdfs, visibility
    from vsrd.geometry import box_corners, project_points

    scale = 1.0 if resolution == "full" else 0.5
    width, height = int(FULL[0] * scale), int(FULL[1] * scale)
    intrinsics = KITTI360_K.copy()
    intrinsics[:2] *= scale
    centres, yaws = car_boxes(cars)
    offsets = np.arange(views) - views // 2  # camera z positions (m); target at 0
    order = [views // 2] + [i for i in range(views) if offsets[i] != 0]  # target first
    aligned_to_view, masks, boxes = [], [], np.zeros((views, cars, 4), np.float32)
    for row, view in enumerate(order):
        transform = np.eye(4)
        transform[2, 3] = -float(offsets[view])
        aligned_to_view.append(transform)
        local = centres - np.array([0.0, 0.0, offsets[view]])
        canvas = np.zeros((height, width), np.int32)
        for car in np.argsort(-local[:, 2]):
            if local[car, 2] < 2.0:
                continue
            corners = box_corners(torch.tensor(local[car]), torch.tensor(CAR_SIZE).double()[[0, 1, 2]],
                                  torch.tensor(float(yaws[car]), dtype=torch.float64))
            if (corners[:, 2] < 0.5).any():
                continue
            pixels = project_points(corners, torch.tensor(intrinsics)).numpy()
            hull = cv2.convexHull(np.round(pixels).astype(np.int32))
            cv2.fillConvexPoly(canvas, hull, int(car) + 1)
        view_masks = {}
        for car in range(cars):
            mask = canvas == car + 1
            if mask.sum() >= 1:
                ys, xs = np.nonzero(mask)
                view_masks[car + 1] = mask
                boxes[row, car] = (xs.min(), ys.min(), xs.max() + 1, ys.max() + 1)
        masks.append(view_masks)
    ids = tuple(range(1, cars + 1))
    started, started_cpu = time.perf_counter(), time.process_time()
    sdfs = stack_instance_sdfs(masks, ids, (width, height))
    load = (time.perf_counter() - started, time.process_time() - started_cpu)
    views_tensor = TargetViews(
        frames=tuple(range(views)), instance_ids=ids,
        intrinsics=torch.tensor(intrinsics, dtype=torch.float32), image_size=(width, height),
        aligned_to_camera=torch.eye(3), aligned_to_view=torch.tensor(np.stack(aligned_to_view),
                                                                      dtype=torch.float32),
        mask_boxes=torch.from_numpy(boxes), mask_visible=visibility(masks, ids),
        instance_sdfs=sdfs,
    )
    return views_tensor, load


def run_one(cars: int, views: int, resolution: str, preset: str, args) -> dict:
    from vsrd.autolabel.config import fast_preset, paper_preset
    from vsrd.autolabel.loop import optimise_target

    if preset == "paper" and cars > args.paper_max_cars:
        return {"cars": cars, "views": views, "resolution": resolution, "preset": preset,
                "skipped": f"not run: over --paper-max-cars {args.paper_max_cars} (memory)"}
    torch.set_num_threads(args.threads)
    target, load = scene_views(cars, views, resolution)
    result = {"cars": cars, "views": views, "resolution": resolution, "preset": preset,
              "load_s": load[0], "load_cpu_s": load[1], "threads": args.threads}
    if preset == "fast":
        config = fast_preset().with_steps(args.fast_steps)
        started_cpu = time.process_time()
        boxes = optimise_target(target, config)
        result.update(steps=boxes.steps, optimise_s=boxes.seconds,
                      optimise_cpu_s=time.process_time() - started_cpu)
    else:
        base = paper_preset()
        for name, warmup in (("box_only", args.paper_steps), ("residual", 0)):
            optim = dataclasses.replace(base.optim, steps=args.paper_steps, warmup_steps=warmup)
            started_cpu = time.process_time()
            boxes = optimise_target(target, dataclasses.replace(base, optim=optim))
            result[f"{name}_s_per_step"] = boxes.seconds / boxes.steps
            result[f"{name}_cpu_s_per_step"] = (time.process_time() - started_cpu) / boxes.steps
        result["steps"] = args.paper_steps
    result["max_rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    result["load_average"] = os.getloadavg()[0]
    return result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--fast-steps", type=int, default=100)
    parser.add_argument("--paper-steps", type=int, default=2)
    parser.add_argument("--paper-max-cars", type=int, default=10,
                        help="skip paper above this many cars: its peak memory grows by about "
                             "0.6 GB per car (3.5 GB at 5 cars, 16 views, full resolution)")
    parser.add_argument("--presets", nargs="+", default=["fast", "paper"])
    parser.add_argument("--json", default="/tmp/vsrd-scaling.json")
    parser.add_argument("--timeout", type=int, default=600, help="seconds per run")
    parser.add_argument("--table", action="store_true", help="only print the table of --json")
    parser.add_argument("--one", nargs=4, metavar=("CARS", "VIEWS", "RES", "PRESET"),
                        help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.one:
        cars, views, resolution, preset = args.one
        print(json.dumps(run_one(int(cars), int(views), resolution, preset, args)))
        return
    rows = json.load(open(args.json)) if os.path.isfile(args.json) else []
    if args.table:
        print_table(rows)
        return
    done = {(r["cars"], r["views"], r["resolution"], r["preset"]) for r in rows}
    print(f"{time.strftime('%a %b %d %H:%M UTC %Y', time.gmtime())}, load {os.getloadavg()}",
          flush=True)
    for cars, views, resolution in GRID:
        for preset in args.presets:
            if (cars, views, resolution, preset) in done:
                continue
            command = [sys.executable, __file__, "--one", str(cars), str(views), resolution,
                       preset, "--threads", str(args.threads), "--paper-max-cars",
                       str(args.paper_max_cars), "--fast-steps",
                       str(args.fast_steps), "--paper-steps", str(args.paper_steps)]
            try:
                out = subprocess.run(command, capture_output=True, text=True, check=True,
                                     timeout=args.timeout).stdout
            except subprocess.TimeoutExpired:
                print(f"{cars} cars, {views} views, {resolution}, {preset}: over {args.timeout} s",
                      flush=True)
                continue
            row = json.loads(out.strip().splitlines()[-1])
            rows.append(row)
            with open(args.json, "w") as handle:
                json.dump(rows, handle, indent=1)
            print(json.dumps(row), flush=True)
    print_table(rows)


def print_table(rows: list[dict]) -> None:
    print("\nWall seconds, then CPU seconds (time.process_time) in brackets.\n")
    print("| cars | views | resolution | load s | fast init + steps s (steps) "
          "| fast max RSS MB | paper s/step box-only | paper s/step residual | paper max RSS MB |")
    print("|---|---|---|---|---|---|---|---|---|")
    for cars, views, resolution in GRID:
        fast = next((r for r in rows if (r["cars"], r["views"], r["resolution"], r["preset"])
                     == (cars, views, resolution, "fast")), None)
        paper = next((r for r in rows if (r["cars"], r["views"], r["resolution"], r["preset"])
                      == (cars, views, resolution, "paper")), None)
        if paper is not None and "skipped" in paper:
            paper = None
        cell = lambda row, key, form: "not run" if row is None else format(row[key], form)  # noqa: E731
        both = lambda row, key: ("not run" if row is None  # noqa: E731
                                 else f"{row[key + '_s']:.1f} [{row[key + '_cpu_s']:.1f}]")
        pair = lambda row, name: ("not run" if row is None  # noqa: E731
                                  else f"{row[name + '_s_per_step']:.2f} "
                                       f"[{row[name + '_cpu_s_per_step']:.2f}]")
        optimise = ("not run" if fast is None
                    else f"{both(fast, 'optimise')} ({fast['steps']})")
        print(f"| {cars} | {views} | {resolution} | {both(fast or paper, 'load')} | "
              f"{optimise} | {cell(fast, 'max_rss_mb', '.0f')} | "
              f"{pair(paper, 'box_only')} | {pair(paper, 'residual')} | "
              f"{cell(paper, 'max_rss_mb', '.0f')} |")


if __name__ == "__main__":
    main()

"""Two labeling processes sharing the machine's cores: torch's default threads against the
per-process default of :mod:`vsrd.threads`, side by side in one run.

Usage::

    python bench/autolabel_threads.py [--steps 40] [--cars 8] [--views 16]

Each "labeling process" runs ``fast`` (initialisation + ``--steps`` steps) on the in-memory
scene of ``bench/autolabel_scaling.py`` (full resolution). Four rows, one after the other:
one process alone with torch's default threads (one per core); two at once with torch's
default (each one thread per core: twice as many busy threads as cores); two at once with
vsrd's default under ``LOCAL_WORLD_SIZE=2`` (cores / 2 each); one alone with one thread. Prints each process's
optimisation seconds.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent


def worker(cars: int, views: int, steps: int) -> None:
    sys.path.insert(0, str(HERE))
    import torch
    from autolabel_scaling import scene_views
    from vsrd.autolabel.config import fast_preset
    from vsrd.autolabel.loop import optimise_target
    from vsrd.threads import configure_threads

    threads = configure_threads(None)
    target, _ = scene_views(cars, views, "full")
    boxes = optimise_target(target, fast_preset().with_steps(steps))
    print(json.dumps({"threads": threads, "torch_threads": torch.get_num_threads(),
                      "seconds": boxes.seconds}))


def run(processes: int, environ_extra: dict[str, str], args) -> list[dict]:
    environ = {k: v for k, v in os.environ.items()
               if k not in ("OMP_NUM_THREADS", "LOCAL_WORLD_SIZE")}
    environ.update(environ_extra)
    command = [sys.executable, __file__, "--worker", "--cars", str(args.cars), "--views",
               str(args.views), "--steps", str(args.steps)]
    jobs = [subprocess.Popen(command, env=environ, stdout=subprocess.PIPE, text=True)
            for _ in range(processes)]
    return [json.loads(job.communicate()[0].strip().splitlines()[-1]) for job in jobs]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cars", type=int, default=8)
    parser.add_argument("--views", type=int, default=16)
    parser.add_argument("--steps", type=int, default=40)
    parser.add_argument("--rows", type=int, nargs="+", default=[0, 1, 2, 3],
                        help="rows to run: 0 alone, 1 two with torch's default, 2 two with "
                             "vsrd's default, 3 alone with one thread")
    parser.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.worker:
        worker(args.cars, args.views, args.steps)
        return
    cores = len(os.sched_getaffinity(0))
    print(f"{time.strftime('%a %b %d %H:%M UTC %Y', time.gmtime())}; {cores} cores; "
          f"{args.cars} cars, {args.views} views, full resolution, {args.steps} fast steps")
    print("| run | threads per process | optimisation s per process | load average after |")
    print("|---|---|---|---|")
    rows = [("1 process alone, torch default", 1, {"OMP_NUM_THREADS": str(cores)}),
            ("2 at once, torch default", 2, {"OMP_NUM_THREADS": str(cores)}),
            ("2 at once, vsrd default (LOCAL_WORLD_SIZE=2)", 2, {"LOCAL_WORLD_SIZE": "2"}),
            ("1 process alone, OMP_NUM_THREADS=1", 1, {"OMP_NUM_THREADS": "1"})]
    for name, processes, extra in (rows[i] for i in args.rows):
        results = run(processes, extra, args)
        print(f"| {name} | {results[0]['threads']} | "
              + " / ".join(f"{r['seconds']:.1f}" for r in results)
              + f" | {os.getloadavg()[0]:.1f} |", flush=True)


if __name__ == "__main__":
    main()

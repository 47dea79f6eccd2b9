"""Two labeling processes sharing the machine's cores: torch's default threads against the
per-process default of :mod:`vsrd.threads`, side by side in one run.

Usage::

    python bench/autolabel_threads.py --data /tmp/vsrd-speed/exact --targets 2

Runs ``vsrd autolabel --preset fast`` on ``--targets`` spread targets per process as shards
0/2 and 1/2 at once, three ways: one process alone (torch default threads), two at once with
``--threads <cores>`` (torch's default: every process one thread per core), two at once with
``LOCAL_WORLD_SIZE=2`` and no ``--threads`` (vsrd's default: cores / local processes). Prints
the wall seconds per target of each process (whole process time / targets).
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

SEQUENCE = "2013_05_28_drive_0000_sync"


def launch(data: Path, out: Path, shard: str, targets: int, threads: int | None,
           local_world_size: int | None) -> subprocess.Popen:
    environ = {k: v for k, v in os.environ.items() if k not in ("OMP_NUM_THREADS", "LOCAL_WORLD_SIZE")}
    if local_world_size is not None:
        environ["LOCAL_WORLD_SIZE"] = str(local_world_size)
    command = [sys.executable, "-m", "vsrd", "autolabel", "--root", str(data), "--out", str(out),
               "--sequence", SEQUENCE,
               "--shard", shard, "--max-targets", str(targets), "--spread-targets", "--no-progress"]
    if threads is not None:
        command += ["--threads", str(threads)]
    return subprocess.Popen(command, env=environ, stdout=subprocess.DEVNULL)


def run(name: str, data: Path, work: Path, targets: int, processes: int, threads: int | None,
        local_world_size: int | None) -> list[float]:
    started = time.perf_counter()
    jobs = [launch(data, work / name / str(i), f"{i}/2", targets, threads, local_world_size)
            for i in range(processes)]
    seconds = []
    for job in jobs:
        if job.wait() != 0:
            raise SystemExit(f"{name}: a labeling process failed")
        seconds.append((time.perf_counter() - started) / targets)
    return seconds


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, required=True, help="KITTI-360 root of `vsrd synth`")
    parser.add_argument("--targets", type=int, default=2, help="targets per process")
    args = parser.parse_args()
    cores = len(os.sched_getaffinity(0))
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        rows = [
            ("alone, torch default threads", 1, None, None),
            (f"2 at once, --threads {cores} (torch default)", 2, cores, None),
            ("2 at once, vsrd default (LOCAL_WORLD_SIZE=2)", 2, None, 2),
        ]
        print(f"{cores} cores; load average before: {os.getloadavg()}")
        for name, processes, threads, local in rows:
            seconds = run(name.split(",")[0].replace(" ", "_") + str(threads), args.data, work,
                          args.targets, processes, threads, local)
            print(f"| {name} | " + " / ".join(f"{s:.1f}" for s in seconds)
                  + f" | load {os.getloadavg()[0]:.1f} |", flush=True)


if __name__ == "__main__":
    main()

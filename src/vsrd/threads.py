"""Intra-op threads per process: the cores this process may use, shared among the processes
that run on this machine, so that several labeling or training processes do not oversubscribe.

torch's default is one intra-op thread per core for every process; two processes sharing two
cores then run four busy threads and each is several times slower than alone
(bench/autolabel_speed.md, "Threads"). The rule here:

1. ``--threads N`` (an explicit request) wins;
2. else ``OMP_NUM_THREADS`` when it is set to a positive integer (note: ``torchrun`` sets it to
   1 itself when it starts more than one process and the variable is not set already);
3. else the cores available to this process (``os.sched_getaffinity``, so a ``taskset`` or a
   container's CPU set counts) divided by the local processes (``LOCAL_WORLD_SIZE``, which
   ``torchrun`` sets; 1 otherwise), at least 1, and at most the caller's ``cap``.

Labeling caps that default at :data:`LABELING_THREAD_CAP` = 1 thread per process: its kernels
are many and small (a `fast` step is a few hundred rays x 16 samples x the boxes they reach),
so OpenMP's synchronisation between threads costs more than the second core gives. Measured on
the 2-core sandbox (2026-12-15, `vsrd demo`, another process using part of a core, load 1.3 to
3): 2 threads 330 s wall / 311 s CPU, 1 thread 66 s / 58 s, the same labels. Several cores are
used by several processes (``torchrun``, ``--shard``), one thread each. Training keeps
cores / local processes (convolutions on batches of images do use the threads).
"""

from __future__ import annotations

import os
from collections.abc import Mapping

LABELING_THREAD_CAP = 1
"""Default intra-op threads of a labeling process (``vsrd autolabel``, ``vsrd demo``); above."""


def available_cores() -> int:
    """Cores this process may run on (its CPU affinity set; ``os.cpu_count()`` where the
    platform has no affinity call)."""
    if hasattr(os, "sched_getaffinity"):
        return max(1, len(os.sched_getaffinity(0)))
    return max(1, os.cpu_count() or 1)


def _positive_int(environ: Mapping[str, str], name: str) -> int | None:
    """The variable as a positive integer, or None when it is unset, empty or not one."""
    text = environ.get(name, "").strip()
    if not text:
        return None
    try:
        value = int(text)
    except ValueError:
        return None
    return value if value > 0 else None


def default_threads(environ: Mapping[str, str], cores: int | None = None, cap: int | None = None) -> int:
    """Intra-op threads for one process: ``OMP_NUM_THREADS`` if set, else
    ``cores // LOCAL_WORLD_SIZE`` (at least 1, at most ``cap``).

    Args:
        environ: the process environment (``os.environ``).
        cores: cores available to the process (default :func:`available_cores`).
        cap: upper bound of the computed default (not of ``OMP_NUM_THREADS``); None = none.

    Example:
        >>> default_threads({"LOCAL_WORLD_SIZE": "2"}, cores=16)
        8
        >>> default_threads({"OMP_NUM_THREADS": "3", "LOCAL_WORLD_SIZE": "2"}, cores=16)
        3
        >>> default_threads({"LOCAL_WORLD_SIZE": "4"}, cores=2)
        1
        >>> default_threads({}, cores=16, cap=LABELING_THREAD_CAP), default_threads({"OMP_NUM_THREADS": "4"}, cores=16, cap=1)
        (1, 4)
    """
    requested = _positive_int(environ, "OMP_NUM_THREADS")
    if requested is not None:
        return requested
    cores = available_cores() if cores is None else cores
    local_processes = _positive_int(environ, "LOCAL_WORLD_SIZE") or 1
    count = max(1, cores // local_processes)
    return count if cap is None else min(count, max(1, cap))


def configure_threads(
    requested: int | None, environ: Mapping[str, str] | None = None, cap: int | None = None
) -> int:
    """Set torch's intra-op threads: ``requested`` (``--threads``) or :func:`default_threads`
    (with ``cap``). Returns the count set.

    Raises:
        ValueError: ``requested`` is given and not positive.
    """
    import torch

    if requested is not None and requested < 1:
        raise ValueError(f"--threads must be >= 1, got {requested}")
    count = requested if requested is not None else default_threads(
        os.environ if environ is None else environ, cap=cap
    )
    torch.set_num_threads(count)
    return count

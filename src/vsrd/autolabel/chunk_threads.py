"""Ray chunks on several CPU threads at once: the dense renderer's chunks (``render.ray_chunk``)
are independent pieces of one loss, so they can run side by side, one intra-op thread each.

Why: ``paper``'s step is tens of thousands of small elementwise kernels on (rays x samples x 16)
tensors and their double backward; OpenMP splits each kernel over the process's threads and
synchronises after every one, so two intra-op threads gave only 1.5x one
(bench/autolabel_speed.md). Two chunks rendered at once, each on one thread, keep both cores busy
without that synchronisation. The kernels release Python's GIL while they run.

Same numbers: each thread sums its chunks' gradients in chunk order and the caller adds the
threads' sums in thread order, so a run is deterministic for a given thread count; against one
thread the gradients differ by float round-off only (the summation order).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from typing import TypeVar

import torch
from torch import Tensor

Item = TypeVar("Item")
Result = TypeVar("Result")


def chunk_workers(requested: int | None, chunks: int, device: torch.device | str) -> int:
    """Threads to render ``chunks`` chunks with: ``requested`` (None = the process's intra-op
    threads, ``torch.get_num_threads()``), at most one per chunk, and 1 off the CPU (a GPU runs
    one chunk's kernels across the whole device already).

    Example:
        >>> chunk_workers(2, 8, "cpu"), chunk_workers(4, 3, "cpu"), chunk_workers(2, 8, "cuda")
        (2, 3, 1)
    """
    if requested is not None and requested < 1:
        raise ValueError(f"chunk_threads must be a positive number of threads, got {requested}")
    if torch.device(device).type != "cpu":
        return 1
    wanted = torch.get_num_threads() if requested is None else requested
    return max(1, min(wanted, chunks))


def map_in_threads(work: Callable[[Sequence[Item]], Result], items: Sequence[Item],
                   workers: int) -> list[Result]:
    """``work`` on ``workers`` interleaved groups of ``items`` (group ``k`` = items ``k``,
    ``k + workers``, ...), each group on its own thread with one intra-op thread; results in
    group order. The process's intra-op thread count is restored afterwards.
    """
    groups = [items[start::workers] for start in range(workers)]
    if workers == 1:
        return [work(groups[0])]
    threads_before = torch.get_num_threads()
    try:
        return list(_pool(workers).map(work, groups))
    finally:
        # a worker's set_num_threads(1) also sets the count that new threads start with
        torch.set_num_threads(threads_before)


_POOLS: dict[int, ThreadPoolExecutor] = {}


def _pool(workers: int) -> ThreadPoolExecutor:
    """A lasting pool of ``workers`` threads with one intra-op thread each (new threads every
    step would start with fresh allocator arenas: many more page faults)."""
    if workers not in _POOLS:
        _POOLS[workers] = ThreadPoolExecutor(
            max_workers=workers, thread_name_prefix="vsrd-chunks",
            initializer=torch.set_num_threads, initargs=(1,))
    return _POOLS[workers]


def add_gradients(parameters: Sequence[Tensor], partial: Sequence[Sequence[Tensor | None]]) -> None:
    """Add ``partial[k][i]`` (the gradients of group ``k``; None where the group's loss does not
    reach parameter ``i``) to ``parameters[i].grad``, groups in order."""
    for index, parameter in enumerate(parameters):
        total = None
        for group in partial:
            gradient = group[index]
            if gradient is not None:
                total = gradient if total is None else total + gradient
        if total is None:
            continue
        parameter.grad = total if parameter.grad is None else parameter.grad + total

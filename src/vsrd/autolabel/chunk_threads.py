"""Ray chunks on several CPU threads at once: the dense renderer's chunks (``render.ray_chunk``)
are independent pieces of one loss, so they can run side by side, one intra-op thread each.

Why: ``paper``'s step is tens of thousands of small elementwise kernels on (rays x samples x 16)
tensors and their double backward; OpenMP splits each kernel over the process's threads and
synchronises after every one, so two intra-op threads gave only 1.5x one
(bench/autolabel_speed.md). Two chunks rendered at once, each on one thread, keep both cores busy
without that synchronisation. The kernels release Python's GIL while they run.

Same numbers: each chunk's gradients are computed on their own (``torch.autograd.grad``) and
added to the parameters in chunk order, which is the order in which one thread's
``backward()`` calls accumulate them, so the result does not depend on the threads: the same
floats as one thread running the chunks one after another with one intra-op thread.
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


def map_in_threads(work: Callable[[Item], Result], items: Sequence[Item],
                   workers: int) -> list[Result]:
    """``[work(item) for item in items]``, on ``workers`` threads with one intra-op thread each
    (each thread takes the next item when it is free, so uneven chunks balance); results in
    item order. The process's intra-op thread count is restored afterwards.
    """
    if workers == 1:
        return [work(item) for item in items]
    threads_before = torch.get_num_threads()
    try:
        return list(_pool(workers).map(work, items))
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


def add_gradients(parameters: Sequence[Tensor],
                  per_item: Sequence[Sequence[Tensor | None]]) -> None:
    """Add ``per_item[k][i]`` (item ``k``'s gradient of parameter ``i``; None where its loss
    does not reach it) to ``parameters[i].grad``, items in order: as ``backward()`` item after
    item would."""
    for index, parameter in enumerate(parameters):
        for gradients in per_item:
            gradient = gradients[index]
            if gradient is not None:
                parameter.grad = gradient if parameter.grad is None else parameter.grad + gradient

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

from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import ThreadPoolExecutor
from typing import TypeVar

import torch
from torch import Tensor

Item = TypeVar("Item")
Result = TypeVar("Result")


def chunk_workers(requested: int | None, device: torch.device | str) -> int:
    """Threads to render chunks with: ``requested`` (None = the process's intra-op threads,
    ``torch.get_num_threads()``), and 1 off the CPU (a GPU runs one chunk's kernels across the
    whole device already).

    Example:
        >>> chunk_workers(2, "cpu"), chunk_workers(None, "cpu") == torch.get_num_threads()
        (2, True)
        >>> chunk_workers(2, "cuda")
        1
    """
    if requested is not None and requested < 1:
        raise ValueError(f"chunk_threads must be a positive number of threads, got {requested}")
    if torch.device(device).type != "cpu":
        return 1
    return torch.get_num_threads() if requested is None else requested


def map_in_threads(work: Callable[[Item], Result], items: Sequence[Item],
                   workers: int) -> Iterator[Result]:
    """``work(item)`` of each item, in item order, as they are ready: on ``workers`` threads with
    one intra-op thread each (each thread takes the next item when it is free, so uneven chunks
    balance), or here one after another when ``workers`` is 1. The process's intra-op thread
    count is restored once the results are consumed.
    """
    if workers == 1:
        yield from (work(item) for item in items)
        return
    threads_before = torch.get_num_threads()
    try:
        yield from _pool(workers).map(work, items)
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


def add_gradients(parameters: Sequence[Tensor], gradients: Sequence[Tensor | None]) -> None:
    """Add ``gradients[i]`` (None where the loss does not reach parameter ``i``) to
    ``parameters[i].grad``, as ``backward()`` would."""
    for parameter, gradient in zip(parameters, gradients):
        if gradient is not None:
            parameter.grad = gradient if parameter.grad is None else parameter.grad + gradient

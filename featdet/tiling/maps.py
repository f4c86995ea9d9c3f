"""Map functions for :mod:`featdet.tiling`: how tiles run (a process pool, a Dask cluster).

``map_tiles(fn, tasks) -> results``: ``fn`` applied to every task (an iterable, possibly
lazy), results in task order. The builtin ``map`` runs them in process, one at a time.
"""

from __future__ import annotations

import os
from typing import Any, Callable, Iterable

MapTiles = Callable[[Callable[[Any], Any], Iterable[Any]], Iterable[Any]]


def process_map(workers: int | None = None) -> MapTiles:
    """A map function over a local process pool of ``workers`` (default: the CPU count).

    Each worker runs its kernels on ``cpu_count // workers`` threads, so the pool does
    not oversubscribe the cores. One worker: tiles run in this process, one at a time.
    Results come in task order, lazily (a generator), as do the tasks taken.
    """

    def _map(fn, tasks):
        n = workers or os.cpu_count() or 1
        if n <= 1:
            yield from map(fn, tasks)
            return
        import multiprocessing
        from collections import deque
        from concurrent.futures import ProcessPoolExecutor

        threads = max(1, (os.cpu_count() or 1) // n)
        # spawn: the parent's OpenMP/TBB threads (Numba's kernels) must not be forked.
        ctx = multiprocessing.get_context("spawn")
        with ProcessPoolExecutor(n, mp_context=ctx, initializer=_init_worker, initargs=(threads,)) as pool:
            # At most 2 tiles per worker submitted (pickled) at a time: the parent's memory
            # holds the tiles in flight, not all of them.
            pending = deque()
            for task in tasks:
                pending.append(pool.submit(fn, task))
                if len(pending) >= 2 * n:
                    yield pending.popleft().result()
            while pending:
                yield pending.popleft().result()

    return _map


def dask_map(client, in_flight: int | None = None, exclude: tuple[str, ...] = ()) -> MapTiles:
    """A map function running the tiles as tasks of a Dask ``distributed.Client``.

    Each task (a tile's points) is scattered to a worker first, round robin, so that it
    travels worker to worker rather than inside the task graph and the tiles spread over
    the cluster; then its tile runs there (``pure=False``: a tile rerun with a wider halo
    is a new task). Lazy, like :func:`process_map`: at most ``in_flight`` tiles (default:
    twice the workers) are scattered or running at a time and the results come in task
    order as they are taken, so the caller holds a few tiles, not all of them, and may
    stop between tiles (closing the generator cancels the tiles in flight).

    ``exclude``: workers (addresses) that run no tile while others exist, e.g. the worker
    of the task that calls this (it holds the whole cloud's arrays: a tile beside them
    would double its peak). The tiles are then restricted to the other workers of the
    moment they are submitted.
    """

    def _map(fn, tasks):
        from collections import deque

        pending: deque = deque()
        try:
            for i, task in enumerate(tasks):
                workers = sorted(client.scheduler_info()["workers"])
                others = [w for w in workers if w not in exclude]
                use = others or workers or [None]
                limit = in_flight or 2 * len(use)
                w = use[i % len(use)]
                data = client.scatter(task, workers=None if w is None else [w])
                pending.append((client.submit(fn, data, pure=False, workers=others or None), data))
                del task, data
                if len(pending) >= limit:
                    fut, _ = pending.popleft()
                    yield fut.result()
            while pending:
                fut, _ = pending.popleft()
                yield fut.result()
        finally:
            for fut, data in pending:  # stopped early (cancelled, a tile failed)
                fut.cancel()
                data.cancel()

    return _map


def _init_worker(threads: int) -> None:
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
    from .. import _backend

    if _backend.use_numba():
        import numba

        numba.set_num_threads(max(1, min(threads, numba.config.NUMBA_NUM_THREADS)))

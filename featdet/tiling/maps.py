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


#: The Dask worker resource a tile task reserves (``dask worker --resources MEMORY=<bytes>``).
MEMORY = "MEMORY"


def dask_map(client, in_flight: int | None = None, exclude: tuple[str, ...] = (),
             memory: Callable[[Any], float | None] | None = None,
             reserved: dict[str, float] | None = None) -> MapTiles:
    """A map function running the tiles as tasks of a Dask ``distributed.Client``.

    Each task (a tile's points) is scattered to a worker first, round robin, so that it
    travels worker to worker rather than inside the task graph and the tiles spread over
    the cluster; then its tile runs there (``pure=False``: a tile rerun with a wider halo
    is a new task). Lazy, like :func:`process_map`: at most ``in_flight`` tiles (default:
    twice the workers) are scattered or running at a time and the results come in task
    order as they are taken, so the caller holds a few tiles, not all of them, and may
    stop between tiles (closing the generator cancels the tiles in flight).

    ``memory(task)``: the bytes a tile's run needs (None: no reservation). When the workers
    declare the resource ``MEMORY``, each tile task reserves that much of it, so Dask's
    scheduler runs a tile only where it fits beside what else runs there; ``reserved``
    (worker address -> bytes) is what a worker holds for the whole map, e.g. the calling
    job's own reservation on its worker (a seceded task keeps its resources). The tiles go
    to the workers whose declared ``MEMORY`` less ``reserved`` holds one
    (:class:`~featdet.errors.TileMemoryError` if none does: the task would never run), the
    calling job's worker included.

    ``exclude``: workers (addresses) that run no tile while others exist, when there is
    no reservation (no ``memory``, or the workers declare no ``MEMORY``), e.g. the worker
    of the task that calls this (it holds the whole cloud's arrays: a tile beside them,
    unaccounted, would double its peak). The tiles are then restricted to the other
    workers of the moment they are submitted.
    """

    def _map(fn, tasks):
        from collections import deque

        pending: deque = deque()
        try:
            for i, task in enumerate(tasks):
                info = client.scheduler_info()["workers"]
                workers = sorted(info)
                need = memory(task) if memory is not None else None
                use, resources = _placement(info, workers, need, exclude, reserved or {})
                limit = in_flight or 2 * len(use)
                w = use[i % len(use)] if use else None
                data = client.scatter(task, workers=None if w is None else [w])
                pending.append((client.submit(fn, data, pure=False, workers=use or None, resources=resources),
                                data))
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


def _placement(info: dict, workers: list[str], need: float | None, exclude, reserved: dict[str, float]):
    """(the workers a tile may run on, its Dask resources) for :func:`dask_map`."""
    declared = {w: float(info[w].get("resources", {})[MEMORY]) for w in workers
                if MEMORY in (info[w].get("resources") or {})}
    if need is None or not declared:
        others = [w for w in workers if w not in exclude]
        return others or workers, None
    room = {w: m - float(reserved.get(w, 0.0)) for w, m in declared.items()}
    use = [w for w in workers if room.get(w, -1.0) >= need]
    if not use:
        from ..errors import TileMemoryError

        raise TileMemoryError(
            f"A tile needs about {need / 1e6:,.0f} MB of memory, more than any Dask worker has room for "
            f"(its MEMORY resource less what it holds: at most {max(room.values()) / 1e6:,.0f} MB); "
            "use smaller tiles (tile_points) or workers with more memory.")
    return use, {MEMORY: max(float(need), 1.0)}


def _init_worker(threads: int) -> None:
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
    from .. import _backend

    if _backend.use_numba():
        import numba

        numba.set_num_threads(max(1, min(threads, numba.config.NUMBA_NUM_THREADS)))


_LIBC: Any = None


def release_memory() -> None:
    """Give the C heap's free pages back to the system (glibc ``malloc_trim``; a no-op elsewhere).

    The caller of a tiled run receives many tile-sized arrays (a few MB to tens of MB
    each) and frees them once copied; glibc serves such sizes from its heap, whose free
    space it keeps (fragmented, it cannot shrink the heap's top), so the process's
    resident memory would keep the freed tiles' bytes (~0.3-0.7 GB at 20M points).
    """
    global _LIBC
    if _LIBC is None:
        try:
            import ctypes

            _LIBC = ctypes.CDLL("libc.so.6")
            _LIBC.malloc_trim.argtypes = [ctypes.c_size_t]
        except (OSError, AttributeError):
            _LIBC = False
    if _LIBC:
        _LIBC.malloc_trim(0)


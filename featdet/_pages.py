"""Page size of NumPy's large arrays while featdet works (memory first touch).

NumPy asks the kernel for transparent huge pages (``madvise(MADV_HUGEPAGE)``) on every
array of 4 MiB or more. Where THP is ``madvise`` (the usual default), each first touch
of such an array then allocates 2 MiB pages, with direct compaction when free memory
is fragmented, and on a VM whose free memory is handed back to the host (free page
reporting) from blocks the host must back again. On the benchmark machine (2-core
VM, docs/benchmarks.md) a fresh 1 GiB ``np.ones`` took 5.2-7.0 s of system time with
huge pages against 0.37-0.40 s with 4 KiB pages; a 10M-point detection spent 17.7 s
in the kernel against 10.0 s without. The kernels' own arrays (Numba's allocator) never
asked for huge pages.

:func:`small_pages` turns NumPy's request off for the block it wraps (``detect``, the
CLI's read-detect-write) and restores it after. ``FEATDET_HUGE_PAGES=1`` keeps NumPy's
default (machines where huge pages come cheap and TLB misses dominate).
"""

from __future__ import annotations

import contextlib
import os

import numpy as np

ENV_VAR = "FEATDET_HUGE_PAGES"


def _setter():
    """NumPy's ``_set_madvise_hugepage`` (returns the previous setting), or None."""
    core = getattr(np, "_core", None) or getattr(np, "core", None)
    return getattr(getattr(core, "multiarray", None), "_set_madvise_hugepage", None)


def huge_pages_wanted() -> bool:
    """Whether ``FEATDET_HUGE_PAGES`` asks to keep NumPy's huge pages."""
    return os.environ.get(ENV_VAR, "").strip().lower() not in ("", "0", "false", "no")


@contextlib.contextmanager
def small_pages():
    """NumPy arrays allocated inside the block are not madvised to huge pages (results
    unchanged: only how the kernel backs the memory). The setting is process-wide: blocks
    overlapping in several threads may leave it off after the last one ends (a hint to
    the kernel only)."""
    setter = _setter()
    if setter is None or huge_pages_wanted():
        yield
        return
    previous = setter(False)
    try:
        yield
    finally:
        setter(previous)

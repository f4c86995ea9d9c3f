"""In-place sorts of short key runs inside kernels (no allocation): the radius balls' sorted rows and the splitting's azimuth sweep."""

from __future__ import annotations

from numba import njit

from ._jit import _JIT


@njit(inline="always", **_JIT)
def _insertion_pairs(keys, vals, lo, hi, gap):
    for i in range(lo + gap, hi):
        k = keys[i]
        v = vals[i]
        j = i
        while j >= lo + gap and keys[j - gap] > k:
            keys[j] = keys[j - gap]
            vals[j] = vals[j - gap]
            j -= gap
        keys[j] = k
        vals[j] = v


@njit(inline="always", **_JIT)
def _sort_pairs(keys, vals, n):
    """Sort keys[:n] ascending in place, permuting vals alike (not stable).

    Insertion sort for short rows, Shell sort (gaps 1, 4, 10, 23, 53, ... ~x2.25) for
    long ones: no allocation.
    """
    if n > 24:
        gap = 1
        while gap * 9 // 4 + 1 < n // 2:
            gap = gap * 9 // 4 + 1
        while gap > 1:
            _insertion_pairs(keys, vals, 0, n, gap)
            gap = (gap * 4) // 9
    _insertion_pairs(keys, vals, 0, n, 1)


@njit(inline="always", **_JIT)
def _sort_keys(keys, n):
    """Sort keys[:n] ascending in place (insertion sort; Shell sort when long)."""
    gap = 1
    if n > 24:
        while gap * 9 // 4 + 1 < n // 2:
            gap = gap * 9 // 4 + 1
    while True:
        for i in range(gap, n):
            k = keys[i]
            j = i
            while j >= gap and keys[j - gap] > k:
                keys[j] = keys[j - gap]
                j -= gap
            keys[j] = k
        if gap == 1:
            break
        gap = max(1, (gap * 4) // 9)

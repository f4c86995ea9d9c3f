"""Sorts: in-place sorts of short key runs inside kernels (no allocation: the radius balls'
sorted rows and the splitting's azimuth sweep), and the stable argsort of a grid's cell
keys (LSD radix) with the parallel row gather that applies such an order."""

from __future__ import annotations

import numpy as np
from numba import prange

from ._jit import _JIT, _PJIT, njit

#: Keys below which :func:`stable_argsort` leaves the sort to NumPy (its timsort is as
#: fast there, and the radix kernel is then never loaded: start-up time).
RADIX_MIN = 500_000


def stable_argsort(keys: np.ndarray, with_keys: bool = False):
    """``np.argsort(keys, kind="stable")`` of int64 ``keys`` (the same permutation: a stable
    sort has one result); from RADIX_MIN non-negative keys by :func:`_radix_argsort`.
    ``with_keys``: also ``keys[order]`` (a by-product of the radix sort: no gather)."""
    keys = np.ascontiguousarray(keys, dtype=np.int64)
    if keys.size < RADIX_MIN or keys.min() < 0:
        order = np.argsort(keys, kind="stable")
        return (order, keys[order]) if with_keys else order
    order, skeys = _radix_argsort(keys)
    return (order, skeys) if with_keys else order


def take_rows(a: np.ndarray, perm: np.ndarray) -> np.ndarray:
    """``a[perm]`` of an (N, 3) float64 array, gathered in parallel from RADIX_MIN rows
    (NumPy's fancy indexing of rows runs at ~0.13 us a row on one core)."""
    if (a.ndim != 2 or a.shape[1] != 3 or a.dtype != np.float64 or not a.flags.c_contiguous
            or perm.size < RADIX_MIN):
        return a[perm]
    return _take_rows(a, np.ascontiguousarray(perm, dtype=np.int64))


@njit(**_JIT)
def _radix_argsort(keys):
    """Stable argsort of non-negative int64 keys by LSD radix sort (digits of <= 11 bits,
    as many passes as the largest key needs; the identity when already sorted), and the
    sorted keys."""
    n = keys.size
    mx = np.int64(0)
    ordered = True
    for i in range(n):
        v = keys[i]
        if v > mx:
            mx = v
        if i > 0 and v < keys[i - 1]:
            ordered = False
    if ordered:
        return np.arange(n), keys
    bits = 0
    while bits < 63 and (mx >> bits) > 0:
        bits += 1
    passes = max(1, (bits + 10) // 11)
    width = (bits + passes - 1) // passes
    nb = 1 << width
    mask = np.int64(nb - 1)
    ka = np.empty(n, dtype=np.int64)
    ia = np.empty(n, dtype=np.int64)
    kb = np.empty(n if passes > 1 else 0, dtype=np.int64)
    ib = np.empty(n if passes > 1 else 0, dtype=np.int64)
    count = np.empty(nb, dtype=np.int64)
    for p in range(passes):
        shift = p * width
        count[:] = 0
        src = keys if p == 0 else (ka if p % 2 == 1 else kb)
        for i in range(n):
            count[(src[i] >> shift) & mask] += 1
        acc = 0
        for d in range(nb):
            c = count[d]
            count[d] = acc
            acc += c
        if p == 0:
            for i in range(n):
                d = (keys[i] >> shift) & mask
                pos = count[d]
                count[d] = pos + 1
                ka[pos] = keys[i]
                ia[pos] = i
        elif p % 2 == 1:
            for i in range(n):
                d = (ka[i] >> shift) & mask
                pos = count[d]
                count[d] = pos + 1
                kb[pos] = ka[i]
                ib[pos] = ia[i]
        else:
            for i in range(n):
                d = (kb[i] >> shift) & mask
                pos = count[d]
                count[d] = pos + 1
                ka[pos] = kb[i]
                ia[pos] = ib[i]
    return (ia, ka) if passes % 2 == 1 else (ib, kb)


@njit(**_PJIT)
def _take_rows(a, perm):
    out = np.empty((perm.size, 3))
    for i in prange(perm.size):
        j = perm[i]
        out[i, 0] = a[j, 0]
        out[i, 1] = a[j, 1]
        out[i, 2] = a[j, 2]
    return out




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

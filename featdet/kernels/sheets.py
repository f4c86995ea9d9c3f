"""Thin walls (behind featdet.levers.sheets.sheet_split and own_face_mask): the two-group
split of each k-NN patch's heights and the own-face entries of the radius balls,
one point per iteration with no temporaries (the NumPy path gathers (C, k, 3)
blocks and sorts, sums and eigen-decomposes them in several passes).
"""

from __future__ import annotations

import math

import numpy as np
from numba import prange

from ._jit import _JIT, _PJIT, njit
from .eigen import _min_eig3


@njit(inline="always", **_JIT)
def _pca_normal(nb, weight, m, a, v):
    """Normal (smallest-eigenvalue eigenvector) of the first ``m`` rows of ``nb``
    (k, 3), weighted by ``weight`` (k,) (0/1: a subset), as featdet.levers.sheets._pca_normal."""
    sw = 0.0
    for t in range(m):
        sw += weight[t]
    cx = cy = cz = 0.0
    for t in range(m):
        w = weight[t] / sw
        cx += w * nb[t, 0]
        cy += w * nb[t, 1]
        cz += w * nb[t, 2]
    c00 = c01 = c02 = c11 = c12 = c22 = 0.0
    for t in range(m):
        w = weight[t]
        dx, dy, dz = nb[t, 0] - cx, nb[t, 1] - cy, nb[t, 2] - cz
        c00 += w * dx * dx
        c01 += w * dx * dy
        c02 += w * dx * dz
        c11 += w * dy * dy
        c12 += w * dy * dz
        c22 += w * dz * dz
    a[0, 0], a[0, 1], a[0, 2] = c00, c01, c02
    a[1, 0], a[1, 1], a[1, 2] = c01, c11, c12
    a[2, 0], a[2, 1], a[2, 2] = c02, c12, c22
    _, nx, ny, nz = _min_eig3(a, v)
    return nx, ny, nz


@njit(inline="always", **_JIT)
def _heights(nb, k, nx, ny, nz, h):
    for t in range(k):
        h[t] = nb[t, 0] * nx + nb[t, 1] * ny + nb[t, 2] * nz


@njit(inline="always", **_JIT)
def _best_split(h, k, min_points, hs, cs, cs2):
    """Otsu's two-group split of the heights ``h`` (k,), as featdet.levers.sheets._best_split:
    (eta, gap, cut, own group's variance, other group's variance, total variance)."""
    for t in range(k):  # insertion sort (k ~ 16)
        x = h[t]
        j = t - 1
        while j >= 0 and hs[j] > x:
            hs[j + 1] = hs[j]
            j -= 1
        hs[j + 1] = x
    s = s2 = 0.0
    for t in range(k):
        s += hs[t]
        s2 += hs[t] * hs[t]
        cs[t] = s
        cs2[t] = s2
    mean = s / k
    total = 0.0
    for t in range(k):
        total += (hs[t] - mean) * (hs[t] - mean)
    total /= k
    best = 0
    best_between = -math.inf
    for b in range(k - 1):  # split after m = b + 1 sorted heights
        m = b + 1
        if m < min_points or k - m < min_points:
            between = -1.0  # each group must hold enough points to be a face
        else:
            lo = cs[b] / m
            hi = (s - cs[b]) / (k - m)
            between = (m / k) * (1.0 - m / k) * (hi - lo) ** 2
        if between > best_between:
            best, best_between = b, between
    m = best + 1
    lo = cs[best] / m
    hi = (s - cs[best]) / (k - m)
    eta = best_between / total if total > 0 else 0.0
    cut = 0.5 * (hs[best] + hs[best + 1])
    if 0.0 < cut:  # the own group (that of height 0) is the low one
        cnt, s1, q1 = float(m), cs[best], cs2[best]
    else:
        cnt, s1, q1 = float(k - m), s - cs[best], s2 - cs2[best]
    var_own = max(q1 / cnt - (s1 / cnt) ** 2, 0.0)
    cnt_o, s1_o, q1_o = k - cnt, s - s1, s2 - q1
    var_other = max(q1_o / cnt_o - (s1_o / cnt_o) ** 2, 0.0)
    return eta, hi - lo, cut, var_own, var_other, total


@njit(**_PJIT)
def sheet_split_rows(points, knn, rows, k, spacing, flatness, min_gap, min_points, refits,
                     wall, normal, cut, spread):
    """featdet.levers.sheets.sheet_split of the points ``rows`` (M,) of int64, with ``knn``
    (N, K) of int64, K >= k >= 2; fills wall (N,) bool, normal (N, 3), cut (N,),
    spread (N,) at those rows (the others are left as they are)."""
    n = rows.shape[0]
    nch = min(n, 1024) if n > 0 else 1
    half = k // 2
    for ch in prange(nch):
        nb = np.empty((k, 3))
        ones = np.ones(k)
        own = np.empty(k)
        h = np.empty(k)
        hc = np.empty(k)
        hs = np.empty(k)
        cs = np.empty(k)
        cs2 = np.empty(k)
        a = np.empty((3, 3))
        v = np.empty((3, 3))
        for r in range(ch * n // nch, (ch + 1) * n // nch):
            i = rows[r]
            for t in range(k):
                j = knn[i, t]
                nb[t, 0] = points[j, 0] - points[i, 0]
                nb[t, 1] = points[j, 1] - points[i, 1]
                nb[t, 2] = points[j, 2] - points[i, 2]
            # Candidate frames: the plane of the patch and that of its nearest half; the
            # one whose heights split best is refined.
            nx, ny, nz = _pca_normal(nb, ones, k, a, v)
            _heights(nb, k, nx, ny, nz, h)
            eta, _, c, _, _, _ = _best_split(h, k, min_points, hs, cs, cs2)
            mx, my, mz = _pca_normal(nb, ones, half, a, v)
            _heights(nb, k, mx, my, mz, hc)
            ec, _, cc, _, _, _ = _best_split(hc, k, min_points, hs, cs, cs2)
            if ec > eta:
                nx, ny, nz, c = mx, my, mz, cc
                for t in range(k):
                    h[t] = hc[t]
            for _ in range(refits):  # refit the plane to the own group, split again
                cnt = 0
                for t in range(k):
                    inside = h[t] < c if c > 0 else h[t] >= c
                    own[t] = 1.0 if inside else 0.0
                    if inside:
                        cnt += 1
                if cnt < 3:  # too few to fit a plane: keep the patch's
                    for t in range(k):
                        own[t] = 1.0
                nx, ny, nz = _pca_normal(nb, own, k, a, v)
                _heights(nb, k, nx, ny, nz, h)
                c = _best_split(h, k, min_points, hs, cs, cs2)[2]
            _, gap, c, var_own, var_other, total = _best_split(h, k, min_points, hs, cs, cs2)
            limit = (flatness * gap) ** 2
            ok = gap >= min_gap * spacing and var_own <= limit and var_other <= limit
            wall[i] = ok
            normal[i, 0], normal[i, 1], normal[i, 2] = nx, ny, nz
            cut[i] = c
            spread[i] = math.sqrt(var_own if ok else total)


@njit(**_PJIT)
def own_face_csr(points, indptr, indices, wall, normal, cut, keep):
    """featdet.levers.sheets.own_face_mask: keep[e] = False for the entries of a wall point's
    ball (CSR ``indptr`` int64, ``indices`` int32) off its own face; other entries are
    left as they are."""
    n = indptr.shape[0] - 1
    for i in prange(n):
        if not wall[i]:
            continue
        nx, ny, nz, c = normal[i, 0], normal[i, 1], normal[i, 2], cut[i]
        px, py, pz = points[i, 0], points[i, 1], points[i, 2]
        for e in range(indptr[i], indptr[i + 1]):
            j = indices[e]
            hj = (points[j, 0] - px) * nx + (points[j, 1] - py) * ny + (points[j, 2] - pz) * nz
            keep[e] = hj < c if c > 0 else hj >= c


@njit(**_JIT)
def compact_csr(indptr, indices, keep):
    """featdet.levers.sheets.keep_entries in place: the entries of ``indices`` where
    ``keep`` move to the front, row after row in order, and ``indptr`` becomes the new
    row pointers; returns the entries kept (memory: no second CSR beside the first)."""
    n = indptr.shape[0] - 1
    w = indptr[0]
    lo = indptr[0]
    for i in range(n):
        hi = indptr[i + 1]
        for e in range(lo, hi):
            if keep[e]:
                indices[w] = indices[e]
                w += 1
        indptr[i + 1] = w
        lo = hi
    return w

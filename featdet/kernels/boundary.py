"""Boundary scores from the voting tensors of open r_b balls (behind featdet.boundary)."""

from __future__ import annotations

import numpy as np
from numba import prange

from ._jit import _FM, _JIT, _PJIT, njit
from .eigen import _eigvals3, _jacobi3
from .grid import Grid, _gather_cell, _scan_buffers


@njit(inline="always", **_JIT)
def _boundary_score(a, v):
    """B of Eq. 8 from the tensor ``a``, as featdet.boundary.boundary_scores."""
    t3, t2, t1 = _eigvals3(a[0, 0], a[0, 1], a[0, 2], a[1, 1], a[1, 2], a[2, 2])
    if t1 != t1:  # NaN: nearly repeated eigenvalues
        _jacobi3(a, v)
        t1, t2, t3 = a[0, 0], a[1, 1], a[2, 2]
        if t1 < t2:
            t1, t2 = t2, t1
        if t2 < t3:
            t2, t3 = t3, t2
        if t1 < t2:
            t1, t2 = t2, t1
    t1 = max(t1, 0.0)
    t2 = max(t2, 0.0)
    t3 = max(t3, 0.0)
    total = t1 + t2 + t3
    if t2 > 1e-12 * t1 and total > 0.0:
        return (t1 - t2) / total * (t2 - 2.0 * t3) / t2
    return 0.0


@njit(**_PJIT)
def boundary_scores3(tensors):
    n = tensors.shape[0]
    out = np.empty(n)
    nch = min(n, 256) if n > 0 else 1
    for ch in prange(nch):
        a = np.empty((3, 3))
        v = np.empty((3, 3))
        for i in range(ch * n // nch, (ch + 1) * n // nch):
            for r in range(3):
                for c in range(3):
                    a[r, c] = tensors[i, r, c]
            out[i] = _boundary_score(a, v)
    return out


@njit(inline="always", fastmath={"reassoc", "contract", "nsz"}, **_JIT)
def _exp_neg(t):
    """exp(-t) for t in [0, ~10], relative error < 2e-15: Taylor at t/8, then ^8."""
    y = t * 0.125
    p = 1.0 + y * (-1.0 + y * (0.5 + y * (-1.0 / 6 + y * (1.0 / 24 + y * (-1.0 / 120 + y * (
        1.0 / 720 + y * (-1.0 / 5040 + y * (1.0 / 40320 + y * (-1.0 / 362880 + y * (1.0 / 3628800))))))))))
    p = p * p
    p = p * p
    return p * p


@njit(fastmath=_FM, **_JIT)  # not inlined: keeps fastmath, so the loop is SIMD
def _tensor_sums(bx, by, bz, pop, x, y, z, r2, inv, acc):
    """Branch-free sums over the candidates inside the open ball: count, Σd, Σw, Σw d,
    Σw d dᵀ (d = p_j - p_i, w = exp(-|d|²/r_b²))."""
    cnt = sx = sy = sz = sw = wx = wy = wz = 0.0
    w00 = w01 = w02 = w11 = w12 = w22 = 0.0
    for p in range(pop):
        dx = bx[p] - x
        dy = by[p] - y
        dz = bz[p] - z
        d2 = dx * dx + dy * dy + dz * dz
        inside = 1.0 if d2 < r2 else 0.0
        w = _exp_neg(min(d2 * inv, 16.0)) * inside
        cnt += inside
        sx += inside * dx
        sy += inside * dy
        sz += inside * dz
        sw += w
        wx += w * dx
        wy += w * dy
        wz += w * dz
        w00 += w * dx * dx
        w01 += w * dx * dy
        w02 += w * dx * dz
        w11 += w * dy * dy
        w12 += w * dy * dz
        w22 += w * dz * dz
    acc[0] = cnt
    acc[1] = sx
    acc[2] = sy
    acc[3] = sz
    acc[4] = sw
    acc[5] = wx
    acc[6] = wy
    acc[7] = wz
    acc[8] = w00
    acc[9] = w01
    acc[10] = w02
    acc[11] = w11
    acc[12] = w12
    acc[13] = w22


@njit(**_PJIT)
def boundary_grid(sp, order, ukeys, cstart, dims, rb, want_tensors, tensors, scores):
    """Voting tensors (Eq. 6) over open r_b balls and their scores B (Eq. 8), fused.

    Queries are the sorted points themselves; cells of side >= r_b / 2, so a ball
    lies in the 5x5x5 block around its centre's cell (fewer candidates than 3x3x3
    cells of side r_b: (2.5 r_b)^2 instead of (3 r_b)^2 on a surface); outputs go to
    rows order[a]. The tensor is accumulated relative to p_i in one pass: with
    d = p_j - p_i and m = mean d, T = (Σw d dᵀ - m (Σw d)ᵀ - (Σw d) mᵀ + Σw m mᵀ) / Σw.
    """
    nc = ukeys.size
    nch = min(nc, 1024) if nc > 0 else 1
    r2 = rb * rb
    inv = 1.0 / r2 if r2 > 0 else 0.0
    X, Y, Z = sp[0], sp[1], sp[2]
    for ch in prange(nch):
        offs, rlo, rhi, clo, chi, bx, by, bz, bi = _scan_buffers(dims, 2)
        a = np.empty((3, 3))
        v = np.empty((3, 3))
        acc = np.empty(14)
        for c in range(ch * nc // nch, (ch + 1) * nc // nch):
            pop, bx, by, bz, bi = _gather_cell(c, 2, offs, ukeys, cstart, clo, chi, rlo, rhi, X, Y, Z,
                                               bx, by, bz, bi)
            for i in range(cstart[c], cstart[c + 1]):
                _tensor_sums(bx, by, bz, pop, X[i], Y[i], Z[i], r2, inv, acc)
                cnt, sw = acc[0], acc[4]
                row = order[i]
                if cnt == 0.0 or sw == 0.0:  # r_b = 0: no ball
                    scores[row] = 0.0
                    if want_tensors:
                        tensors[row] = 0.0
                    continue
                mx, my, mz = acc[1] / cnt, acc[2] / cnt, acc[3] / cnt
                wx, wy, wz = acc[5], acc[6], acc[7]
                a[0, 0] = (acc[8] - 2.0 * mx * wx + sw * mx * mx) / sw
                a[1, 1] = (acc[11] - 2.0 * my * wy + sw * my * my) / sw
                a[2, 2] = (acc[13] - 2.0 * mz * wz + sw * mz * mz) / sw
                a[0, 1] = (acc[9] - mx * wy - my * wx + sw * mx * my) / sw
                a[0, 2] = (acc[10] - mx * wz - mz * wx + sw * mx * mz) / sw
                a[1, 2] = (acc[12] - my * wz - mz * wy + sw * my * mz) / sw
                a[1, 0] = a[0, 1]
                a[2, 0] = a[0, 2]
                a[2, 1] = a[1, 2]
                if want_tensors:
                    for r in range(3):
                        for cc in range(3):
                            tensors[row, r, cc] = a[r, cc]
                scores[row] = _boundary_score(a, v)


def boundary(points, radius_b, want_tensors=False):
    """(scores (N,), tensors (N, 3, 3) or None) over open r_b balls; None when the
    grid does not fit the cloud (as :func:`radius_csr`)."""
    points = np.ascontiguousarray(points, dtype=np.float64)
    n = points.shape[0]
    scores = np.empty(n)
    tensors = np.empty((n, 3, 3)) if want_tensors else np.empty((1, 3, 3))
    if n:
        grid = Grid(points, 0.5 * radius_b, pad=3)
        if not grid.fits:
            return None
        boundary_grid(grid.sp, grid.order, grid.ukeys, grid.cstart, grid.dims, float(radius_b),
                      bool(want_tensors), tensors, scores)
    return scores, (tensors if want_tensors else None)

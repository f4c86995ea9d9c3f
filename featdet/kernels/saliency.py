"""Centroid offsets and projections over CSR balls, the weight terms ρ and π, and the
mean offsets of wide balls without storing them (behind featdet.saliency).
"""

from __future__ import annotations

import math

import numpy as np
from numba import prange

from ._jit import _FM, _JIT, _PJIT, njit
from .eigen import _min_eig3
from .grid import Grid, _gather_cell, _scan_buffers


@njit(inline="always", **_JIT)
def _mean_offset(points, indptr, indices, mask, use_mask, i):
    """Mean of p_j - p_i over row i's (masked) entries, and their count (mean 0 if none)."""
    px, py, pz = points[i, 0], points[i, 1], points[i, 2]
    sx = sy = sz = 0.0
    c = 0
    for e in range(indptr[i], indptr[i + 1]):
        if use_mask and not mask[e]:
            continue
        j = indices[e]
        sx += points[j, 0] - px
        sy += points[j, 1] - py
        sz += points[j, 2] - pz
        c += 1
    den = max(c, 1)
    return sx / den, sy / den, sz / den, c


@njit(**_PJIT)
def centroid_offsets_csr(points, indptr, indices, mask, use_mask, off, counts):
    n = indptr.size - 1
    for i in prange(n):
        off[i, 0], off[i, 1], off[i, 2], counts[i] = _mean_offset(points, indptr, indices, mask, use_mask, i)


@njit(**_PJIT)
def centroid_projection_csr(points, normals, indptr, indices, mask, use_mask, out):
    n = indptr.size - 1
    for i in prange(n):
        ox, oy, oz, _ = _mean_offset(points, indptr, indices, mask, use_mask, i)
        out[i] = abs(ox * normals[i, 0] + oy * normals[i, 1] + oz * normals[i, 2])


@njit(**_PJIT)
def weight_terms_csr(points, normals, indptr, indices, kmax, rho, pi):
    n = indptr.size - 1
    nch = min(n, 1024) if n > 0 else 1
    for ch in prange(nch):
        th = np.empty(max(kmax, 1))
        d = np.empty((max(kmax, 1), 3))
        a = np.empty((3, 3))
        v = np.empty((3, 3))
        for i in range(ch * n // nch, (ch + 1) * n // nch):
            s0 = indptr[i]
            cnt = indptr[i + 1] - s0
            if cnt == 0:
                rho[i] = np.nan
                pi[i] = np.nan
                continue
            nix, niy, niz = normals[i, 0], normals[i, 1], normals[i, 2]
            px, py, pz = points[i, 0], points[i, 1], points[i, 2]
            st = 0.0
            sx = sy = sz = 0.0
            for t in range(cnt):
                j = indices[s0 + t]
                c = normals[j, 0] * nix + normals[j, 1] * niy + normals[j, 2] * niz
                c = min(max(c, -1.0), 1.0)
                th[t] = math.acos(c)
                st += th[t]
                dx = points[j, 0] - px
                dy = points[j, 1] - py
                dz = points[j, 2] - pz
                d[t, 0] = dx
                d[t, 1] = dy
                d[t, 2] = dz
                sx += dx
                sy += dy
                sz += dz
            mt = st / cnt
            mx, my, mz = sx / cnt, sy / cnt, sz / cnt
            vt = 0.0
            c00 = c01 = c02 = c11 = c12 = c22 = 0.0
            for t in range(cnt):
                e = th[t] - mt
                vt += e * e
                dx = d[t, 0] - mx
                dy = d[t, 1] - my
                dz = d[t, 2] - mz
                d[t, 0] = dx
                d[t, 1] = dy
                d[t, 2] = dz
                c00 += dx * dx
                c01 += dx * dy
                c02 += dx * dz
                c11 += dy * dy
                c12 += dy * dz
                c22 += dz * dz
            rho[i] = math.sqrt(vt / cnt)
            a[0, 0], a[0, 1], a[0, 2] = c00 / cnt, c01 / cnt, c02 / cnt
            a[1, 0], a[1, 1], a[1, 2] = c01 / cnt, c11 / cnt, c12 / cnt
            a[2, 0], a[2, 1], a[2, 2] = c02 / cnt, c12 / cnt, c22 / cnt
            _, qx, qy, qz = _min_eig3(a, v)
            sd = 0.0
            for t in range(cnt):
                th[t] = abs(d[t, 0] * qx + d[t, 1] * qy + d[t, 2] * qz)
                sd += th[t]
            md = sd / cnt
            vd = 0.0
            for t in range(cnt):
                e = th[t] - md
                vd += e * e
            pi[i] = math.sqrt(vd / cnt)


@njit(fastmath=_FM, **_JIT)  # not inlined: keeps fastmath, so the loop is SIMD
def _offset_sums(bx, by, bz, pop, x, y, z, r2, acc):
    """Branch-free count and Σd over the candidates inside the open ball (d = p_j - p_i)."""
    cnt = sx = sy = sz = 0.0
    for p in range(pop):
        dx = bx[p] - x
        dy = by[p] - y
        dz = bz[p] - z
        inside = 1.0 if dx * dx + dy * dy + dz * dz < r2 else 0.0
        cnt += inside
        sx += inside * dx
        sy += inside * dy
        sz += inside * dz
    acc[0] = cnt
    acc[1] = sx
    acc[2] = sy
    acc[3] = sz


@njit(**_PJIT)
def ball_offsets_grid(sp, order, ukeys, cstart, dims, r, out):
    """Mean offset c_i - p_i of each open r ball, without storing the balls.

    The scan of :func:`boundary_grid` (cells of side >= r / 2, the 5x5x5 block around a
    point's cell) with plain sums; outputs go to rows order[a]. A ball with no point
    (r = 0) gives 0.
    """
    nc = ukeys.size
    nch = min(nc, 1024) if nc > 0 else 1
    r2 = r * r
    X, Y, Z = sp[0], sp[1], sp[2]
    for ch in prange(nch):
        offs, rlo, rhi, clo, chi, bx, by, bz, bi = _scan_buffers(dims, 2)
        acc = np.empty(4)
        for c in range(ch * nc // nch, (ch + 1) * nc // nch):
            pop, bx, by, bz, bi = _gather_cell(c, 2, offs, ukeys, cstart, clo, chi, rlo, rhi, X, Y, Z,
                                               bx, by, bz, bi)
            for i in range(cstart[c], cstart[c + 1]):
                _offset_sums(bx, by, bz, pop, X[i], Y[i], Z[i], r2, acc)
                row = order[i]
                cnt = acc[0]
                if cnt == 0.0:
                    out[row, 0] = out[row, 1] = out[row, 2] = 0.0
                else:
                    out[row, 0] = acc[1] / cnt
                    out[row, 1] = acc[2] / cnt
                    out[row, 2] = acc[3] / cnt


def ball_offsets(points, radius):
    """Mean offsets (N, 3) of the open ``radius`` balls (the point itself included); None
    when the grid does not fit the cloud (as :func:`radius_csr`)."""
    points = np.ascontiguousarray(points, dtype=np.float64)
    out = np.empty((points.shape[0], 3))
    if points.shape[0]:
        grid = Grid(points, 0.5 * radius, pad=3)
        if not grid.fits:
            return None
        ball_offsets_grid(grid.sp, grid.order, grid.ukeys, grid.cstart, grid.dims, float(radius), out)
    return out

"""PCA of kNN rows (normals, local planes, plane residuals) and the MST orientation of
normals (behind featdet.normals, featdet.levers.denoise and featdet.levers.adaptive).

Orientation: Borůvka's MST directly on the kNN rows, in parallel over row blocks; the
signs follow from the parities the union-find keeps while it merges (no tree, no BFS).
"""

from __future__ import annotations

import math

import numpy as np
from numba import get_num_threads, prange

from ._jit import _JIT, _PJIT, njit
from .eigen import _min_eig3
from .grid import id_dtype, ids

_EDGE_EPS = 1e-9  # as featdet.normals


@njit(inline="always", **_JIT)
def _row_offsets(points, nbr, i, k, e):
    """e[:, t] = p_j - p_i for row ``i``'s first ``k`` neighbours j (read once per row)."""
    px, py, pz = points[i, 0], points[i, 1], points[i, 2]
    for t in range(k):
        j = nbr[i, t]
        e[0, t] = points[j, 0] - px
        e[1, t] = points[j, 1] - py
        e[2, t] = points[j, 2] - pz


@njit(inline="always", **_JIT)
def _offsets_covariance(e, k, a):
    """Centroid (mx, my, mz) of the first ``k`` offsets (relative to p_i: precise far
    from the origin), and their scatter (k x covariance) into ``a``."""
    sx = sy = sz = 0.0
    for t in range(k):
        sx += e[0, t]
        sy += e[1, t]
        sz += e[2, t]
    mx, my, mz = sx / k, sy / k, sz / k
    c00 = c01 = c02 = c11 = c12 = c22 = 0.0
    for t in range(k):
        dx = e[0, t] - mx
        dy = e[1, t] - my
        dz = e[2, t] - mz
        c00 += dx * dx
        c01 += dx * dy
        c02 += dx * dz
        c11 += dy * dy
        c12 += dy * dz
        c22 += dz * dz
    a[0, 0], a[0, 1], a[0, 2] = c00, c01, c02
    a[1, 0], a[1, 1], a[1, 2] = c01, c11, c12
    a[2, 0], a[2, 1], a[2, 2] = c02, c12, c22
    return mx, my, mz


@njit(**_PJIT)
def knn_pca(points, nbr, k, cen, nrm, lmin, want_cen, want_nrm, want_lmin):
    """PCA of the first ``k`` neighbours of each row of ``nbr``.

    Fills (when wanted) cen[i] = their centroid, nrm[i] = the unit eigenvector of the
    smallest eigenvalue of their covariance (sign arbitrary), lmin[i] = that
    eigenvalue of the covariance divided by k (a squared length, >= 0 up to
    round-off). Sums are taken relative to p_i (precise far from the origin).
    """
    n = nbr.shape[0]
    nch = min(n, 1024) if n > 0 else 1
    for ch in prange(nch):
        a = np.empty((3, 3))
        v = np.empty((3, 3))
        e = np.empty((3, max(k, 1)))
        for i in range(ch * n // nch, (ch + 1) * n // nch):
            _row_offsets(points, nbr, i, k, e)
            mx, my, mz = _offsets_covariance(e, k, a)
            if want_cen:
                cen[i, 0] = points[i, 0] + mx
                cen[i, 1] = points[i, 1] + my
                cen[i, 2] = points[i, 2] + mz
            lam, nx, ny, nz = _min_eig3(a, v)
            if want_lmin:
                lmin[i] = lam / k
            if want_nrm:
                nrm[i, 0] = nx
                nrm[i, 1] = ny
                nrm[i, 2] = nz


@njit(**_PJIT)
def knn_lmin_pair(points, nbr, ka, kb, la, lb):
    """knn_pca's lmin for the first ``ka`` and the first ``kb`` neighbours of each row,
    in one pass over the rows (each value equals knn_pca's, bit for bit: the row's
    offsets are read once for both)."""
    n = nbr.shape[0]
    nch = min(n, 1024) if n > 0 else 1
    km = max(ka, kb)
    for ch in prange(nch):
        a = np.empty((3, 3))
        v = np.empty((3, 3))
        e = np.empty((3, max(km, 1)))
        for i in range(ch * n // nch, (ch + 1) * n // nch):
            _row_offsets(points, nbr, i, km, e)
            _offsets_covariance(e, ka, a)
            la[i] = _min_eig3(a, v)[0] / ka
            _offsets_covariance(e, kb, a)
            lb[i] = _min_eig3(a, v)[0] / kb


@njit(**_PJIT)
def column_distances(points, nbr, col, out):
    """out[i] = ||points[nbr[i, col]] - points[i]||, summed as NumPy's norm over axis 1
    ((dx² + dy²) + dz², no fused multiply-add): the same values, bit for bit."""
    for i in prange(nbr.shape[0]):
        j = nbr[i, col]
        dx = points[j, 0] - points[i, 0]
        dy = points[j, 1] - points[i, 1]
        dz = points[j, 2] - points[i, 2]
        out[i] = math.sqrt((dx * dx + dy * dy) + dz * dz)
    return out


@njit(**_PJIT)
def two_scale_sig2(ra, rb, ka, kb, g, wall, spread, has_face, out):
    """featdet.levers.adaptive.two_scale_variances from the residuals ra, rb: the same
    operations in the same order element by element (no fused multiply-add), so the
    same values, without NumPy's eight (N,) temporaries."""
    den = kb * kb - g * ka * ka
    kk = ka * ka
    for i in prange(ra.size):
        ra2 = ra[i] * ra[i]
        rb2 = rb[i] * rb[i]
        b2 = (rb2 - g * ra2) / den
        s = min(max(ra2 - kk * b2, 0.0), ra2)
        if has_face and wall[i]:
            s = min(spread[i] * spread[i], s)
        out[i] = s
    return out


_NONE2 = np.empty((1, 3))


_NONE1 = np.empty(1)


def _pca_args(points, nbr, k):
    points = np.ascontiguousarray(points, dtype=np.float64)
    nbr = ids(nbr)
    if nbr.ndim != 2 or nbr.shape[0] != points.shape[0]:
        raise ValueError(f"neighbours must have shape ({points.shape[0]}, k), got {nbr.shape}")
    k = nbr.shape[1] if k is None else min(int(k), nbr.shape[1])
    return points, nbr, k


def pca_normals(points, nbr):
    """featdet.normals.covariance_normals."""
    points, nbr, k = _pca_args(points, nbr, None)
    out = np.empty((points.shape[0], 3))
    if k:
        knn_pca(points, nbr, k, _NONE2, out, _NONE1, False, True, False)
    return out


def local_planes(points, nbr):
    """Centroids and unit PCA normals of the kNN rows (featdet.levers.denoise.local_planes)."""
    points, nbr, k = _pca_args(points, nbr, None)
    cen = np.empty((points.shape[0], 3))
    nrm = np.empty((points.shape[0], 3))
    if k:
        knn_pca(points, nbr, k, cen, nrm, _NONE1, True, True, False)
    return cen, nrm


def plane_residuals(points, nbr, k):
    """sqrt of the smallest covariance eigenvalue of the first k neighbours
    (featdet.levers.adaptive.plane_residuals)."""
    points, nbr, k = _pca_args(points, nbr, k)
    lmin = np.empty(points.shape[0])
    if k:
        knn_pca(points, nbr, k, _NONE2, _NONE2, lmin, False, False, True)
    return np.sqrt(np.maximum(lmin, 0.0))


def plane_residual_pair(points, nbr, ka, kb):
    """:func:`plane_residuals` for ``ka`` and for ``kb`` neighbours, in one pass."""
    points, nbr, ka = _pca_args(points, nbr, ka)
    kb = min(int(kb), nbr.shape[1])
    la = np.empty(points.shape[0])
    lb = np.empty(points.shape[0])
    if ka and kb:
        knn_lmin_pair(points, nbr, ka, kb, la, lb)
    else:  # no neighbours: as plane_residuals
        return plane_residuals(points, nbr, ka), plane_residuals(points, nbr, kb)
    return np.sqrt(np.maximum(la, 0.0)), np.sqrt(np.maximum(lb, 0.0))


def rows_plane_residuals(points, nbr, k):
    """:func:`plane_residuals` of any M neighbourhoods ``nbr`` (M, K) of ``points``,
    e.g. those of a sample of the points; each is summed relative to its first entry
    (normally its own point), which knn_pca takes as row i's point: they come first."""
    points = np.ascontiguousarray(points, dtype=np.float64)
    nbr = np.ascontiguousarray(nbr, dtype=np.int64)
    m, width = nbr.shape
    k = min(int(k), width)
    lmin = np.empty(m)
    step = 8192  # rows per gathered block: a few MB whatever M
    for s in range(0, m if k else 0, step):
        part = nbr[s : s + step]
        c = part.shape[0]
        local = np.concatenate([points[part[:, 0]], points[part].reshape(-1, 3)])
        idx = (c + np.arange(c * width, dtype=np.int64)).reshape(c, width)
        knn_pca(local, idx, k, _NONE2, _NONE2, lmin[s : s + c], False, False, True)
    return np.sqrt(np.maximum(lmin, 0.0))


@njit(inline="always", **_JIT)
def _find_parity(uf, pu, x):
    """The root of ``x`` in the union-find forest ``uf`` and the parity of ``x`` relative
    to it, with path halving; pu[x] is x's parity relative to uf[x] (kept right as the
    paths shorten). A parity is odd when the signs of the two normals differ along the
    tree path between them."""
    par = 0
    while uf[x] != x:
        p = uf[x]
        if uf[p] != p:
            pu[x] ^= pu[p]
            uf[x] = uf[p]
        par ^= pu[x]
        x = uf[x]
    return x, par


@njit(inline="always", **_JIT)
def _edge_better(cost, key, bc, bk):
    """(cost, key) < (bc, bk): edges ordered by cost, then by (min id, max id)."""
    return cost < bc or (cost == bc and key < bk)


_NO_EDGE = np.int64(2**62)


def mst_orient_signs(points, normals, nbr, overwrite=False):
    """Signs (+1/-1) orienting ``normals`` by MST propagation (see _mst_orient_signs).

    ``overwrite``: ``nbr`` (C-contiguous, of :func:`id_dtype`) may be reordered within
    its rows (each row keeps its entries) instead of copied: the caller has no further
    use for it (memory: the copy is 4 bytes per neighbour).
    """
    points = np.ascontiguousarray(points, dtype=np.float64)
    normals = np.ascontiguousarray(normals, dtype=np.float64)
    n = nbr.shape[0]
    dtype = id_dtype(n)
    if not (overwrite and nbr.dtype == dtype and nbr.flags.c_contiguous and nbr.flags.writeable):
        nbr = np.array(nbr, dtype=dtype, order="C")  # the kernel reorders the rows
    return _mst_orient_signs(points, normals, nbr, max(1, min(get_num_threads(), 4)))


@njit(**_PJIT)
def _mst_orient_signs(points, normals, nb, nblk):
    """Signs (+1/-1) orienting ``normals`` by MST propagation, as normals.orient_mst.

    Borůvka over the symmetric kNN graph with cost 1 - |n_i.n_j| + eps, edges ordered
    by (cost, min id, max id), so the tree is unique; one seed per component (its
    highest point, lowest id on ties; its normal made z >= 0).

    Each round scans the edges still leaving their component, in parallel over row
    blocks; every block keeps its own best edge per component (an edge (i, j) is a
    candidate of both components), merged after the scan. Edges found inside a
    component are swapped out of their row (of ``nb``, reordered in place) for good
    (components only merge). Only the components' roots are reset and merged: a round
    costs O(roots) besides its edges, and roots shrink several-fold per round.

    Signs without the tree: the propagation flips a child whose normal has a negative
    dot product with its parent's, so a point's sign is its seed's times (-1) to the
    number of such "flip" edges on the tree path between them, a parity. The union-find
    keeps it: par[v] = parity of v relative to its component label comp[v], pu[r] =
    parity of a label r relative to uf[r]; a tree edge (u, w) linking root ru under rw
    gets pu[ru] = parity(u -> ru) ^ flip(u, w) ^ parity(w -> rw). Every point's sign is
    then one parallel pass; the BFS over the tree it replaces ran on one core.
    """
    n, k = nb.shape
    uf = np.empty(n, dtype=nb.dtype)  # ids: int32 below 2**31 points (memory)
    comp = np.empty(n, dtype=nb.dtype)
    pu = np.zeros(n, dtype=np.uint8)
    par = np.zeros(n, dtype=np.uint8)
    act = np.zeros(n, dtype=nb.dtype)
    roots = np.empty(n, dtype=nb.dtype)
    for i in prange(n):  # the valid entries other than i first
        uf[i] = i
        comp[i] = i
        roots[i] = i
        c = 0
        for t in range(k):
            j = nb[i, t]
            if j != i and j >= 0:
                nb[i, t] = nb[i, c]
                nb[i, c] = j
                c += 1
        act[i] = c
    bc = np.empty((nblk, n))
    bk = np.empty((nblk, n), dtype=np.int64)
    nroots = n
    while True:  # comp[v]: the root of v's component (uf's root), for every v
        for blk in prange(nblk):
            bcb = bc[blk]
            bkb = bk[blk]
            for r in range(nroots):
                bcb[roots[r]] = np.inf
                bkb[roots[r]] = _NO_EDGE
            for i in range(blk * n // nblk, (blk + 1) * n // nblk):
                c = act[i]
                if c == 0:
                    continue
                ci = comp[i]
                nix, niy, niz = normals[i, 0], normals[i, 1], normals[i, 2]
                best_c = bcb[ci]  # row i's component's best, held while its row is scanned
                best_k = bkb[ci]
                t = 0
                while t < c:
                    j = nb[i, t]
                    cj = comp[j]
                    if cj == ci:
                        c -= 1
                        nb[i, t] = nb[i, c]
                        nb[i, c] = j
                        continue
                    t += 1
                    cost = 1.0 - abs(nix * normals[j, 0] + niy * normals[j, 1] + niz * normals[j, 2]) + _EDGE_EPS
                    key = (min(np.int64(i), np.int64(j)) << 32) | max(np.int64(i), np.int64(j))
                    if _edge_better(cost, key, best_c, best_k):
                        best_c = cost
                        best_k = key
                    if _edge_better(cost, key, bcb[cj], bkb[cj]):
                        bcb[cj] = cost
                        bkb[cj] = key
                bcb[ci] = best_c
                bkb[ci] = best_k
                act[i] = c
        merged = 0
        for r in range(nroots):  # ascending, as every root c (comp[c] == c) of the cloud
            c = roots[r]
            cost = bc[0, c]
            key = bk[0, c]
            for blk in range(1, nblk):
                if _edge_better(bc[blk, c], bk[blk, c], cost, key):
                    cost = bc[blk, c]
                    key = bk[blk, c]
            if key == _NO_EDGE:
                continue
            u = key >> 32
            w = key & 0xFFFFFFFF
            # comp[u] was a root when the round began: a short walk
            ru, pa = _find_parity(uf, pu, comp[u])
            rw, pb = _find_parity(uf, pu, comp[w])
            if ru != rw:
                # the product as the propagation takes it (child x parent: the same value)
                dot = normals[w, 0] * normals[u, 0] + normals[w, 1] * normals[u, 1] + normals[w, 2] * normals[u, 2]
                uf[ru] = rw
                pu[ru] = par[u] ^ pa ^ par[w] ^ pb ^ (1 if dot < 0 else 0)
                merged += 1
        if merged == 0:
            break
        # Relabel: every old root now points straight at its new root (with its parity),
        # and every point's label (an old root) follows it (one gather, no walks).
        for r in range(nroots):
            c = roots[r]
            root, p = _find_parity(uf, pu, c)
            uf[c] = root
            pu[c] = p
        for v in prange(n):
            c = comp[v]
            par[v] ^= pu[c]
            comp[v] = uf[c]
        m = 0
        for r in range(nroots):  # the roots left, still ascending
            if uf[roots[r]] == roots[r]:
                roots[m] = roots[r]
                m += 1
        nroots = m
    # seeds: highest z per component, lowest id on ties
    seed = np.full(n, -1, dtype=nb.dtype)
    for v in range(n):
        c = comp[v]
        if seed[c] < 0 or points[v, 2] > points[seed[c], 2]:
            seed[c] = v
    sign = np.empty(n)
    for v in prange(n):
        s = seed[comp[v]]
        flip = par[v] ^ par[s] ^ (1 if normals[s, 2] < 0 else 0)
        sign[v] = -1.0 if flip else 1.0
    return sign

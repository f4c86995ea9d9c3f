"""Compiled (Numba) kernels behind the public functions of neighbors, normals,
saliency, splitting and boundary (and the PCA of the denoise / noise levers).

Each public function keeps its NumPy implementation as the reference; when
:data:`featdet._backend.BACKEND` is ``"numba"`` it calls the kernel here instead.
The kernels compute the same quantities by the same formulas, one neighbourhood at
a time in compiled loops, in parallel over the cores (``prange``), with scratch
memory per chunk instead of per-entry temporaries (tests/test_kernels.py checks
both paths against each other and against brute force).

- Neighbour search: a uniform grid (:class:`Grid`), points sorted by cell, the
  coordinates copied per coordinate (SoA). Kernels loop over cells: the candidates
  of a cell's block (3x3x3 cells; 5x5x5 half-size cells for the boundary ball) are
  gathered once into contiguous scratch, and every query of the cell runs one
  branch-free, vectorised loop over them. Column ranges come from cursors that
  only move forward (cells are visited in key order), not from binary searches.
  k-nearest queries grow the block ring by ring until the k-th distance is covered,
  up to MAX_RING rings. Results come out in the caller's point order.
- Clouds a uniform grid does not fit take SciPy's KD-tree instead, with the same
  results: the few queries that MAX_RING rings do not settle (far outliers), kNN
  clouds whose fullest cell would hold most of the cloud (GRID_MAX_POPULATION), and
  grids that do not fit (:attr:`Grid.fits`: more than GRID_MAX_SPAN cells along an
  axis, where floating-point cell indices lose precision, or cells coarsened to keep
  int64 keys); radius and boundary wrappers then return None and the caller runs
  the reference path.
- 3x3 symmetric eigenproblems: closed form (trigonometric) with a cross-product
  eigenvector and a Rayleigh-quotient eigenvalue; Jacobi when eigenvalues nearly
  coincide.
- Normal orientation: Borůvka's MST directly on the kNN rows, in parallel over row
  blocks, then a BFS.
- Splitting: brute force over the halves for short rows (vectorised), the azimuth
  sweep of featdet.splitting for long ones.

Compilation is cached on disk (``cache=True``); :func:`warm_up` loads (or compiles)
every kernel with the argument types the wrappers pass, so a service worker pays it
once at start and never in a job. Every wrapper casts its arguments to those types
(float64 coordinates, int64 offsets and kNN ids, int32 CSR ids), so no call triggers
a new compilation.
"""

from __future__ import annotations

import gc
import math
import os
import time

import numpy as np
from numba import get_num_threads, njit, prange

_JIT = dict(cache=True, nogil=True)
_PJIT = dict(cache=True, nogil=True, parallel=True)

_AXIS_TOL = 1e-9  # as featdet.splitting
_QBITS = 40
_FULL = np.int64(1) << _QBITS
_HALF = np.int64(1) << (_QBITS - 1)
_EDGE_EPS = 1e-9  # as featdet.normals


# ----------------------------------------------------------------------------- 3x3 eigen


@njit(inline="always", **_JIT)
def _jacobi3(a, v):
    """Eigen-decompose the symmetric 3x3 ``a`` in place (cyclic Jacobi).

    On return the diagonal of ``a`` holds the eigenvalues and the columns of ``v``
    the eigenvectors (unsorted). Accurate to ~eps * ||a||.
    """
    for r in range(3):
        for c in range(3):
            v[r, c] = 1.0 if r == c else 0.0
    norm2 = 0.0
    for r in range(3):
        for c in range(3):
            norm2 += a[r, c] * a[r, c]
    if norm2 == 0.0:
        return
    for _sweep in range(32):
        off = a[0, 1] * a[0, 1] + a[0, 2] * a[0, 2] + a[1, 2] * a[1, 2]
        if off <= 1e-36 * norm2:
            return
        for pq in range(3):
            if pq == 0:
                p, q, o = 0, 1, 2
            elif pq == 1:
                p, q, o = 0, 2, 1
            else:
                p, q, o = 1, 2, 0
            apq = a[p, q]
            if apq == 0.0:
                continue
            app = a[p, p]
            aqq = a[q, q]
            theta = (aqq - app) / (2.0 * apq)
            if abs(theta) > 1e150:
                t = 0.5 / theta
            else:
                t = 1.0 / (abs(theta) + math.sqrt(theta * theta + 1.0))
                if theta < 0.0:
                    t = -t
            c = 1.0 / math.sqrt(t * t + 1.0)
            s = t * c
            a[p, p] = app - t * apq
            a[q, q] = aqq + t * apq
            a[p, q] = 0.0
            a[q, p] = 0.0
            aop = a[o, p]
            aoq = a[o, q]
            a[o, p] = c * aop - s * aoq
            a[p, o] = a[o, p]
            a[o, q] = s * aop + c * aoq
            a[q, o] = a[o, q]
            for r in range(3):
                vrp = v[r, p]
                vrq = v[r, q]
                v[r, p] = c * vrp - s * vrq
                v[r, q] = s * vrp + c * vrq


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


@njit(inline="always", **_JIT)
def _eigvals3(a00, a01, a02, a11, a12, a22):
    """Eigenvalues (ascending) of a symmetric 3x3 matrix, closed form (trigonometric).

    Absolute accuracy ~1e-13 * ||A||, about 5x cheaper than Jacobi; NaNs when two
    eigenvalues (nearly) coincide, where acos loses half the digits (callers then
    use :func:`_jacobi3`).
    """
    q = (a00 + a11 + a22) / 3.0
    b00 = a00 - q
    b11 = a11 - q
    b22 = a22 - q
    p1 = a01 * a01 + a02 * a02 + a12 * a12
    p2 = b00 * b00 + b11 * b11 + b22 * b22 + 2.0 * p1
    if p2 <= 0.0:
        return q, q, q
    p = math.sqrt(p2 / 6.0)
    ip = 1.0 / p
    c00 = b00 * ip
    c11 = b11 * ip
    c22 = b22 * ip
    c01 = a01 * ip
    c02 = a02 * ip
    c12 = a12 * ip
    r = 0.5 * (c00 * (c11 * c22 - c12 * c12) - c01 * (c01 * c22 - c12 * c02) + c02 * (c01 * c12 - c11 * c02))
    r = min(max(r, -1.0), 1.0)
    if abs(r) > 1.0 - 1e-6:
        return np.nan, np.nan, np.nan  # two eigenvalues (nearly) coincide: use Jacobi
    phi = math.acos(r) / 3.0
    e2 = q + 2.0 * p * math.cos(phi)
    e0 = q + 2.0 * p * math.cos(phi + 2.0 * math.pi / 3.0)
    e1 = 3.0 * q - e2 - e0
    if e1 < e0:
        e0, e1 = e1, e0
    if e1 > e2:
        e1, e2 = e2, e1
    if e1 < e0:
        e0, e1 = e1, e0
    return e0, e1, e2


@njit(inline="always", **_JIT)
def _min_eigvec3(a00, a01, a02, a11, a12, a22, lam):
    """Unit eigenvector for the eigenvalue ``lam`` (the smallest) from cross products
    of the rows of A - lam I; (0, 0, 0) when they are all tiny (lam not simple)."""
    r0x, r0y, r0z = a00 - lam, a01, a02
    r1x, r1y, r1z = a01, a11 - lam, a12
    r2x, r2y, r2z = a02, a12, a22 - lam
    ax = r0y * r1z - r0z * r1y
    ay = r0z * r1x - r0x * r1z
    az = r0x * r1y - r0y * r1x
    bx = r0y * r2z - r0z * r2y
    by = r0z * r2x - r0x * r2z
    bz = r0x * r2y - r0y * r2x
    cx = r1y * r2z - r1z * r2y
    cy = r1z * r2x - r1x * r2z
    cz = r1x * r2y - r1y * r2x
    na = ax * ax + ay * ay + az * az
    nb = bx * bx + by * by + bz * bz
    nc = cx * cx + cy * cy + cz * cz
    if nb > na and nb >= nc:
        ax, ay, az, na = bx, by, bz, nb
    elif nc > na:
        ax, ay, az, na = cx, cy, cz, nc
    scale = (r0x * r0x + r0y * r0y + r0z * r0z + r1x * r1x + r1y * r1y + r1z * r1z
             + r2x * r2x + r2y * r2y + r2z * r2z)
    if not na > 1e-20 * scale * scale:
        return 0.0, 0.0, 0.0
    s = 1.0 / math.sqrt(na)
    return ax * s, ay * s, az * s


@njit(inline="always", **_JIT)
def _min_eig3(a, v):
    """(lambda_min, nx, ny, nz) of the symmetric 3x3 ``a`` (destroyed).

    Closed-form eigenvalues, the eigenvector by cross products; Jacobi when the
    smallest eigenvalue is not well separated (the vector is then ill-defined
    anyway). lambda_min is refined as the Rayleigh quotient of the vector.
    """
    a00, a01, a02, a11, a12, a22 = a[0, 0], a[0, 1], a[0, 2], a[1, 1], a[1, 2], a[2, 2]
    e0, e1, e2 = _eigvals3(a00, a01, a02, a11, a12, a22)
    nx = ny = nz = 0.0
    if e1 - e0 > 1e-6 * max(abs(e2), abs(e0)):  # False for NaN
        nx, ny, nz = _min_eigvec3(a00, a01, a02, a11, a12, a22, e0)
    if nx == 0.0 and ny == 0.0 and nz == 0.0:
        _jacobi3(a, v)
        k = 0
        if a[1, 1] < a[k, k]:
            k = 1
        if a[2, 2] < a[k, k]:
            k = 2
        nx, ny, nz = v[0, k], v[1, k], v[2, k]
        nn = math.sqrt(nx * nx + ny * ny + nz * nz)
        return a[k, k], nx / nn, ny / nn, nz / nn
    lam = (nx * (a00 * nx + a01 * ny + a02 * nz) + ny * (a01 * nx + a11 * ny + a12 * nz)
           + nz * (a02 * nx + a12 * ny + a22 * nz))
    return lam, nx, ny, nz


# ----------------------------------------------------------------------------- grid


class Grid:
    """Points bucketed in cubic cells of side ``h``, sorted by cell.

    Attributes
    ----------
    h : float
    lo : ndarray (3,)
        Bounding-box corner; the cell of x is floor((x - lo) / h) + pad per axis (pad
        empty cells on each side, so blocks around occupied cells stay in the grid).
    dims : ndarray of int64 (3,)
        Cells per axis, padding included.
    order : ndarray of int64 (N,)
        Point ids sorted by cell (stable).
    sp : ndarray (3, N)
        ``points[order].T``, contiguous per coordinate (vectorisable scans).
    ukeys : ndarray of int64 (C,)
        The occupied cells' keys ((cx * ny) + cy) * nz + cz, ascending.
    cstart : ndarray of int64 (C + 1,)
        Cell c holds sorted points cstart[c]:cstart[c+1].
    """

    __slots__ = ("h", "lo", "dims", "order", "sp", "ukeys", "cstart", "params", "coarsened", "span")

    def __init__(self, points: np.ndarray, h: float, pad: int = 2):
        points = np.ascontiguousarray(points, dtype=np.float64)
        bounds = _bounds(points)
        lo, ext = bounds[0], bounds[1] - bounds[0]
        h = float(h)
        if not h > 0 or not math.isfinite(h):
            h = float(ext.max()) or 1.0
        # Keys must fit int64: coarsen the cells for absurd extent/h ratios. The
        # results stay exact, but cells may then hold most of the cloud (quadratic
        # time): callers check ``fits`` and take the KD-tree path instead.
        h0 = h
        h = max(h, 1e-300)  # 1 / h finite (subnormal extents)
        while np.prod(np.floor(ext / h) + 1.0 + 2 * pad) > 2.0**62:
            h *= 2.0
        self.coarsened = h > h0
        self.span = float(ext.max()) / h  # cells along the longest axis
        dims = (np.floor(ext / h).astype(np.int64) + 1 + 2 * pad).astype(np.int64)
        self.h, self.lo, self.dims = h, lo, dims
        # params: origin shifted by pad cells, so that cell = floor((x - lo) / h) + 2
        self.params = np.array([lo[0] - (pad - 2) * h, lo[1] - (pad - 2) * h, lo[2] - (pad - 2) * h,
                                1.0 / h], dtype=np.float64)
        keys = cell_keys(points, self.params, dims)
        self.order = np.argsort(keys, kind="stable")  # radix/tim sort: fast on sorted input
        self.ukeys, self.cstart = _unique_sorted_by(keys, self.order)
        self.sp = _gather_t(points, self.order)

    @property
    def n_cells(self) -> int:
        return int(self.ukeys.size)

    def max_population(self) -> int:
        """Points in the fullest cell."""
        return int(np.diff(self.cstart).max()) if self.ukeys.size else 0

    @property
    def fits(self) -> bool:
        """Whether the cells have the side asked for and cell indices are precise.

        A cell index is floor((x - lo) / h) in floating point: with GRID_MAX_SPAN
        cells along an axis its error stays near 1e-8 cells, so only pairs within
        ~1e-8 h of a ball's rim could be misjudged (round-off, as in any search).
        Beyond it (a far outlier with a small radius) or with coarsened cells,
        callers take the KD-tree.
        """
        return not self.coarsened and self.span <= GRID_MAX_SPAN


#: Cells along the longest axis beyond which a grid is not used (see Grid.fits).
GRID_MAX_SPAN = float(2**26)


@njit(**_PJIT)
def cell_keys(points, params, dims):
    n = points.shape[0]
    out = np.empty(n, dtype=np.int64)
    ny, nz = dims[1], dims[2]
    inv = params[3]
    # Clamped to the grid, border cells included: a query outside the grid lands in a
    # border cell (no neighbours, see _query_cells_valid) instead of converting an
    # out-of-range float to int64 (undefined) or aliasing another cell's key.
    tx, ty, tz = float(dims[0] - 1), float(dims[1] - 1), float(dims[2] - 1)
    for i in prange(n):
        fx = min(max(math.floor((points[i, 0] - params[0]) * inv) + 2.0, 0.0), tx)
        fy = min(max(math.floor((points[i, 1] - params[1]) * inv) + 2.0, 0.0), ty)
        fz = min(max(math.floor((points[i, 2] - params[2]) * inv) + 2.0, 0.0), tz)
        out[i] = (np.int64(fx) * ny + np.int64(fy)) * nz + np.int64(fz)
    return out


@njit(**_JIT)
def _unique_sorted(skeys):
    n = skeys.size
    count = 0
    for i in range(n):
        if i == 0 or skeys[i] != skeys[i - 1]:
            count += 1
    ukeys = np.empty(count, dtype=np.int64)
    cstart = np.empty(count + 1, dtype=np.int64)
    c = 0
    for i in range(n):
        if i == 0 or skeys[i] != skeys[i - 1]:
            ukeys[c] = skeys[i]
            cstart[c] = i
            c += 1
    cstart[count] = n
    return ukeys, cstart


@njit(**_JIT)
def _unique_sorted_by(keys, order):
    """Distinct keys[order] (ascending) and where each run starts."""
    n = order.size
    count = 0
    prev = np.int64(-1)
    for i in range(n):
        k = keys[order[i]]
        if i == 0 or k != prev:
            count += 1
        prev = k
    ukeys = np.empty(count, dtype=np.int64)
    cstart = np.empty(count + 1, dtype=np.int64)
    c = 0
    for i in range(n):
        k = keys[order[i]]
        if i == 0 or k != prev:
            ukeys[c] = k
            cstart[c] = i
            c += 1
        prev = k
    cstart[count] = n
    return ukeys, cstart


@njit(**_PJIT)
def _gather_t(points, order):
    """points[order].T as a contiguous (3, N) array."""
    n = order.size
    out = np.empty((3, n))
    for i in prange(n):
        j = order[i]
        out[0, i] = points[j, 0]
        out[1, i] = points[j, 1]
        out[2, i] = points[j, 2]
    return out


@njit(**_JIT)
def _bounds(points):
    """[[min x, min y, min z], [max x, max y, max z]]."""
    out = np.empty((2, 3))
    for c in range(3):
        out[0, c] = np.inf
        out[1, c] = -np.inf
    for i in range(points.shape[0]):
        for c in range(3):
            v = points[i, c]
            if v < out[0, c]:
                out[0, c] = v
            if v > out[1, c]:
                out[1, c] = v
    return out


@njit(inline="always", **_JIT)
def _lower_bound(a, x, lo, hi):
    while lo < hi:
        mid = (lo + hi) >> 1
        if a[mid] < x:
            lo = mid + 1
        else:
            hi = mid
    return lo


@njit(inline="always", **_JIT)
def _upper_bound(a, x, lo, hi):
    while lo < hi:
        mid = (lo + hi) >> 1
        if a[mid] <= x:
            lo = mid + 1
        else:
            hi = mid
    return lo


@njit(inline="always", **_JIT)
def _block_ranges(cx, cy, cz, ring, dims, ukeys, cstart, rlo, rhi):
    """Sorted-point ranges [rlo, rhi) of occupied cells around (cx, cy, cz); their count.

    ``ring`` <= 1: every cell of the 3x3x3 block. ``ring`` > 1: only the shell, the
    cells at Chebyshev distance exactly ``ring`` (the inner block was scanned before).
    Cells of one (x, y) column are consecutive keys, so a column is one range.
    """
    nx, ny, nz = dims[0], dims[1], dims[2]
    nc = ukeys.size
    m = 0
    for dx in range(-ring, ring + 1):
        x = cx + dx
        if x < 0 or x >= nx:
            continue
        for dy in range(-ring, ring + 1):
            y = cy + dy
            if y < 0 or y >= ny:
                continue
            base = (x * ny + y) * nz
            if ring <= 1 or abs(dx) == ring or abs(dy) == ring:
                z0 = max(cz - ring, 0)
                z1 = min(cz + ring, nz - 1)
                if z0 > z1:
                    continue
                a = _lower_bound(ukeys, base + z0, 0, nc)
                b = _upper_bound(ukeys, base + z1, a, nc)
                if b > a:
                    rlo[m] = cstart[a]
                    rhi[m] = cstart[b]
                    m += 1
            else:
                for z in (cz - ring, cz + ring):
                    if z < 0 or z >= nz:
                        continue
                    a = _lower_bound(ukeys, base + z, 0, nc)
                    if a < nc and ukeys[a] == base + z:
                        rlo[m] = cstart[a]
                        rhi[m] = cstart[a + 1]
                        m += 1
    return m


@njit(inline="always", **_JIT)
def _column_offsets(dims, ring=1):
    """Key offsets of the (2 ring + 1)^2 columns (dx, dy) of a block."""
    w = 2 * ring + 1
    offs = np.empty(w * w, dtype=np.int64)
    t = 0
    for dx in range(-ring, ring + 1):
        for dy in range(-ring, ring + 1):
            offs[t] = (dx * dims[1] + dy) * dims[2]
            t += 1
    return offs


@njit(inline="always", **_JIT)
def _cursor_ranges(key, offs, ukeys, cstart, clo, chi, rlo, rhi, ring=1):
    """Ranges of the block of cells within ``ring`` of cell ``key`` (interior of a grid
    padded by ``ring``), by advancing per-column cursors: keys of successive calls
    must not decrease.

    clo/chi (one per column) hold the cursors; start them at 0 for a new sweep. The
    column (dx, dy) is the key range [key + off - ring, key + off + ring].
    """
    nc = ukeys.size
    m = 0
    for t in range(offs.size):
        lo_key = key + offs[t] - ring
        a = clo[t]
        if a < nc and ukeys[a] < lo_key:
            # gallop, then bisect: cheap for both small and large jumps
            step = 1
            while a + step < nc and ukeys[a + step] < lo_key:
                a += step
                step *= 2
            a = _lower_bound(ukeys, lo_key, a, min(a + step, nc))
        clo[t] = a
        b = max(chi[t], a)
        while b < nc and ukeys[b] <= lo_key + 2 * ring:
            b += 1
        chi[t] = b
        if b > a:
            rlo[m] = cstart[a]
            rhi[m] = cstart[b]
            m += 1
    return m


@njit(inline="always", **_JIT)
def _key_cell(key, dims):
    ny, nz = dims[1], dims[2]
    cz = key % nz
    rest = key // nz
    return rest // ny, rest % ny, cz


# ----------------------------------------------------------------------------- block gathering
#
# Every point of a cell has the same candidate block (the 3x3x3 cells around it), so
# the grid kernels loop over cells: the block's coordinates are copied once per cell
# into contiguous scratch (bx, by, bz; bi = sorted ids), and each query of the cell
# then runs one branch-free loop over it, which LLVM vectorises.

_FM = {"reassoc", "contract", "nsz"}


@njit(inline="always", **_JIT)
def _block_pop(rlo, rhi, m):
    pop = 0
    for t in range(m):
        pop += rhi[t] - rlo[t]
    return pop


@njit(inline="always", **_JIT)
def _block_gather(rlo, rhi, m, X, Y, Z, bx, by, bz, bi):
    p = 0
    for t in range(m):
        for b in range(rlo[t], rhi[t]):
            bx[p] = X[b]
            by[p] = Y[b]
            bz[p] = Z[b]
            bi[p] = b
            p += 1
    return p


@njit(inline="always", **_JIT)
def _scan_buffers(dims, ring):
    """One thread's scratch for block scans: column offsets, cursors and ranges of the
    block's columns, and candidate buffers (grown by :func:`_gather_cell`)."""
    offs = _column_offsets(dims, ring)
    k = offs.size
    return (offs, np.empty(k, dtype=np.int64), np.empty(k, dtype=np.int64), np.zeros(k, dtype=np.int64),
            np.zeros(k, dtype=np.int64), np.empty(256), np.empty(256), np.empty(256),
            np.empty(256, dtype=np.int64))


@njit(inline="always", **_JIT)
def _gather_cell(c, ring, offs, ukeys, cstart, clo, chi, rlo, rhi, X, Y, Z, bx, by, bz, bi):
    """The candidates of the block around cell ``c`` into the buffers, which grow when
    needed: (count, bx, by, bz, bi)."""
    m = _cursor_ranges(ukeys[c], offs, ukeys, cstart, clo, chi, rlo, rhi, ring)
    pop = _block_pop(rlo, rhi, m)
    if pop > bx.size:
        bx = np.empty(pop)
        by = np.empty(pop)
        bz = np.empty(pop)
        bi = np.empty(pop, dtype=np.int64)
    _block_gather(rlo, rhi, m, X, Y, Z, bx, by, bz, bi)
    return pop, bx, by, bz, bi


@njit(fastmath=_FM, **_JIT)  # not inlined: keeps fastmath, so the loop is SIMD
def _buf_count(bx, by, bz, pop, x, y, z, r2):
    cnt = 0
    for p in range(pop):
        dx = bx[p] - x
        dy = by[p] - y
        dz = bz[p] - z
        cnt += dx * dx + dy * dy + dz * dz < r2
    return cnt


@njit(fastmath=_FM, **_JIT)
def _buf_d2(bx, by, bz, pop, x, y, z, d2):
    for p in range(pop):
        dx = bx[p] - x
        dy = by[p] - y
        dz = bz[p] - z
        d2[p] = dx * dx + dy * dy + dz * dz


@njit(inline="always", **_JIT)
def _query_cells_valid(cx, cy, cz, dims):
    return 1 <= cx <= dims[0] - 2 and 1 <= cy <= dims[1] - 2 and 1 <= cz <= dims[2] - 2


# ----------------------------------------------------------------------------- radius balls


@njit(**_PJIT)
def ball_count(Q, qkeys, qstart, sp, ukeys, cstart, dims, r2, counts):
    """counts[a] = |{b : ||sp[:, b] - Q[:, a]||² < r2}| for queries sorted by cell.

    Query cell c (key qkeys[c], same grid as the points) holds queries
    qstart[c]:qstart[c+1].
    """
    ncq = qkeys.size
    nch = min(ncq, 1024) if ncq > 0 else 1
    X, Y, Z = sp[0], sp[1], sp[2]
    for ch in prange(nch):
        rlo = np.empty(9, dtype=np.int64)
        rhi = np.empty(9, dtype=np.int64)
        clo = np.zeros(9, dtype=np.int64)
        chi = np.zeros(9, dtype=np.int64)
        offs = _column_offsets(dims)
        cap = 256
        bx = np.empty(cap)
        by = np.empty(cap)
        bz = np.empty(cap)
        bi = np.empty(cap, dtype=np.int64)
        for c in range(ch * ncq // nch, (ch + 1) * ncq // nch):
            cx, cy, cz = _key_cell(qkeys[c], dims)
            if not _query_cells_valid(cx, cy, cz, dims):
                for a in range(qstart[c], qstart[c + 1]):
                    counts[a] = 0  # farther than h from every point
                continue
            m = _cursor_ranges(qkeys[c], offs, ukeys, cstart, clo, chi, rlo, rhi)
            pop = _block_pop(rlo, rhi, m)
            if pop > cap:
                cap = pop
                bx = np.empty(cap)
                by = np.empty(cap)
                bz = np.empty(cap)
                bi = np.empty(cap, dtype=np.int64)
            _block_gather(rlo, rhi, m, X, Y, Z, bx, by, bz, bi)
            for a in range(qstart[c], qstart[c + 1]):
                counts[a] = _buf_count(bx, by, bz, pop, Q[0, a], Q[1, a], Q[2, a], r2)
    return counts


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


@njit(**_PJIT)
def ball_fill(Q, qkeys, qstart, qrow, sp, order, ukeys, cstart, dims, r2, indptr, indices, sort):
    """Fill CSR row qrow[a] with the original ids of the ball of query a (sorted by cell).

    Rows are sorted by distance when ``sort``, else in grid order. Candidates are
    compacted branch-free (write always, advance when inside).
    """
    ncq = qkeys.size
    nch = min(ncq, 1024) if ncq > 0 else 1
    X, Y, Z = sp[0], sp[1], sp[2]
    for ch in prange(nch):
        rlo = np.empty(9, dtype=np.int64)
        rhi = np.empty(9, dtype=np.int64)
        clo = np.zeros(9, dtype=np.int64)
        chi = np.zeros(9, dtype=np.int64)
        offs = _column_offsets(dims)
        cap = 256
        bx = np.empty(cap)
        by = np.empty(cap)
        bz = np.empty(cap)
        bi = np.empty(cap, dtype=np.int64)
        d2 = np.empty(cap)
        dbuf = np.empty(cap + 1)
        ibuf = np.empty(cap + 1, dtype=np.int64)
        for c in range(ch * ncq // nch, (ch + 1) * ncq // nch):
            cx, cy, cz = _key_cell(qkeys[c], dims)
            if not _query_cells_valid(cx, cy, cz, dims):
                continue
            m = _cursor_ranges(qkeys[c], offs, ukeys, cstart, clo, chi, rlo, rhi)
            pop = _block_pop(rlo, rhi, m)
            if pop > cap:
                cap = pop
                bx = np.empty(cap)
                by = np.empty(cap)
                bz = np.empty(cap)
                bi = np.empty(cap, dtype=np.int64)
                d2 = np.empty(cap)
                dbuf = np.empty(cap + 1)
                ibuf = np.empty(cap + 1, dtype=np.int64)
            _block_gather(rlo, rhi, m, X, Y, Z, bx, by, bz, bi)
            for a in range(qstart[c], qstart[c + 1]):
                row = qrow[a]
                s = indptr[row]
                if indptr[row + 1] == s:
                    continue
                _buf_d2(bx, by, bz, pop, Q[0, a], Q[1, a], Q[2, a], d2)
                cnt = 0
                for p in range(pop):
                    dbuf[cnt] = d2[p]
                    ibuf[cnt] = bi[p]
                    cnt += d2[p] < r2
                if sort:
                    _sort_pairs(dbuf, ibuf, cnt)
                for t in range(cnt):
                    indices[s + t] = order[ibuf[t]]
    return indices


def _query_cells(grid, queries):
    """Queries sorted by the grid's cells: (Q (3, q), qkeys, qstart, qrow)."""
    if queries is None:
        return grid.sp, grid.ukeys, grid.cstart, grid.order
    qs = np.ascontiguousarray(queries, dtype=np.float64).reshape(-1, 3)
    keys = cell_keys(qs, grid.params, grid.dims)
    qrow = np.argsort(keys, kind="stable")
    qkeys, qstart = _unique_sorted(keys[qrow])
    return np.ascontiguousarray(qs[qrow].T), qkeys, qstart, qrow


def radius_csr(points, radius, queries=None, sort=True):
    """CSR radius balls (open), as featdet.neighbors.radius_neighbors; None when a
    grid of cells of side ``radius`` does not fit the cloud (:attr:`Grid.fits`: far
    outliers): the caller then takes the KD-tree path."""
    points = np.ascontiguousarray(points, dtype=np.float64)
    nq = points.shape[0] if queries is None else len(queries)
    if points.shape[0] == 0 or nq == 0:
        return np.zeros(nq + 1, dtype=np.int64), np.zeros(0, dtype=np.int32)
    grid = Grid(points, radius)
    if not grid.fits:
        return None
    Q, qkeys, qstart, qrow = _query_cells(grid, queries)
    r2 = float(radius) ** 2
    counts_sorted = ball_count(Q, qkeys, qstart, grid.sp, grid.ukeys, grid.cstart, grid.dims, r2,
                               np.empty(nq, dtype=np.int64))
    counts = np.empty(nq, dtype=np.int64)
    counts[qrow] = counts_sorted
    indptr = np.zeros(nq + 1, dtype=np.int64)
    np.cumsum(counts, out=indptr[1:])
    indices = np.empty(int(indptr[-1]), dtype=np.int32)
    ball_fill(Q, qkeys, qstart, qrow, grid.sp, grid.order, grid.ukeys, grid.cstart, grid.dims, r2,
              indptr, indices, bool(sort))
    return indptr, indices


# ----------------------------------------------------------------------------- k nearest


@njit(inline="always", **_JIT)
def _insert(bd, bi, cnt, k, d2, idx):
    """Insert (d2, idx) into the ascending best list of length cnt (<= k)."""
    if cnt == k:
        if d2 >= bd[k - 1]:
            return cnt
        j = k - 1
    else:
        j = cnt
        cnt += 1
    while j > 0 and bd[j - 1] > d2:
        bd[j] = bd[j - 1]
        bi[j] = bi[j - 1]
        j -= 1
    bd[j] = d2
    bi[j] = idx
    return cnt


@njit(inline="always", **_JIT)
def _scan_ranges_knn(sp, x, y, z, rlo, rhi, m, bd, bi, cnt, k):
    X, Y, Z = sp[0], sp[1], sp[2]
    for t in range(m):
        for b in range(rlo[t], rhi[t]):
            dx = X[b] - x
            dy = Y[b] - y
            dz = Z[b] - z
            cnt = _insert(bd, bi, cnt, k, dx * dx + dy * dy + dz * dz, b)
    return cnt


#: Share of the cell side within which kNN candidates are ranked first (measured).
KNN_REACH = 0.9


#: Largest ring the grid kNN / nearest-other searches grow to. A query not settled by
#: then (a far outlier: the shells it would scan grow as ring², their number as its
#: distance / h) is flagged, and the wrapper answers it with a KD-tree.
MAX_RING = 4


@njit(**_PJIT)
def knn_grid(sp, order, ukeys, cstart, dims, h, k, out, dist, want_dist, todo):
    """k nearest of every sorted point (itself included), rows out[order[a]].

    Any point closer than R h to a query lies in the cells within ring R of its
    cell. Candidates of the 3x3x3 block closer than h are compacted (branch-free)
    and ranked; if fewer than k are, the block is ranked in full and shells of
    growing ring R are added until the k-th distance is <= R h. (Candidates within
    KNN_REACH h are ranked first: fewer insertions, rarely too few.) Rings stop at
    MAX_RING: a query still unsettled gets todo[order[a]] = 1 (else 0), its row is
    left to the caller.
    """
    nc = ukeys.size
    nch = min(nc, 1024) if nc > 0 else 1
    max_ring = max(dims[0], max(dims[1], dims[2]))  # covers every cell
    h_in = h * (1.0 - 1e-12)
    thr = (KNN_REACH * h_in) ** 2
    for ch in prange(nch):
        rlo1 = np.empty(9, dtype=np.int64)
        rhi1 = np.empty(9, dtype=np.int64)
        clo = np.zeros(9, dtype=np.int64)
        chi = np.zeros(9, dtype=np.int64)
        offs = _column_offsets(dims)
        capr = 64
        rlo = np.empty(capr, dtype=np.int64)
        rhi = np.empty(capr, dtype=np.int64)
        cap = 256
        bx = np.empty(cap)
        by = np.empty(cap)
        bz = np.empty(cap)
        bi = np.empty(cap, dtype=np.int64)
        d2 = np.empty(cap)
        cd = np.empty(cap + 1)
        ci = np.empty(cap + 1, dtype=np.int64)
        bd = np.empty(k)
        bj = np.empty(k, dtype=np.int64)
        for c in range(ch * nc // nch, (ch + 1) * nc // nch):
            cx, cy, cz = _key_cell(ukeys[c], dims)
            m1 = _cursor_ranges(ukeys[c], offs, ukeys, cstart, clo, chi, rlo1, rhi1)
            pop = _block_pop(rlo1, rhi1, m1)
            if pop > cap:
                cap = pop
                bx = np.empty(cap)
                by = np.empty(cap)
                bz = np.empty(cap)
                bi = np.empty(cap, dtype=np.int64)
                d2 = np.empty(cap)
                cd = np.empty(cap + 1)
                ci = np.empty(cap + 1, dtype=np.int64)
            _block_gather(rlo1, rhi1, m1, sp[0], sp[1], sp[2], bx, by, bz, bi)
            for a in range(cstart[c], cstart[c + 1]):
                x, y, z = sp[0, a], sp[1, a], sp[2, a]
                _buf_d2(bx, by, bz, pop, x, y, z, d2)
                nin = 0
                for p in range(pop):
                    cd[nin] = d2[p]
                    ci[nin] = bi[p]
                    nin += d2[p] <= thr
                cnt = 0
                done = True
                if nin >= k:
                    for p in range(nin):
                        cnt = _insert(bd, bj, cnt, k, cd[p], ci[p])
                else:
                    for p in range(pop):
                        cnt = _insert(bd, bj, cnt, k, d2[p], bi[p])
                    ring = 1
                    while True:
                        reach = ring * h_in
                        if cnt == k and bd[k - 1] <= reach * reach:
                            break
                        if ring >= max_ring:  # every cell scanned
                            break
                        if ring >= MAX_RING:
                            done = False
                            break
                        ring += 1
                        need = 8 * ring + 2 * (2 * ring - 1) * (2 * ring - 1)
                        if need > capr:
                            capr = need
                            rlo = np.empty(capr, dtype=np.int64)
                            rhi = np.empty(capr, dtype=np.int64)
                        ms = _block_ranges(cx, cy, cz, ring, dims, ukeys, cstart, rlo, rhi)
                        cnt = _scan_ranges_knn(sp, x, y, z, rlo, rhi, ms, bd, bj, cnt, k)
                row = order[a]
                todo[row] = not done
                for t in range(k):
                    out[row, t] = order[bj[t]] if t < cnt else order[a]
                    if want_dist:
                        dist[row, t] = math.sqrt(bd[t]) if t < cnt else np.inf
    return out


@njit(fastmath={"reassoc", "contract", "nsz", "nnan"}, **_JIT)  # not inlined: SIMD
def _buf_min_other(bx, by, bz, bi, pop, a, x, y, z, best):
    for p in range(pop):
        dx = bx[p] - x
        dy = by[p] - y
        dz = bz[p] - z
        d2 = dx * dx + dy * dy + dz * dz
        d2 = np.inf if bi[p] == a else d2
        best = min(best, d2)
    return best


@njit(inline="always", **_JIT)
def _scan_ranges_min(sp, a, x, y, z, rlo, rhi, m, best):
    X, Y, Z = sp[0], sp[1], sp[2]
    for t in range(m):
        for b in range(rlo[t], rhi[t]):
            if b != a:
                dx = X[b] - x
                dy = Y[b] - y
                dz = Z[b] - z
                best = min(best, dx * dx + dy * dy + dz * dz)
    return best


@njit(**_PJIT)
def nearest_other(sp, order, ukeys, cstart, dims, h, out, todo):
    """Distance from every sorted point to its nearest other point, out[order[a]];
    todo[order[a]] = 1 where MAX_RING rings did not settle it (as knn_grid)."""
    nc = ukeys.size
    nch = min(nc, 1024) if nc > 0 else 1
    max_ring = max(dims[0], max(dims[1], dims[2]))
    h_in = h * (1.0 - 1e-12)
    for ch in prange(nch):
        rlo1 = np.empty(9, dtype=np.int64)
        rhi1 = np.empty(9, dtype=np.int64)
        clo = np.zeros(9, dtype=np.int64)
        chi = np.zeros(9, dtype=np.int64)
        offs = _column_offsets(dims)
        capr = 64
        rlo = np.empty(capr, dtype=np.int64)
        rhi = np.empty(capr, dtype=np.int64)
        cap = 256
        bx = np.empty(cap)
        by = np.empty(cap)
        bz = np.empty(cap)
        bi = np.empty(cap, dtype=np.int64)
        for c in range(ch * nc // nch, (ch + 1) * nc // nch):
            cx, cy, cz = _key_cell(ukeys[c], dims)
            m1 = _cursor_ranges(ukeys[c], offs, ukeys, cstart, clo, chi, rlo1, rhi1)
            pop = _block_pop(rlo1, rhi1, m1)
            if pop > cap:
                cap = pop
                bx = np.empty(cap)
                by = np.empty(cap)
                bz = np.empty(cap)
                bi = np.empty(cap, dtype=np.int64)
            _block_gather(rlo1, rhi1, m1, sp[0], sp[1], sp[2], bx, by, bz, bi)
            for a in range(cstart[c], cstart[c + 1]):
                x, y, z = sp[0, a], sp[1, a], sp[2, a]
                best = _buf_min_other(bx, by, bz, bi, pop, a, x, y, z, np.inf)
                done = True
                ring = 1
                while True:
                    reach = ring * h_in
                    if best <= reach * reach:
                        break
                    if ring >= max_ring:  # every cell scanned
                        break
                    if ring >= MAX_RING:
                        done = False
                        break
                    ring += 1
                    need = 8 * ring + 2 * (2 * ring - 1) * (2 * ring - 1)
                    if need > capr:
                        capr = need
                        rlo = np.empty(capr, dtype=np.int64)
                        rhi = np.empty(capr, dtype=np.int64)
                    ms = _block_ranges(cx, cy, cz, ring, dims, ukeys, cstart, rlo, rhi)
                    best = _scan_ranges_min(sp, a, x, y, z, rlo, rhi, ms, best)
                out[order[a]] = math.sqrt(best)
                todo[order[a]] = not done
    return out


@njit(**_JIT)
def _level_cells(skeys):
    """Occupied Morton cells per level: out[L] = cells of side 2**L quanta (L = 0..21)."""
    out = np.ones(23, dtype=np.int64)
    hist = np.zeros(23, dtype=np.int64)
    for i in range(1, skeys.size):
        x = skeys[i] ^ skeys[i - 1]
        if x == 0:
            continue
        lev = 0
        while x >= 8:
            x >>= 3
            lev += 1
        hist[lev] += 1  # the keys differ at this level (and every finer one)
    acc = 0
    for lev in range(22, -1, -1):
        acc += hist[lev]
        out[lev] = 1 + acc
    return out


#: Cell sides chosen by :func:`_occupancy_grid`, by (N, target): (bounds, h). A stale
#: entry can only cost speed (any cell side gives exact results), never correctness.
_CELL_CACHE: dict = {}


def _occupancy_grid(points, target: float) -> Grid:
    """A grid whose occupied cells hold about ``target`` points on average.

    The occupancy of every power-of-two cell size is counted in one pass over the
    sorted Morton keys; the cell side is interpolated between the two levels around
    ``target`` with the local dimension they imply (2 on a surface, 3 in a volume).
    The side is remembered for clouds of the same size and (nearly) the same bounds,
    e.g. the same points in another order, or slightly moved.
    """
    n = points.shape[0]
    bounds = _bounds(points)
    lo = bounds[0]
    ext = float((bounds[1] - lo).max())
    if n < 2 or not ext > 0:
        return Grid(points, ext or 1.0)
    key = (n, float(target))
    hit = _CELL_CACHE.get(key)
    if hit is not None and np.abs(hit[0] - bounds).max() <= 1e-3 * ext:
        return Grid(points, hit[1])
    quantum = ext / ((1 << 21) - 1)
    if not quantum > 1e-300:  # subnormal extent: one cell (1 / quantum would overflow)
        return Grid(points, ext)
    keys = morton_keys(points, lo, 1.0 / quantum)
    if not bool(np.all(keys[1:] >= keys[:-1])):
        keys = np.sort(keys)
    occ = n / _level_cells(keys)[:22].astype(np.float64)  # rising with the level
    lev = int(np.searchsorted(occ, target))  # occ[lev - 1] < target <= occ[lev]
    if lev <= 0:
        h = quantum * (target / occ[0]) ** 0.5
    elif lev >= occ.size:
        h = ext
    else:
        o0, o1 = occ[lev - 1], occ[lev]
        dim = min(max(math.log2(o1 / o0), 1.0), 3.0)
        h = quantum * 2.0 ** (lev - 1) * (target / o0) ** (1.0 / dim)
    if len(_CELL_CACHE) > 16:
        _CELL_CACHE.clear()
    _CELL_CACHE[key] = (bounds, h)
    return Grid(points, h)


#: Mean points per occupied cell for kNN queries (measured fastest on surfaces).
KNN_OCCUPANCY = 9.0

#: A kNN grid whose fullest cell holds more points than this (and than 64 times
#: the target occupancy) is not used: the cloud is too uneven for one cell size
#: (e.g. a dense cluster far from the rest, which the cell-size estimate, quantised
#: over the whole extent, cannot resolve), and grid queries would take quadratic
#: time in that cell. Such clouds take the KD-tree path.
GRID_MAX_POPULATION = 2048


def _grid_for_knn(points, target):
    """The occupancy grid for kNN-type queries, or None when it is unsuitable."""
    grid = _occupancy_grid(points, target)
    if not grid.fits or grid.max_population() > max(GRID_MAX_POPULATION, 64.0 * target):
        return None
    return grid


def _tree(points):
    from scipy.spatial import cKDTree

    return cKDTree(points, leafsize=16, balanced_tree=False, compact_nodes=False)


def _tree_knn(points, k, rows=None, tree=None):
    """(dist, idx) of the k nearest neighbours of points[rows] (all when None), by KD-tree."""
    tree = _tree(points) if tree is None else tree
    q = points if rows is None else points[rows]
    d, i = tree.query(q, k=k, workers=-1)
    return d.reshape(q.shape[0], k), i.reshape(q.shape[0], k).astype(np.int64, copy=False)


def _knn(points, k, want_dist):
    n = points.shape[0]
    out = np.empty((n, k), dtype=np.int64)
    dist = np.empty((n, k)) if want_dist else np.empty((1, 1))
    if n == 0 or k == 0:
        return dist, out
    grid = _grid_for_knn(points, max(KNN_OCCUPANCY, k / 2.0))
    if grid is None:
        return _tree_knn(points, k)
    todo = np.empty(n, dtype=np.bool_)
    knn_grid(grid.sp, grid.order, grid.ukeys, grid.cstart, grid.dims, grid.h, k, out, dist,
             bool(want_dist), todo)
    rows = np.flatnonzero(todo)
    if rows.size:  # far outliers: beyond MAX_RING rings of the grid
        d, i = _tree_knn(points, k, rows)
        out[rows] = i
        if want_dist:
            dist[rows] = d
    return dist, out


def knn(points, k):
    """k nearest neighbours (itself included), int64 (N, k), rows by distance."""
    points = np.ascontiguousarray(points, dtype=np.float64)
    return _knn(points, min(int(k), points.shape[0]), False)[1]


def knn_with_distances(points, k):
    points = np.ascontiguousarray(points, dtype=np.float64)
    return _knn(points, min(int(k), points.shape[0]), True)


def mean_spacing(points):
    points = np.ascontiguousarray(points, dtype=np.float64)
    grid = _grid_for_knn(points, KNN_OCCUPANCY)  # the kNN's grid: calibrated once
    if grid is None:
        return float(_tree_knn(points, 2)[0][:, 1].mean())
    out = np.empty(points.shape[0])
    todo = np.empty(points.shape[0], dtype=np.bool_)
    nearest_other(grid.sp, grid.order, grid.ukeys, grid.cstart, grid.dims, grid.h, out, todo)
    rows = np.flatnonzero(todo)
    if rows.size:  # far outliers
        out[rows] = _tree_knn(points, 2, rows)[0][:, 1]
    return float(out.mean())


# ----------------------------------------------------------------------------- normals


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
        for i in range(ch * n // nch, (ch + 1) * n // nch):
            px, py, pz = points[i, 0], points[i, 1], points[i, 2]
            sx = sy = sz = 0.0
            for t in range(k):
                j = nbr[i, t]
                sx += points[j, 0] - px
                sy += points[j, 1] - py
                sz += points[j, 2] - pz
            mx, my, mz = sx / k, sy / k, sz / k
            c00 = c01 = c02 = c11 = c12 = c22 = 0.0
            for t in range(k):
                j = nbr[i, t]
                dx = points[j, 0] - px - mx
                dy = points[j, 1] - py - my
                dz = points[j, 2] - pz - mz
                c00 += dx * dx
                c01 += dx * dy
                c02 += dx * dz
                c11 += dy * dy
                c12 += dy * dz
                c22 += dz * dz
            if want_cen:
                cen[i, 0] = px + mx
                cen[i, 1] = py + my
                cen[i, 2] = pz + mz
            a[0, 0], a[0, 1], a[0, 2] = c00, c01, c02
            a[1, 0], a[1, 1], a[1, 2] = c01, c11, c12
            a[2, 0], a[2, 1], a[2, 2] = c02, c12, c22
            lam, nx, ny, nz = _min_eig3(a, v)
            if want_lmin:
                lmin[i] = lam / k
            if want_nrm:
                nrm[i, 0] = nx
                nrm[i, 1] = ny
                nrm[i, 2] = nz


_NONE2 = np.empty((1, 3))
_NONE1 = np.empty(1)


def _pca_args(points, nbr, k):
    points = np.ascontiguousarray(points, dtype=np.float64)
    nbr = np.ascontiguousarray(nbr, dtype=np.int64)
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
    """Centroids and unit PCA normals of the kNN rows (featdet.denoise.local_planes)."""
    points, nbr, k = _pca_args(points, nbr, None)
    cen = np.empty((points.shape[0], 3))
    nrm = np.empty((points.shape[0], 3))
    if k:
        knn_pca(points, nbr, k, cen, nrm, _NONE1, True, True, False)
    return cen, nrm


def plane_residuals(points, nbr, k):
    """sqrt of the smallest covariance eigenvalue of the first k neighbours
    (featdet.adaptive.plane_residuals)."""
    points, nbr, k = _pca_args(points, nbr, k)
    lmin = np.empty(points.shape[0])
    if k:
        knn_pca(points, nbr, k, _NONE2, _NONE2, lmin, False, False, True)
    return np.sqrt(np.maximum(lmin, 0.0))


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
def _find(parent, x):
    while parent[x] != x:
        parent[x] = parent[parent[x]]
        x = parent[x]
    return x


@njit(**_PJIT)
def _flatten(parent, root):
    """root[v] = the root of v in the union-find forest ``parent``; then parent = root."""
    n = parent.size
    for v in prange(n):
        x = np.int64(v)  # a prange index may be unsigned: uint64 and int64 unify to float64
        while parent[x] != x:
            x = parent[x]
        root[v] = x
    for v in prange(n):
        parent[v] = root[v]


@njit(inline="always", **_JIT)
def _edge_better(cost, key, bc, bk):
    """(cost, key) < (bc, bk): edges ordered by cost, then by (min id, max id)."""
    return cost < bc or (cost == bc and key < bk)


_NO_EDGE = np.int64(2**62)


def mst_orient_signs(points, normals, nbr):
    """Signs (+1/-1) orienting ``normals`` by MST propagation (see _mst_orient_signs)."""
    points = np.ascontiguousarray(points, dtype=np.float64)
    normals = np.ascontiguousarray(normals, dtype=np.float64)
    nbr = np.ascontiguousarray(nbr, dtype=np.int64)
    return _mst_orient_signs(points, normals, nbr, max(1, min(get_num_threads(), 4)))


@njit(**_PJIT)
def _mst_orient_signs(points, normals, nbr, nblk):
    """Signs (+1/-1) orienting ``normals`` by MST propagation, as normals.orient_mst.

    Borůvka over the symmetric kNN graph with cost 1 - |n_i.n_j| + eps, edges ordered
    by (cost, min id, max id), so the tree is unique; one seed per component (its
    highest point, lowest id on ties; its normal made z >= 0), then a BFS.

    Each round scans the edges still leaving their component, in parallel over row
    blocks; every block keeps its own best edge per component (an edge (i, j) is a
    candidate of both components), merged after the scan. Edges found inside a
    component are swapped out of their row for good (components only merge).
    """
    n, k = nbr.shape
    uf = np.arange(n)
    comp = np.arange(n)
    bc = np.empty((nblk, n))
    bk = np.empty((nblk, n), dtype=np.int64)
    tu = np.empty(max(n - 1, 1), dtype=np.int64)
    tv = np.empty(max(n - 1, 1), dtype=np.int64)
    ntree = 0
    nb = np.empty((n, k), dtype=np.int32)
    act = np.zeros(n, dtype=np.int64)
    for i in prange(n):
        c = 0
        for t in range(k):
            j = nbr[i, t]
            if j != i and j >= 0:
                nb[i, c] = j
                c += 1
        act[i] = c
    while True:
        _flatten(uf, comp)
        for blk in prange(nblk):
            bcb = bc[blk]
            bkb = bk[blk]
            for v in range(n):
                bcb[v] = np.inf
                bkb[v] = _NO_EDGE
            for i in range(blk * n // nblk, (blk + 1) * n // nblk):
                ci = comp[i]
                nix, niy, niz = normals[i, 0], normals[i, 1], normals[i, 2]
                t = 0
                c = act[i]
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
                    key = (min(i, j) << 32) | max(i, j)
                    if _edge_better(cost, key, bcb[ci], bkb[ci]):
                        bcb[ci] = cost
                        bkb[ci] = key
                    if _edge_better(cost, key, bcb[cj], bkb[cj]):
                        bcb[cj] = cost
                        bkb[cj] = key
                act[i] = c
        merged = 0
        for c in range(n):
            if comp[c] != c:
                continue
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
            ru = _find(uf, u)
            rw = _find(uf, w)
            if ru != rw:
                uf[ru] = rw
                tu[ntree] = u
                tv[ntree] = w
                ntree += 1
                merged += 1
        if merged == 0:
            break
    for v in range(n):
        comp[v] = _find(uf, v)
    # tree adjacency (CSR)
    deg = np.zeros(n + 1, dtype=np.int64)
    for e in range(ntree):
        deg[tu[e] + 1] += 1
        deg[tv[e] + 1] += 1
    for v in range(n):
        deg[v + 1] += deg[v]
    adj = np.empty(2 * ntree, dtype=np.int64)
    fill = deg[:n].copy()
    for e in range(ntree):
        adj[fill[tu[e]]] = tv[e]
        fill[tu[e]] += 1
        adj[fill[tv[e]]] = tu[e]
        fill[tv[e]] += 1
    # seeds: highest z per component, lowest id on ties
    seed = np.full(n, -1, dtype=np.int64)
    for v in range(n):
        c = comp[v]
        if seed[c] < 0 or points[v, 2] > points[seed[c], 2]:
            seed[c] = v
    sign = np.zeros(n)
    queue = np.empty(n, dtype=np.int64)
    for c in range(n):
        s = seed[c]
        if s < 0:
            continue
        sign[s] = -1.0 if normals[s, 2] < 0 else 1.0
        head = 0
        tail = 1
        queue[0] = s
        while head < tail:
            u = queue[head]
            head += 1
            for e in range(deg[u], deg[u + 1]):
                w = adj[e]
                if sign[w] == 0.0:
                    dot = normals[w, 0] * normals[u, 0] + normals[w, 1] * normals[u, 1] + normals[w, 2] * normals[u, 2]
                    sign[w] = -sign[u] if dot < 0 else sign[u]
                    queue[tail] = w
                    tail += 1
    return sign


# ----------------------------------------------------------------------------- saliency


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


# ----------------------------------------------------------------------------- splitting


_POS_BITS = 22  # split keys: azimuth << 22 | position (rows below 4M entries)
_QSCALE = float(np.int64(1) << (_QBITS - 2))  # diamond angle in [0, 4) -> [0, 2**40)


@njit(inline="always", **_JIT)
def _diamond(x, y):
    """A monotone stand-in for the angle of (x, y) in [0, 4): quarter turn = 1.

    Exactly +2 (mod 4) for (-x, -y), so half-turn windows are windows of width 2.
    """
    if y >= 0.0:
        if x >= 0.0:
            return y / (x + y)
        return 1.0 - x / (y - x)
    if x < 0.0:
        return 2.0 - y / (-x - y)
    return 3.0 + x / (x - y)


@njit(fastmath={"reassoc", "nsz"}, **_JIT)  # not inlined: SIMD sums; no FMA contraction,
def _half_sums(xs, ys, hs, mo, xj, yj):  # so the side of j itself is exactly 0, as below
    """Sums of heights and counts of the two closed halves cut by the plane of j."""
    sp = 0.0
    sm = 0.0
    cp = 0
    cm = 0
    for q in range(mo):
        side = xj * ys[q] - yj * xs[q]
        sp += hs[q] if side >= 0.0 else 0.0
        sm += hs[q] if side <= 0.0 else 0.0
        cp += side >= 0.0
        cm += side <= 0.0
    return sp, cp, sm, cm


@njit(inline="always", **_JIT)
def _best_half_brute(xs, ys, hs, mo, ax_sum, ax_cnt):
    """(j, +1 or -1) of the first half of largest value, O(mo^2) (short rows)."""
    best = -1.0
    wj = 0
    wsign = 1.0
    for j in range(mo):
        sp, cp, sm, cm = _half_sums(xs, ys, hs, mo, xs[j], ys[j])
        val = abs(sp + ax_sum) / (cp + ax_cnt)
        if val > best:
            best = val
            wj = j
            wsign = 1.0
        val = abs(sm + ax_sum) / (cm + ax_cnt)
        if val > best:
            best = val
            wj = j
            wsign = -1.0
    return wj, wsign


#: Rows of at most this many off-axis neighbours are split by brute force (O(K^2) but
#: vectorised, cheaper than sorting below ~100), longer ones by the azimuth sweep.
SPLIT_BRUTE_MAX = 96


def split_rows(points, normals, indptr, indices, mask, rows, kmax, new_mask, brute_max=None):
    """featdet.splitting.split_sweep (see _split_rows)."""
    brute_max = SPLIT_BRUTE_MAX if brute_max is None else int(brute_max)
    return _split_rows(points, normals, indptr, indices, mask, rows, kmax, new_mask, brute_max)


@njit(**_PJIT)
def _split_rows(points, normals, indptr, indices, mask, rows, kmax, new_mask, brute_max):
    """The splitting of featdet.splitting.split_sweep, one row per iteration.

    Rows with at most ``brute_max`` off-axis neighbours evaluate every half by its
    definition (the side of p_q for the plane of p_j is the sign of
    (a x u_j).u_q = x_j y_q - y_j x_q in the basis e1, e2; points on the plane in
    both halves), which for short rows is cheaper than sorting. Longer rows sweep,
    as the NumPy sweep: axis through p_i and c_i (n_i when they coincide), azimuths
    around it quantised to 2**40 steps per turn, each neighbour p_j's two halves the
    closed half-turn windows starting and ending at its azimuth (points on the axis
    in both), the first maximum of |sum of heights| / count in entry order ("+"
    before "-"). The azimuth is the diamond angle of (u.e1, u.e2), not atan2: the
    same order and the same half-turns, 5x cheaper. Windows come from prefix sums
    over the azimuth-sorted, doubled circle, their ends found by two pointers.
    """
    nr = rows.size
    nch = min(nr, 1024) if nr > 0 else 1
    posmask = (np.int64(1) << _POS_BITS) - 1
    for ch in prange(nch):
        km = max(kmax, 1)
        ent = np.empty(km, dtype=np.int64)
        d = np.empty((km, 3))
        hgt = np.empty(km)
        onax = np.empty(km, dtype=np.bool_)
        offi = np.empty(km, dtype=np.int64)
        ck = np.empty(km, dtype=np.int64)
        cv = np.empty(km, dtype=np.int64)
        keys2 = np.empty(2 * km, dtype=np.int64)
        pref = np.empty(2 * km + 1)
        wlp = np.empty(km, dtype=np.int64)
        whp = np.empty(km, dtype=np.int64)
        wlm = np.empty(km, dtype=np.int64)
        whm = np.empty(km, dtype=np.int64)
        xs = np.empty(km)
        ys = np.empty(km)
        hs = np.empty(km)
        for t in range(ch * nr // nch, (ch + 1) * nr // nch):
            i = rows[t]
            m = 0
            for e in range(indptr[i], indptr[i + 1]):
                if mask[e]:
                    ent[m] = e
                    m += 1
            if m == 0:
                continue
            px, py, pz = points[i, 0], points[i, 1], points[i, 2]
            sx = sy = sz = 0.0
            scale2 = 0.0
            for a in range(m):
                j = indices[ent[a]]
                dx = points[j, 0] - px
                dy = points[j, 1] - py
                dz = points[j, 2] - pz
                d[a, 0] = dx
                d[a, 1] = dy
                d[a, 2] = dz
                sx += dx
                sy += dy
                sz += dz
                scale2 = max(scale2, dx * dx + dy * dy + dz * dz)
            scale = math.sqrt(scale2)
            ox, oy, oz = sx / m, sy / m, sz / m
            nx, ny, nz = normals[i, 0], normals[i, 1], normals[i, 2]
            length = math.sqrt(ox * ox + oy * oy + oz * oz)
            if length > _AXIS_TOL * scale:
                ax, ay, az = ox / length, oy / length, oz / length
            else:
                ax, ay, az = nx, ny, nz
            # basis e1, e2 with e1 x e2 = axis (as splitting._basis)
            if abs(ax) < 0.9:
                hx, hy, hz = 1.0, 0.0, 0.0
            else:
                hx, hy, hz = 0.0, 1.0, 0.0
            e1x = ay * hz - az * hy
            e1y = az * hx - ax * hz
            e1z = ax * hy - ay * hx
            e1n = math.sqrt(e1x * e1x + e1y * e1y + e1z * e1z)
            e1x /= e1n
            e1y /= e1n
            e1z /= e1n
            e2x = ay * e1z - az * e1y
            e2y = az * e1x - ax * e1z
            e2z = ax * e1y - ay * e1x
            ax_sum = 0.0
            ax_cnt = 0
            mo = 0
            tol2 = (_AXIS_TOL * scale) ** 2  # |u| <= tol, compared squared
            for a in range(m):
                dx, dy, dz = d[a, 0], d[a, 1], d[a, 2]
                da = dx * ax + dy * ay + dz * az
                ux = dx - da * ax
                uy = dy - da * ay
                uz = dz - da * az
                h = dx * nx + dy * ny + dz * nz
                hgt[a] = h
                if ux * ux + uy * uy + uz * uz <= tol2:
                    onax[a] = True
                    ax_sum += h
                    ax_cnt += 1
                else:
                    onax[a] = False
                    u1 = ux * e1x + uy * e1y + uz * e1z
                    u2 = ux * e2x + uy * e2y + uz * e2z
                    xs[mo] = u1
                    ys[mo] = u2
                    hs[mo] = h
                    if brute_max < kmax:  # rows may be long: azimuth keys for the sweep
                        dia = _diamond(u1, u2)
                        qq = np.int64(math.floor(dia * _QSCALE))
                        qq = min(max(qq, np.int64(0)), _FULL - 1)
                        ck[mo] = (qq << _POS_BITS) | mo  # unique keys: a stable order by azimuth
                    offi[mo] = a
                    mo += 1
            if mo == 0:
                continue  # no plane is defined: the row keeps its neighbourhood
            if mo <= brute_max:
                # Short rows: every half by its definition, side = (a x u_j).u_q (exact ties).
                wj, wsign = _best_half_brute(xs, ys, hs, mo, ax_sum, ax_cnt)
                xj, yj = xs[wj], ys[wj]
                for a in range(m):
                    new_mask[ent[a]] = onax[a]
                for o in range(mo):
                    side = xj * ys[o] - yj * xs[o]
                    if side * wsign >= 0.0:
                        new_mask[ent[offi[o]]] = True
                continue
            _sort_keys(ck, mo)
            for p in range(mo):
                cv[p] = ck[p] & posmask  # position (entry order) of the p-th by azimuth
            acc = 0.0
            pref[0] = 0.0
            for p in range(2 * mo):
                sp_ = p - mo if p >= mo else p
                keys2[p] = (ck[sp_] >> _POS_BITS) + (_FULL if p >= mo else 0)
                acc += hgt[offi[cv[sp_]]]
                pref[p + 1] = acc
            n2 = 2 * mo
            lo_p = 0
            hi_p = 0
            lo_m = 0
            hi_m = 0
            for s_ in range(mo):
                qj = keys2[s_]
                while keys2[lo_p] < qj:
                    lo_p += 1
                while hi_p < n2 and keys2[hi_p] <= qj + _HALF:
                    hi_p += 1
                while lo_m < n2 and keys2[lo_m] < qj + _HALF:
                    lo_m += 1
                while hi_m < n2 and keys2[hi_m] <= qj + _FULL:
                    hi_m += 1
                o = cv[s_]
                wlp[o] = lo_p
                whp[o] = hi_p
                wlm[o] = lo_m
                whm[o] = hi_m
            best = -1.0
            blo = 0
            bhi = 0
            for o in range(mo):  # entry order
                val = abs(pref[whp[o]] - pref[wlp[o]] + ax_sum) / (whp[o] - wlp[o] + ax_cnt)
                if val > best:
                    best = val
                    blo = wlp[o]
                    bhi = whp[o]
                val = abs(pref[whm[o]] - pref[wlm[o]] + ax_sum) / (whm[o] - wlm[o] + ax_cnt)
                if val > best:
                    best = val
                    blo = wlm[o]
                    bhi = whm[o]
            for a in range(m):
                new_mask[ent[a]] = onax[a]
            for p in range(blo, bhi):
                sp_ = p - mo if p >= mo else p
                new_mask[ent[offi[cv[sp_]]]] = True
    return new_mask


# ----------------------------------------------------------------------------- boundary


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


# ----------------------------------------------------------------------------- spatial order


@njit(inline="always", **_JIT)
def _spread3(v):
    """Spread the low 21 bits of v to every third bit."""
    v &= 0x1FFFFF
    v = (v | (v << 32)) & 0x1F00000000FFFF
    v = (v | (v << 16)) & 0x1F0000FF0000FF
    v = (v | (v << 8)) & 0x100F00F00F00F00F
    v = (v | (v << 4)) & 0x10C30C30C30C30C3
    v = (v | (v << 2)) & 0x1249249249249249
    return v


@njit(**_PJIT)
def morton_keys(points, lo, scale):
    """Z-order keys of points quantised to 2**21 steps per axis over the bounding cube."""
    n = points.shape[0]
    out = np.empty(n, dtype=np.int64)
    top = np.int64((1 << 21) - 1)
    for i in prange(n):
        qx = min(max(np.int64((points[i, 0] - lo[0]) * scale), np.int64(0)), top)
        qy = min(max(np.int64((points[i, 1] - lo[1]) * scale), np.int64(0)), top)
        qz = min(max(np.int64((points[i, 2] - lo[2]) * scale), np.int64(0)), top)
        out[i] = _spread3(qx) | (_spread3(qy) << 1) | (_spread3(qz) << 2)
    return out


def spatial_order(points):
    """Permutation putting points in grid order: cells of the kNN grid (about
    KNN_OCCUPANCY points each) in row-major order, int64 (N,).

    Every later grid (kNN, radius, boundary) then reads and writes the arrays in
    nearly sequential order, and CSR neighbours are close in memory.
    """
    points = np.ascontiguousarray(points, dtype=np.float64)
    if points.shape[0] == 0:
        return np.zeros(0, dtype=np.int64)
    grid = _grid_for_knn(points, KNN_OCCUPANCY)
    return morton_order(points) if grid is None else grid.order


def morton_order(points):
    """Permutation putting points in Z order (Morton), int64 (N,)."""
    points = np.ascontiguousarray(points, dtype=np.float64)
    if points.shape[0] == 0:
        return np.zeros(0, dtype=np.int64)
    bounds = _bounds(points)
    lo = bounds[0]
    ext = float((bounds[1] - lo).max())
    scale = ((1 << 21) - 1) / ext if ext > 0 else 0.0
    if not math.isfinite(scale):  # subnormal extent
        scale = 0.0
    return np.argsort(morton_keys(points, lo, scale), kind="stable")


# ----------------------------------------------------------------------------- warm-up


_WARM: dict[str, float] = {}


def warm_up(omp_wait_policy: str | None = "PASSIVE") -> float:
    """Load (or compile, the first time on a machine) every kernel; seconds taken.

    Call it once per process before timing-sensitive work, e.g. in each service
    worker's initializer: afterwards no job pays for compilation or cache loading.
    Idempotent: later calls return at once.

    ``omp_wait_policy`` sets ``OMP_WAIT_POLICY`` (unless the environment already does)
    before the first parallel kernel starts the OpenMP threads. ``"PASSIVE"`` (the
    default, for service workers: several processes share the cores) makes idle
    threads sleep instead of spinning: 20K-point jobs from 4 clients on 2 workers
    went from 6.3 to 9.7 jobs/s on 2 cores. A lone process (the CLI, which does not
    call this) is ~0.1 s faster at 200K points with spinning threads; pass None to
    leave the policy alone.
    """
    if "seconds" in _WARM:
        return 0.0
    if omp_wait_policy:
        os.environ.setdefault("OMP_WAIT_POLICY", omp_wait_policy)
    t0 = time.perf_counter()
    from . import boundary, neighbors, normals, saliency, splitting
    from . import _backend

    saved = _backend.BACKEND
    _backend.BACKEND = "numba"
    try:
        rng = np.random.default_rng(0)
        pts = rng.random((300, 3))
        pts[:, 2] *= 0.05
        neighbors.spatial_order(pts)
        neighbors.mean_spacing(pts)
        nb = neighbors.knn(pts, 8)
        knn_with_distances(pts, 3)
        raw = normals.covariance_normals(pts, nb)
        nrm = normals.orient_mst(pts, raw, nb)
        ip, ind = neighbors.radius_neighbors(pts, 0.15)
        neighbors.radius_neighbors(pts, 0.15, queries=pts[:7])
        saliency.weight_terms(pts, nrm, ip, ind)
        mask = np.ones(ind.size, dtype=bool)
        saliency.centroid_projection(pts, nrm, ip, ind, mask)
        saliency.centroid_offsets(pts, ip, ind)
        saliency.centroid_offsets(pts, ip, ind, mask)
        splitting.split_sweep(pts, nrm, ip, ind, mask, np.arange(0, 300, 2))
        boundary.detect_boundary(pts, 0.3, 0.5)
        boundary.voting_tensors(pts, 0.3)
        saliency.centroid_projection_wide(pts, nrm, 0.3)
        boundary.boundary_scores(np.eye(3)[None].repeat(2, 0))
        local_planes(pts, nb)
        plane_residuals(pts, nb, 5)
    finally:
        _backend.BACKEND = saved
    # Everything loaded so far lives as long as the process: keep the cyclic GC from
    # walking it in every later full collection (a service worker's jobs run faster).
    gc.freeze()
    _WARM["seconds"] = time.perf_counter() - t0
    return _WARM["seconds"]

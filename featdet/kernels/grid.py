"""Uniform grids for the neighbour searches, and the block gathering they share.

:class:`Grid` buckets points in cubic cells, sorted by cell, the coordinates copied per
coordinate (SoA). Kernels loop over cells: the candidates of a cell's block (3x3x3
cells; 5x5x5 half-size cells for the boundary ball) are gathered once into contiguous
scratch, and every query of the cell runs one branch-free, vectorised loop over them.
Column ranges come from cursors that only move forward (cells are visited in key
order), not from binary searches. :func:`_occupancy_grid` chooses the cell side of the
kNN-type grids from the occupancy of Morton cells (:func:`morton_keys`).

Every point of a cell has the same candidate block (the 3x3x3 cells around it), so the
grid kernels loop over cells: the block's coordinates are copied once per cell into
contiguous scratch (bx, by, bz; bi = sorted ids), and each query of the cell then runs
one branch-free loop over it, which LLVM vectorises.
"""

from __future__ import annotations

import math

import numpy as np
from numba import prange

from . import sort as _sort
from ._jit import _FM, _JIT, _PJIT, njit
from .sort import stable_argsort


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

    def __init__(self, points: np.ndarray, h: float, pad: int = 2, frame: tuple | None = None):
        points = np.ascontiguousarray(points, dtype=np.float64)
        if frame is None:
            frame = grid_frame(_bounds(points), h, pad)
        # frame (:func:`grid_frame`): another point set's, e.g. a whole cloud's for a part of
        # it; its cells, keys and queries are then the whole cloud grid's.
        self.h, self.lo, self.dims, self.params, self.coarsened, self.span = frame
        dims = self.dims
        keys = cell_keys(points, self.params, dims)
        self.order, skeys = stable_argsort(keys, with_keys=True)
        self.ukeys, self.cstart = _unique_sorted(skeys)
        del skeys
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


def grid_frame(bounds: np.ndarray, h: float, pad: int = 2) -> tuple:
    """The cells of a :class:`Grid` of side ``h`` over points with ``bounds`` (2, 3):
    (h, lo, dims, params, coarsened, span), as its attributes."""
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
    span = float(ext.max()) / h  # cells along the longest axis
    dims = (np.floor(ext / h).astype(np.int64) + 1 + 2 * pad).astype(np.int64)
    # params: origin shifted by pad cells, so that cell = floor((x - lo) / h) + 2
    params = np.array([lo[0] - (pad - 2) * h, lo[1] - (pad - 2) * h, lo[2] - (pad - 2) * h, 1.0 / h],
                      dtype=np.float64)
    return h, lo, dims, params, h > h0, span


def id_dtype(n: int):
    """dtype of point ids for a cloud of ``n`` points: int32 (half the memory of int64)
    below 2**31 points, as the CSR ids; int64 beyond."""
    return np.int32 if n < 2**31 else np.int64


def ids(a):
    """Neighbour ids ``a`` as the kernels take them: C-contiguous int32 or int64 (no
    copy when they are), else copied to int64."""
    if a.dtype in (np.int32, np.int64) and a.flags.c_contiguous:
        return a
    return np.ascontiguousarray(a, dtype=np.int64)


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
    return _gather_key(ukeys[c], ring, offs, ukeys, cstart, clo, chi, rlo, rhi, X, Y, Z, bx, by, bz, bi)


@njit(inline="always", **_JIT)
def _gather_key(key, ring, offs, ukeys, cstart, clo, chi, rlo, rhi, X, Y, Z, bx, by, bz, bi):
    """:func:`_gather_cell` for the block around the cell of key ``key`` (occupied or
    not: e.g. a query's cell in the points' grid); keys of successive calls must not
    decrease (:func:`_cursor_ranges`)."""
    m = _cursor_ranges(key, offs, ukeys, cstart, clo, chi, rlo, rhi, ring)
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


#: Cell sides chosen by :func:`_occupancy_grid`, by (N, target): (bounds, h). The queries
#: (kNN, radius) give exact results with any cell side, so a stale entry costs them only speed;
#: the grid's *order* depends on the side, so :func:`featdet.kernels.order.spatial_order` never
#: reads an entry (``fresh``): a hit left by another cloud of the same N and nearly the same
#: bounds (a tiled run's moved cloud) would change the detection's point order, and with it the
#: labels, depending on what ran before in the process (docs/reliability.md).
_CELL_CACHE: dict = {}


def _occupancy_grid(points, target: float, fresh: bool = False) -> Grid:
    """A grid whose occupied cells hold about ``target`` points on average (the side:
    :func:`occupancy_cell_side`; ``fresh``: as there)."""
    return Grid(points, occupancy_cell_side(points, target, fresh=fresh))


def occupancy_cell_side(points, target: float, fresh: bool = False) -> float:
    """The cell side of a grid whose occupied cells hold about ``target`` points on average.

    The occupancy of every power-of-two cell size is counted in one pass over the
    sorted Morton keys; the cell side is interpolated between the two levels around
    ``target`` with the local dimension they imply (2 on a surface, 3 in a volume).
    The side is remembered for clouds of the same size and (nearly) the same bounds,
    e.g. the same points in another order, or slightly moved. ``fresh``: computed from
    ``points`` alone, never a remembered side (and then remembered): a function of the
    points, for a caller whose result (not only its speed) depends on the side.
    """
    n = points.shape[0]
    bounds = _bounds(points)
    lo = bounds[0]
    ext = float((bounds[1] - lo).max())
    if n < 2 or not ext > 0:
        return ext or 1.0
    key = (n, float(target))
    hit = _CELL_CACHE.get(key)
    if not fresh and hit is not None and np.abs(hit[0] - bounds).max() <= 1e-3 * ext:
        return hit[1]
    quantum = ext / ((1 << 21) - 1)
    if not quantum > 1e-300:  # subnormal extent: one cell (1 / quantum would overflow)
        return ext
    keys = morton_keys(points, lo, 1.0 / quantum)
    if not bool(np.all(keys[1:] >= keys[:-1])):
        keys.sort()  # in place: the keys are this function's own (memory)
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
    return h


#: Mean points per occupied cell for kNN queries (measured fastest on surfaces).
KNN_OCCUPANCY = 9.0


#: A kNN grid whose fullest cell holds more points than this (and than 64 times
#: the target occupancy) is not used: the cloud is too uneven for one cell size
#: (e.g. a dense cluster far from the rest, which the cell-size estimate, quantised
#: over the whole extent, cannot resolve), and grid queries would take quadratic
#: time in that cell. Such clouds take the KD-tree path.
GRID_MAX_POPULATION = 2048


#: The kNN grid of a cloud in its grid order, kept by :func:`keep_ordered_grid` until
#: :func:`forget_kept_grids`: [(target, Grid)] or [].
_KEPT: list = []


def keep_ordered_grid(grid: Grid, target: float) -> None:
    """Keep the grid that ``_grid_for_knn(points[grid.order], target)`` would build (from
    RADIX_MIN points): the same cells, keys and coordinates (``grid.sp`` *is*
    ``points[grid.order].T``), its order the identity. The kNN queries on the ordered
    points then reuse it instead of bucketing the cloud again (~0.1 s a million points);
    the caller forgets it when they are done (memory: 32 bytes a point)."""
    _KEPT.clear()
    n = grid.order.size
    if n < _sort.RADIX_MIN:
        return
    kept = Grid.__new__(Grid)
    for name in Grid.__slots__:
        setattr(kept, name, getattr(grid, name))
    kept.order = np.arange(n)
    _KEPT.append((float(target), kept))


def forget_kept_grids() -> None:
    """Drop the grid of :func:`keep_ordered_grid`."""
    _KEPT.clear()


@njit(**_PJIT)
def _same_coordinates(points, sp):
    """Whether points[i, c] == sp[c, i] for every point i and axis c."""
    n = points.shape[0]
    nch = min(n, 64) if n > 0 else 1
    bad = np.zeros(nch, dtype=np.bool_)
    for ch in prange(nch):
        for i in range(ch * n // nch, (ch + 1) * n // nch):
            if points[i, 0] != sp[0, i] or points[i, 1] != sp[1, i] or points[i, 2] != sp[2, i]:
                bad[ch] = True
                break
    # A loop, not bad.any(): that one's cached environment would import numba.np.arraymath
    # (and with it scipy.linalg) into the process (featdet.kernels._jit.KernelCache).
    for ch in range(nch):
        if bad[ch]:
            return False
    return True


def _kept_grid(points, target):
    """The kept grid when it is ``points``' (the same coordinates in the same order)."""
    if not _KEPT or _KEPT[0][0] != float(target):
        return None
    grid = _KEPT[0][1]
    if grid.sp.shape[1] != points.shape[0] or not _same_coordinates(points, grid.sp):
        return None
    return grid


def _grid_for_knn(points, target, fresh: bool = False):
    """The occupancy grid for kNN-type queries, or None when it is unsuitable (``fresh``: its
    side computed from ``points`` alone, :func:`occupancy_cell_side`)."""
    kept = _kept_grid(points, target)
    if kept is not None:  # suitable: it was checked when it was built
        return kept
    grid = _occupancy_grid(points, target, fresh)
    if not grid.fits or grid.max_population() > max(GRID_MAX_POPULATION, 64.0 * target):
        return None
    return grid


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

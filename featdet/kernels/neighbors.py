# Long file: the grid k-NN kernels (whole cloud, chosen rows, rows by parts) share the grid, the band shortlist and the ring search; each keeps SciPy's KD-tree as its reference
"""Radius balls, k nearest neighbours and the mean spacing (behind featdet.neighbors).

k-nearest queries grow the block ring by ring until the k-th distance is covered, up
to MAX_RING rings; the few queries not settled by then (far outliers) take a scan of the
whole cloud when they are few against it (:func:`far_rows_scan`), else SciPy's KD-tree, and
clouds a grid does not suit take the KD-tree: the same results. Results come
out in the caller's point order.
"""

from __future__ import annotations

import math

import numpy as np
from numba import prange

from ._jit import _JIT, _PJIT, njit
from .grid import (GRID_MAX_POPULATION, GRID_MAX_SPAN, Grid, KNN_OCCUPANCY, _block_ranges, _bounds, _buf_count, _buf_d2, _gather_cell,
                   _gather_key, _grid_for_knn, _kept_grid, _key_cell, _query_cells_valid, _scan_buffers, _unique_sorted,
                   cell_keys, grid_frame, id_dtype, occupancy_cell_side)
from .sort import _sort_pairs, stable_argsort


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
        offs, rlo, rhi, clo, chi, bx, by, bz, bi = _scan_buffers(dims, 1)
        for c in range(ch * ncq // nch, (ch + 1) * ncq // nch):
            cx, cy, cz = _key_cell(qkeys[c], dims)
            if not _query_cells_valid(cx, cy, cz, dims):
                for a in range(qstart[c], qstart[c + 1]):
                    counts[a] = 0  # farther than h from every point
                continue
            pop, bx, by, bz, bi = _gather_key(qkeys[c], 1, offs, ukeys, cstart, clo, chi, rlo, rhi, X, Y, Z,
                                              bx, by, bz, bi)
            for a in range(qstart[c], qstart[c + 1]):
                counts[a] = _buf_count(bx, by, bz, pop, Q[0, a], Q[1, a], Q[2, a], r2)
    return counts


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
        offs, rlo, rhi, clo, chi, bx, by, bz, bi = _scan_buffers(dims, 1)
        d2, dbuf, ibuf = _pair_buffers(bx.size)
        for c in range(ch * ncq // nch, (ch + 1) * ncq // nch):
            cx, cy, cz = _key_cell(qkeys[c], dims)
            if not _query_cells_valid(cx, cy, cz, dims):
                continue
            pop, bx, by, bz, bi = _gather_key(qkeys[c], 1, offs, ukeys, cstart, clo, chi, rlo, rhi, X, Y, Z,
                                              bx, by, bz, bi)
            if d2.size < pop:
                d2, dbuf, ibuf = _pair_buffers(bx.size)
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


@njit(inline="always", **_JIT)
def _pair_buffers(cap):
    """Squared distances of a block's candidates (cap) and the (distance, id) pairs
    compacted from them (cap + 1: the branch-free compaction writes one past)."""
    return np.empty(cap), np.empty(cap + 1), np.empty(cap + 1, dtype=np.int64)


def _query_cells(grid, queries):
    """Queries sorted by the grid's cells: (Q (3, q), qkeys, qstart, qrow)."""
    if queries is None:
        return grid.sp, grid.ukeys, grid.cstart, grid.order
    qs = np.ascontiguousarray(queries, dtype=np.float64).reshape(-1, 3)
    keys = cell_keys(qs, grid.params, grid.dims)
    qrow = stable_argsort(keys)
    qkeys, qstart = _unique_sorted(keys[qrow])
    return np.ascontiguousarray(qs[qrow].T), qkeys, qstart, qrow


def radius_csr(points, radius, queries=None, sort=True, frame=None):
    """CSR radius balls (open), as featdet.neighbors.radius_neighbors; None when a grid of cells
    of side ``radius`` does not fit the cloud (:attr:`Grid.fits`: far outliers; the caller takes
    the KD-tree). ``frame``: the cells of another cloud's grid (:func:`radius_parts`: a part's)."""
    points = np.ascontiguousarray(points, dtype=np.float64)
    nq = points.shape[0] if queries is None else len(queries)
    if points.shape[0] == 0 or nq == 0:
        return np.zeros(nq + 1, dtype=np.int64), np.zeros(0, dtype=np.int32)
    grid = Grid(points, radius, frame=frame)
    if not grid.fits:
        return None
    Q, qkeys, qstart, qrow = _query_cells(grid, queries)
    r2 = float(radius) ** 2
    counts_sorted = ball_count(Q, qkeys, qstart, grid.sp, grid.ukeys, grid.cstart, grid.dims, r2,
                               np.empty(nq, dtype=np.int64))
    counts = np.empty(nq, dtype=np.int64)
    counts[qrow] = counts_sorted
    del counts_sorted
    indptr = np.zeros(nq + 1, dtype=np.int64)
    np.cumsum(counts, out=indptr[1:])
    del counts  # memory: 16 bytes a query fewer while the balls are filled
    indices = np.empty(int(indptr[-1]), dtype=np.int32)
    ball_fill(Q, qkeys, qstart, qrow, grid.sp, grid.order, grid.ukeys, grid.cstart, grid.dims, r2,
              indptr, indices, bool(sort))
    return indptr, indices


def radius_parts(points, radius, queries, sort, boxes):
    """:func:`radius_csr` of ``queries`` (Q, 3) from the cloud grid's cells one box of ``boxes``
    (a tiled run's kd cells) at a time, never the whole grid (~40 bytes a point): per box,
    (which, indptr, indices): its queries and their balls (cloud ids); None where radius_csr
    is. A box's queries search a grid of the cells within one ring of theirs in the whole
    grid's frame: the same points in the same order, so the rows are radius_csr's bit for
    bit (:func:`featdet.neighbors.joined_rows` joins them; ``tests/test_tiling.py``)."""
    points = np.ascontiguousarray(points, dtype=np.float64)
    x = np.ascontiguousarray(queries, dtype=np.float64).reshape(-1, 3)
    if points.shape[0] == 0 or x.shape[0] == 0:
        return []
    frame = grid_frame(_bounds(points), radius)  # Grid(points, radius)'s
    if frame[4] or frame[5] > GRID_MAX_SPAN:  # coarsened, or too many cells: not Grid.fits
        return None
    out = []
    for mine, part in _box_parts(points, x, boxes, frame[3], frame[2], 1):
        ip, ind = radius_csr(points[part], radius, x[mine], sort, frame)
        out.append((mine, ip, part[ind].astype(np.int32, copy=False)))
    return out


#: Queries tested against a box at a time by :func:`_box_parts` (its temporaries ~33 bytes each).
BOX_TEST_CHUNK = 1 << 20


def _box_parts(points, x, boxes, params, dims, ring, rows=None):
    """Yields (which, part) per box (lo, hi): the queries ``x`` (M, 3) it holds (in the first box
    that does; ascending) and the cloud ids (ascending) of the points whose cell (grid frame
    ``params``, ``dims``) lies within ``ring`` cells of theirs. ValueError: a query in no box.
    ``rows`` (M,): the queries are ``x[rows]``, gathered :data:`BOX_TEST_CHUNK` at a time (never
    the (M, 3) copy: 24 bytes a query, the whole cloud's in a tiled run's 17-NN rows)."""
    m = x.shape[0] if rows is None else rows.size
    todo = np.ones(m, dtype=np.bool_)
    mask = np.empty(points.shape[0], dtype=np.bool_)
    for lo, hi in boxes:
        mine = []
        for s in range(0, m, BOX_TEST_CHUNK):
            xs = x[s : s + BOX_TEST_CHUNK] if rows is None else x[rows[s : s + BOX_TEST_CHUNK]]
            mine.append(s + np.flatnonzero(todo[s : s + BOX_TEST_CHUNK] & np.all((xs >= lo) & (xs <= hi), axis=1)))
            del xs
        mine = np.concatenate(mine) if mine else np.zeros(0, np.int64)
        if mine.size == 0:
            continue
        todo[mine] = False
        qk = cell_keys(x[mine] if rows is None else x[rows[mine]], params, dims)
        cells = np.stack([qk // (dims[1] * dims[2]), (qk // dims[2]) % dims[1], qk % dims[2]], axis=1)
        cmin = (cells.min(axis=0) - ring).astype(np.float64)
        cmax = (cells.max(axis=0) + ring).astype(np.float64)
        del qk, cells  # not held while the box is searched (32 bytes a query)
        yield mine, np.flatnonzero(_cells_in_range(points, params, dims, cmin, cmax, mask))  # ascending ids
    if todo.any():
        raise ValueError("query points outside every box")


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


#: Distance bands of the kNN shortlist (:func:`_band_select`; 0: plain insertion, the
#: reference). 32 bands of d² below the reach: ~1 candidate a band on a surface.
KNN_BANDS = 32


def knn_bands(k):
    """Bands for k neighbours: KNN_BANDS, 2 k from k = 17 (fewer moves an insertion: the 32-NN
    query 10 % faster on Fandisk 1M; any count gives the same rows)."""
    return max(KNN_BANDS, 2 * int(k))


@njit(inline="always", **_JIT)
def _band_buffers(cap):
    """Scratch of :func:`_band_select` for ``cap`` candidates: band, distance, id."""
    return np.empty(cap, dtype=np.int64), np.empty(cap), np.empty(cap, dtype=np.int64)


@njit(inline="always", **_JIT)
def _band_select(cd, ci, nin, k, bd, bi, scale, nbands, hist, cb, sd, si):
    """The k smallest (cd, position) of the nin >= k candidates into bd, bi, ascending:
    what inserting them in their order with :func:`_insert` gives, bit for bit.

    Each candidate gets the band min(int(cd * scale), nbands - 1), a non-decreasing
    function of its distance, so a lower band means a strictly smaller distance. A
    stable counting sort by band keeps the candidates' order within a band; inserting
    the bands up to the one that completes k, in that order, then gives the same
    list as inserting all in their order (equal distances stay in the order they had),
    but each insertion shifts only within its band (few moves, predictable branches).
    """
    for b in range(nbands):
        hist[b] = 0
    top = nbands - 1
    for q in range(nin):
        b = min(np.int64(cd[q] * scale), top)
        cb[q] = b
        hist[b] += 1
    s = 0
    m = nin
    for b in range(nbands):  # hist -> first position of each band; m: the bands up to the k-th
        c = hist[b]
        hist[b] = s
        s += c
        if s >= k and m == nin:
            m = s
    for q in range(nin):
        b = cb[q]
        pos = hist[b]
        sd[pos] = cd[q]
        si[pos] = ci[q]
        hist[b] = pos + 1
    cnt = 0
    for q in range(m):
        cnt = _insert(bd, bi, cnt, k, sd[q], si[q])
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
#: The same for the 5x5x5 block (``ring0=2``; at most 2): the 33rd neighbour of a point
#: on a surface lies within 1.3 cells of the kNN grid for ~99 % of the points (the
#: others rank the whole block); 1.3 instead of 1.8 cells: 20 % faster (Fandisk 1M).
KNN_REACH_WIDE = 1.3


#: Largest ring the grid kNN / nearest-other searches grow to. A query not settled by
#: then (a far outlier: the shells it would scan grow as ring², their number as its
#: distance / h) is flagged, and the wrapper answers it (:func:`_far_knn`: a scan or a KD-tree).
MAX_RING = 4


@njit(**_PJIT)
def knn_grid(sp, order, ukeys, cstart, dims, h, k, out, dist, want_dist, todo, slot, ring0, nbands=KNN_BANDS):
    """k nearest of every sorted point (itself included), rows out[order[a]]; with a
    ``slot`` array (size N, else size 0), of the points with slot[order[a]] >= 0 only,
    rows out[slot[order[a]]] (and todo alike).

    Any point closer than R h to a query lies in the cells within ring R of its
    cell. Candidates of the 3x3x3 block closer than h are compacted (branch-free)
    and ranked; if fewer than k are, the block is ranked in full and shells of
    growing ring R are added until the k-th distance is <= R h. (Candidates within
    KNN_REACH h are ranked first: fewer insertions, rarely too few.) Rings stop at
    MAX_RING: a query still unsettled gets todo[order[a]] = 1 (else 0), its row is
    left to the caller.

    ``ring0`` (1 or 2, at most the grid's padding): the first block is the cells within
    ``ring0`` of the query's (3x3x3 or 5x5x5: 2 for k well above the cells' occupancy),
    its candidates within KNN_REACH h (KNN_REACH_WIDE h) ranked first.

    ``nbands`` > 0: those candidates are ranked by :func:`_band_select` (bands of d²
    up to the reach, the same rows); 0: each inserted in turn (the reference).
    """
    nc = ukeys.size
    nch = min(nc, 1024) if nc > 0 else 1
    max_ring = max(dims[0], max(dims[1], dims[2]))  # covers every cell
    h_in = h * (1.0 - 1e-12)
    thr = (KNN_REACH * h_in) ** 2 if ring0 == 1 else (KNN_REACH_WIDE * h_in) ** 2
    scale = nbands / thr if thr > 0 else 0.0  # d² -> band
    if not scale < 1e300:  # subnormal reach: one band (0 * inf would be NaN)
        scale = 0.0
    X, Y, Z = sp[0], sp[1], sp[2]
    some = slot.size > 0
    for ch in prange(nch):
        offs, rlo1, rhi1, clo, chi, bx, by, bz, bi = _scan_buffers(dims, ring0)
        d2, cd, ci = _pair_buffers(bx.size)
        cb, sd, si = _band_buffers(cd.size)
        hist = np.empty(max(nbands, 1), dtype=np.int64)
        capr = 64
        rlo = np.empty(capr, dtype=np.int64)
        rhi = np.empty(capr, dtype=np.int64)
        bd = np.empty(k)
        bj = np.empty(k, dtype=np.int64)
        for c in range(ch * nc // nch, (ch + 1) * nc // nch):
            if some:  # only the cells holding a wanted point
                wanted = False
                for a in range(cstart[c], cstart[c + 1]):
                    wanted |= slot[order[a]] >= 0
                if not wanted:
                    continue
            cx, cy, cz = _key_cell(ukeys[c], dims)
            pop, bx, by, bz, bi = _gather_cell(c, ring0, offs, ukeys, cstart, clo, chi, rlo1, rhi1, X, Y, Z,
                                               bx, by, bz, bi)
            if d2.size < pop:
                d2, cd, ci = _pair_buffers(bx.size)
                cb, sd, si = _band_buffers(cd.size)
            for a in range(cstart[c], cstart[c + 1]):
                if some and slot[order[a]] < 0:
                    continue
                x, y, z = X[a], Y[a], Z[a]
                _buf_d2(bx, by, bz, pop, x, y, z, d2)
                nin = 0
                for p in range(pop):
                    cd[nin] = d2[p]
                    ci[nin] = bi[p]
                    nin += d2[p] <= thr
                cnt = 0
                done = True
                if nin >= k and nbands > 0:
                    cnt = _band_select(cd, ci, nin, k, bd, bj, scale, nbands, hist, cb, sd, si)
                elif nin >= k:
                    for p in range(nin):
                        cnt = _insert(bd, bj, cnt, k, cd[p], ci[p])
                else:
                    for p in range(pop):
                        cnt = _insert(bd, bj, cnt, k, d2[p], bi[p])
                    ring = ring0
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
                row = slot[order[a]] if some else order[a]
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
    X, Y, Z = sp[0], sp[1], sp[2]
    for ch in prange(nch):
        offs, rlo1, rhi1, clo, chi, bx, by, bz, bi = _scan_buffers(dims, 1)
        capr = 64
        rlo = np.empty(capr, dtype=np.int64)
        rhi = np.empty(capr, dtype=np.int64)
        for c in range(ch * nc // nch, (ch + 1) * nc // nch):
            cx, cy, cz = _key_cell(ukeys[c], dims)
            pop, bx, by, bz, bi = _gather_cell(c, 1, offs, ukeys, cstart, clo, chi, rlo1, rhi1, X, Y, Z,
                                               bx, by, bz, bi)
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


#: Largest (far rows) x (cloud points) the far rows' exact scan takes on instead of a KD-tree:
#: ~0.02 s a 10⁷ pairs, against SciPy's spatial import (~0.3 CPU-s a process) and a tree of the
#: cloud (e.g. a few dozen rows of the ~10⁴ loose points of crease_faces_narrow at 1M points).
FAR_SCAN_PAIRS = 20_000_000


@njit(**_JIT)  # one core: a few rows (a parallel launch costs more under load)
def far_rows_scan(points, rows, k, out, dist):
    """The k nearest points (itself included) of each ``points[rows[r]]`` by a scan of the whole
    cloud: out[r] (ids) and dist[r] (distances) by increasing d² = (dx² + dy²) + dz² (the KD-tree's
    sum, so the same distances bit for bit), equal d² by increasing id. Where several points tie at the
    k-th distance the scan keeps the smallest ids and the KD-tree the first its traversal meets: on
    tied clouds (lattices, duplicated points) the rows' members among those equals can differ, their
    distances not (tests/test_fast_kernels.py)."""
    n = points.shape[0]
    for r in range(rows.size):
        q = rows[r]
        x, y, z = points[q, 0], points[q, 1], points[q, 2]
        bd = np.full(k, np.inf)
        bj = np.full(k, -1, dtype=np.int64)
        m = 0
        for j in range(n):
            dx = points[j, 0] - x
            dy = points[j, 1] - y
            dz = points[j, 2] - z
            d2 = (dx * dx + dy * dy) + dz * dz
            m = _insert(bd, bj, m, k, d2, j)  # after the equal ones (ids ascend: the earlier id first)
        for c in range(k):
            out[r, c] = bj[c]
            dist[r, c] = math.sqrt(bd[c])


@njit(**_PJIT)
def leading_ties(points, rows, m, rel, out):
    """out[i] = whether two of the first ``m`` columns of row i (the ids of point i's nearest
    neighbours, by distance) lie at nearly equal distances from point i: some column 0 < j < m
    has d²[j] - d²[j - 1] <= rel * d²[j] (d² = (dx² + dy²) + dz²; copies of a point tie at 0)."""
    for i in prange(rows.shape[0]):
        prev = 0.0
        tie = False
        for j in range(m):
            q = rows[i, j]
            dx = points[q, 0] - points[i, 0]
            dy = points[q, 1] - points[i, 1]
            dz = points[q, 2] - points[i, 2]
            d2 = (dx * dx + dy * dy) + dz * dz
            if j > 0 and d2 - prev <= rel * d2:
                tie = True
            prev = d2
        out[i] = tie
    return out


def _far_knn(points, k, rows):
    """(dist, idx) of the k nearest neighbours of ``points[rows]``: the grid's unsettled rows (far
    outliers), by :func:`far_rows_scan` when they are few against the cloud, else by KD-tree."""
    rows = np.ascontiguousarray(rows, dtype=np.int64)
    if rows.size * points.shape[0] > FAR_SCAN_PAIRS:
        return _tree_knn(points, k, rows)
    idx = np.empty((rows.size, k), dtype=np.int64)
    dist = np.empty((rows.size, k))
    far_rows_scan(points, rows, k, idx, dist)
    return dist, idx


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
    out = np.empty((n, k), dtype=id_dtype(n))
    dist = np.empty((n, k)) if want_dist else np.empty((1, 1))
    if n == 0 or k == 0:
        return dist, out
    grid = _grid_for_knn(points, max(KNN_OCCUPANCY, k / 2.0))
    if grid is None:
        d, i = _tree_knn(points, k)
        return d, i.astype(out.dtype, copy=False)
    todo = np.empty(n, dtype=np.bool_)
    knn_grid(grid.sp, grid.order, grid.ukeys, grid.cstart, grid.dims, grid.h, k, out, dist,
             bool(want_dist), todo, _ALL_ROWS, 1, knn_bands(k))
    rows = np.flatnonzero(todo)
    if rows.size:  # far outliers: beyond MAX_RING rings of the grid
        d, i = _far_knn(points, k, rows)
        out[rows] = i
        if want_dist:
            dist[rows] = d
    return dist, out


_ALL_ROWS = np.empty(0, dtype=np.int64)


def knn_rows(points, k, rows, boxes=None):
    """k nearest neighbours (itself included) of the points ``rows`` only, (M, k) of
    :func:`id_dtype`, rows by distance (as :func:`knn`'s rows of those points, up to the
    order of equal distances): the kNN grid's search for them, without a KD-tree of the
    cloud (its build takes ~0.2 s a million points on one core).

    ``boxes``: parts of the cloud, [(lo, hi)] boxes (3,) that cover it (a tiled run's
    cells): the same rows from the cloud grid's cells one part at a time
    (:func:`_knn_rows_by_parts`), never the whole cloud's grid (~50 bytes a point)."""
    points = np.ascontiguousarray(points, dtype=np.float64)
    n = points.shape[0]
    rows = np.asarray(rows).reshape(-1)
    if rows.dtype != np.int32 and rows.dtype != np.int64:  # int32 rows kept: no int64 copy (8 bytes a row)
        rows = rows.astype(np.int64)
    k = min(int(k), n)
    out = np.empty((rows.size, k), dtype=id_dtype(n))
    if rows.size == 0 or k == 0:
        return out
    if boxes is not None and _kept_grid(points, KNN_OCCUPANCY) is None:
        return _knn_rows_by_parts(points, k, rows, boxes, out)
    grid = _grid_for_knn(points, KNN_OCCUPANCY)  # the cloud's kNN grid (its cell side is cached)
    if grid is None:
        return _tree_knn(points, k, rows)[1].astype(out.dtype, copy=False)
    slot = np.full(n, -1, dtype=np.int64)
    slot[rows] = np.arange(rows.size)
    first = slot[rows]
    if not np.array_equal(first, np.arange(rows.size)):  # rows listed twice: each once, then copied
        uniq = np.unique(rows)
        return knn_rows(points, k, uniq)[np.searchsorted(uniq, rows)]
    todo = np.empty(rows.size, dtype=np.bool_)
    ring0 = 1 if k <= 2 * KNN_OCCUPANCY else 2  # 33 neighbours: the 5x5x5 block holds them
    knn_grid(grid.sp, grid.order, grid.ukeys, grid.cstart, grid.dims, grid.h, k, out, np.empty((1, 1)),
             False, todo, slot, ring0, knn_bands(k))
    far = np.flatnonzero(todo)
    if far.size:  # far outliers: beyond MAX_RING rings of the grid
        out[far] = _far_knn(points, k, rows[far])[1]
    return out


@njit(**_PJIT)
def _cells_in_range(points, params, dims, cmin, cmax, out):
    """out[i] = whether point i's cell (as :func:`~featdet.kernels.grid.cell_keys` finds it)
    lies in the cell box [cmin, cmax] (3,), per axis."""
    tx, ty, tz = float(dims[0] - 1), float(dims[1] - 1), float(dims[2] - 1)
    inv = params[3]
    for i in prange(points.shape[0]):
        fx = min(max(math.floor((points[i, 0] - params[0]) * inv) + 2.0, 0.0), tx)
        fy = min(max(math.floor((points[i, 1] - params[1]) * inv) + 2.0, 0.0), ty)
        fz = min(max(math.floor((points[i, 2] - params[2]) * inv) + 2.0, 0.0), tz)
        out[i] = (cmin[0] <= fx <= cmax[0]) and (cmin[1] <= fy <= cmax[1]) and (cmin[2] <= fz <= cmax[2])
    return out


@njit(**_JIT)
def _longest_run(skeys):
    """The most repeats of a value in the sorted ``skeys`` (a grid's fullest cell)."""
    best, run = 0, 0
    for i in range(skeys.size):
        run = run + 1 if i > 0 and skeys[i] == skeys[i - 1] else 1
        best = max(best, run)
    return best


#: Rows of a box's k-NN ids mapped to cloud ids at a time (their int64 temporary: 8 k bytes a row).
GATHER_ROWS = 1 << 16


def _knn_rows_by_parts(points, k, rows, boxes, out):
    """:func:`knn_rows` (``rows`` in any order, ``out`` its (M, k) result) from the whole cloud
    grid's cells one box at a time (:func:`_box_parts`): a box's rows search a grid of the cells
    within MAX_RING rings of theirs in the whole grid's frame, which a search never reads
    beyond, holding the same points in the same order (ids ascending within a cell): the
    candidates, their order and the rows are the whole grid's bit for bit (tests/test_tiling.py)."""
    side = occupancy_cell_side(points, KNN_OCCUPANCY)  # _grid_for_knn's, as its Grid would have it
    frame = grid_frame(_bounds(points), side)
    h, _, dims, params, coarsened, span = frame
    keys = cell_keys(points, params, dims)
    keys.sort()  # in place: only the fullest cell is read
    fullest = _longest_run(keys)
    del keys
    if coarsened or span > GRID_MAX_SPAN or fullest > max(GRID_MAX_POPULATION, 64.0 * KNN_OCCUPANCY):
        return knn_rows(points, k, rows)  # no grid suits the cloud: the KD-tree, as knn_rows takes it
    ascending = rows.size < 2 or bool(np.all(rows[1:] > rows[:-1]))  # each once (no np.unique copy)
    uniq = rows if ascending else np.unique(rows)
    if uniq.size != rows.size:  # rows listed twice: each once, then copied
        out[:] = _knn_rows_by_parts(points, k, uniq, boxes, np.empty((uniq.size, k), dtype=out.dtype))[
            np.searchsorted(uniq, rows)]
        return out
    del uniq
    ring0 = 1 if k <= 2 * KNN_OCCUPANCY else 2
    far = []
    for mine, part in _box_parts(points, points, boxes, params, dims, MAX_RING, rows):
        grid = Grid(points[part], h, frame=frame)
        slot = np.full(part.size, -1, dtype=np.int64)
        slot[np.searchsorted(part, rows[mine])] = np.arange(mine.size)
        got = np.empty((mine.size, k), dtype=out.dtype)
        unsettled = np.empty(mine.size, dtype=np.bool_)
        knn_grid(grid.sp, grid.order, grid.ukeys, grid.cstart, grid.dims, grid.h, k, got, np.empty((1, 1)),
                 False, unsettled, slot, ring0, knn_bands(k))
        for s in range(0, mine.size, GATHER_ROWS):  # part[got] is int64: a block at a time, not (M, k) of it
            out[mine[s : s + GATHER_ROWS]] = part[got[s : s + GATHER_ROWS]]
        far.append(mine[unsettled])
        del grid, slot, got, part
    far = np.concatenate(far) if far else np.zeros(0, np.int64)
    if far.size:  # far outliers: beyond MAX_RING rings of the grid, as knn_rows
        out[far] = _far_knn(points, k, rows[far])[1]
    return out


def knn(points, k):
    """k nearest neighbours (itself included), (N, k) of :func:`id_dtype`, rows by distance."""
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

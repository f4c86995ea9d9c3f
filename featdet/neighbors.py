"""Neighbourhood queries: mean spacing, k nearest neighbours, radius balls as CSR.

Radius neighbourhoods are returned in compressed sparse row form, ``(indptr,
indices)``: the neighbours of point ``i`` are ``indices[indptr[i]:indptr[i+1]]``.
This avoids SciPy's Python lists of lists (slow and memory hungry) and lets every
per-neighbourhood kernel run as flat array operations with ``np.add.reduceat``.

Two backends (:mod:`featdet._backend`): the NumPy/SciPy reference below (a
``cKDTree``), or compiled grid searches (:mod:`featdet.kernels`), which ignore a
``tree`` argument. Both return the same neighbours; only the order of neighbours at
exactly equal distances may differ.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from . import _backend


def _kernels():
    """The compiled kernels behind this module (imports Numba: numba backend only)."""
    from .kernels import neighbors

    return neighbors


def _order_kernels():
    from .kernels import order

    return order


if TYPE_CHECKING:  # SciPy is imported when a tree is first needed (start-up time)
    from scipy.spatial import cKDTree

#: Entries (query points x neighbours) materialised at once by the chunked queries.
CHUNK_ENTRIES = 4_000_000


def build_tree(points: np.ndarray) -> cKDTree:
    """KD-tree over ``points`` (N, 3)."""
    from scipy.spatial import cKDTree

    return cKDTree(points, leafsize=16, balanced_tree=False, compact_nodes=False)


def mean_spacing(points: np.ndarray, tree: cKDTree | None = None) -> float:
    """Mean distance r̄ from each point to its nearest other point.

    Parameters
    ----------
    points : ndarray, shape (N, 3)
    tree : cKDTree, optional
        A tree over ``points``, reused when given.

    Returns
    -------
    float
        r̄ = (1/N) Σ_i min_{j≠i} ||p_i − p_j||. Duplicated points contribute 0.
    """
    if points.shape[0] < 2:
        raise ValueError("mean spacing needs at least 2 points")
    if _backend.use_numba():
        return _kernels().mean_spacing(points)
    tree = tree if tree is not None else build_tree(points)
    dist, _ = tree.query(points, k=2, workers=-1)
    return float(dist[:, 1].mean())


def knn(points: np.ndarray, k: int, tree: cKDTree | None = None, rows: np.ndarray | None = None) -> np.ndarray:
    """Indices of the ``k`` nearest neighbours of each point, itself included.

    ``rows``: only those points' neighbours, shape (len(rows), min(k, N)): a KD-tree query
    (the tree built if not given) on the NumPy backend, the kNN grid's search for those
    points on the numba one (no tree: its build is the larger cost); the same neighbours.

    Returns
    -------
    ndarray of int32 (int64 for 2**31 points or more), shape (N, min(k, N))
        Row ``i`` is sorted by distance; its first entry is normally ``i``. (Ids as the
        CSR balls': half the memory of int64, 680 MB at 10M points and k = 17.)
    """
    dtype = np.int32 if points.shape[0] < 2**31 else np.int64
    if rows is not None and _backend.use_numba():  # a TiledTree's boxes: the grid one part at a time
        return _kernels().knn_rows(points, k, rows, getattr(tree, "boxes", None))
    if rows is not None:
        tree = tree if tree is not None else build_tree(points)
        k = min(k, points.shape[0])
        _, idx = tree.query(points[np.asarray(rows)], k=k, workers=-1)
        return idx.reshape(len(rows), k).astype(dtype)
    if _backend.use_numba():
        return _kernels().knn(points, k)
    tree = tree if tree is not None else build_tree(points)
    k = min(k, points.shape[0])
    _, idx = tree.query(points, k=k, workers=-1)
    return idx.reshape(points.shape[0], k).astype(dtype)


#: Relative gap of squared distances at or below which :func:`leading_ties` reads two neighbours as
#: tied: ~10⁴ times the round-off of a d² (a few ulps, whatever the order of its sum or a fused
#: multiply-add), far below the relative gaps of a random sample's neighbour distances (~1/m).
TIE_GAP = 1e-11


def leading_ties(points: np.ndarray, rows: np.ndarray, m: int) -> np.ndarray:
    """Whether two of the first ``m`` neighbours of each row of kNN ``rows`` (N, k) (row i: point
    i's, sorted by distance) lie at (nearly) equal distances from it, shape (N,) of bool.

    Where no row has such a tie, the first ``m - 1`` columns of every row are fixed by the
    distances alone: any exact kNN query of ``m - 1`` or more neighbours (grid or KD-tree, the
    order it meets candidates in aside) returns them, in that order. Copies of a point tie
    (at distance 0).
    """
    m = min(int(m), rows.shape[1])
    if _backend.use_numba():
        return _kernels().leading_ties(np.ascontiguousarray(points, dtype=np.float64), kernel_ids(rows), m,
                                       TIE_GAP, np.empty(rows.shape[0], dtype=np.bool_))
    out = np.zeros(rows.shape[0], dtype=bool)
    step = max(1, CHUNK_ENTRIES // max(m, 1))
    for s in range(0, rows.shape[0], step):
        d = points[rows[s : s + step, :m]] - points[s : s + step, None, :]
        d2 = (d[..., 0] * d[..., 0] + d[..., 1] * d[..., 1]) + d[..., 2] * d[..., 2]
        out[s : s + step] = (d2[:, 1:] - d2[:, :-1] <= TIE_GAP * d2[:, 1:]).any(axis=1)
    return out


def radius_neighbors(
    points: np.ndarray,
    radius: float,
    tree: cKDTree | None = None,
    queries: np.ndarray | None = None,
    sort: bool = True,
) -> tuple[np.ndarray, np.ndarray]:
    """Open radius balls ``{j : ||p_j − q|| < radius}`` as CSR arrays.

    Parameters
    ----------
    points : ndarray, shape (N, 3)
        The points searched.
    radius : float
        Ball radius (strict inequality, as the paper's Ω⁰).
    tree : cKDTree or TiledTree, optional
        A tree over ``points``; a :class:`featdet.tiling.geometry.TiledTree` (its ``boxes``)
        answers the balls one tile at a time, never holding a grid or tree of the whole
        cloud: the numba backend's rows are the whole grid's bit for bit
        (:func:`featdet.kernels.neighbors.radius_parts`), the KD-tree's up to the order
        of neighbours at exactly equal distances.
    queries : ndarray, shape (Q, 3), optional
        Ball centres; ``points`` when omitted (so each ball holds its centre).
    sort : bool, default True
        Sort each row by distance. ``False`` lets the Numba backend skip the sort
        (rows then come in its grid order); the reference path always sorts.

    Returns
    -------
    indptr : ndarray of int64, shape (Q + 1,)
    indices : ndarray of int32, shape (indptr[-1],)
        Neighbours of query ``i`` are ``indices[indptr[i]:indptr[i+1]]``, sorted by
        distance (when ``sort``).
    """
    nq = points.shape[0] if queries is None else len(queries)
    boxes = getattr(tree, "boxes", None)  # a TiledTree's: the balls one tile at a time
    if _backend.use_numba():
        if boxes is None:
            res = _kernels().radius_csr(points, radius, queries, sort)
        else:
            parts = _kernels().radius_parts(points, radius, points if queries is None else queries, sort, boxes)
            res = None if parts is None else joined_rows(nq, parts)
        if res is not None:
            return res
        # None: the grid does not fit the cloud (far outliers): the KD-tree below
    if boxes is not None:
        return joined_rows(nq, tree.ball_parts(radius, points if queries is None else queries))
    return tree_balls(points, radius, tree, queries)


def tree_balls(points: np.ndarray, radius: float, tree: cKDTree | None = None,
               queries: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """:func:`radius_neighbors` by KD-tree (``tree`` over ``points``, built when None): the
    NumPy backend's, each row sorted by distance."""
    tree = tree if tree is not None else build_tree(points)
    queries = points if queries is None else queries
    nq = queries.shape[0]
    # Closed-ball counts bound the open-ball sizes from above; they size each query.
    bound = tree.query_ball_point(queries, radius, return_length=True, workers=-1)
    bound = np.asarray(bound, dtype=np.int64)
    # Query in groups of similar size so that padding stays small on uneven clouds.
    order = np.argsort(bound, kind="stable")
    counts = np.zeros(nq, dtype=np.int64)
    rows_parts, cols_parts = [], []
    start = 0
    while start < nq:
        kmax = max(int(bound[order[start]]), 1)
        # Grow the group while the largest member still fits the entry budget.
        stop = start + max(1, CHUNK_ENTRIES // kmax)
        stop = min(stop, nq)
        kmax = max(int(bound[order[stop - 1]]), 1)
        while stop - start > 1 and (stop - start) * kmax > CHUNK_ENTRIES:
            stop = start + max(1, (stop - start) // 2)
            kmax = max(int(bound[order[stop - 1]]), 1)
        rows = order[start:stop]
        kmax = min(kmax, points.shape[0])
        dist, idx = tree.query(queries[rows], k=kmax, distance_upper_bound=radius, workers=-1)
        idx = idx.reshape(rows.size, kmax)
        dist = dist.reshape(rows.size, kmax)
        valid = dist < radius
        counts[rows] = valid.sum(axis=1)
        r, c = np.nonzero(valid)
        rows_parts.append(rows[r])
        cols_parts.append(idx[r, c].astype(np.int32))
        start = stop
    indptr = np.zeros(nq + 1, dtype=np.int64)
    np.cumsum(counts, out=indptr[1:])
    row_of = np.concatenate(rows_parts) if rows_parts else np.zeros(0, np.int64)
    cols = np.concatenate(cols_parts) if cols_parts else np.zeros(0, np.int32)
    # Entries of one group are row-major and distance-sorted; a stable sort by row
    # brings all groups into CSR order and keeps each row distance-sorted.
    perm = np.argsort(row_of, kind="stable")
    return indptr, cols[perm]


def joined_rows(nq: int, parts) -> tuple[np.ndarray, np.ndarray]:
    """One CSR of ``nq`` rows from parts [(which, indptr, indices)]: the rows ``which``
    (ids of the rows, each in one part) and their CSR, in the order of ``which``.

    Returns
    -------
    indptr : ndarray of int64, shape (nq + 1,)
    indices : ndarray of int32
    """
    counts = np.zeros(nq, dtype=np.int64)
    for which, ip, _ in parts:
        counts[which] = np.diff(ip)
    indptr = np.zeros(nq + 1, dtype=np.int64)
    np.cumsum(counts, out=indptr[1:])
    indices = np.empty(int(indptr[-1]), dtype=np.int32)
    for which, ip, ind in parts:
        lens = np.diff(ip)
        # entry e of part row j goes to indptr[which[j]] + (e - ip[j])
        indices[np.repeat(indptr[which] - ip[:-1], lens) + np.arange(ind.size)] = ind
    return indptr, indices


def spatial_order(points: np.ndarray, keep_grid: bool = False) -> np.ndarray:
    """A permutation of ``points`` (N, 3) into spatial order, int64 (N,).

    Neighbourhood kernels run faster on points in this order (neighbours are close
    in memory); :func:`featdet.detect` works on the permuted cloud and returns its
    results in the input order. The NumPy backend sorts by Z (Morton) order, the
    Numba one by the cells of its kNN grid (what its grids traverse fastest).
    ``keep_grid`` (numba): keep that grid for the kNN queries on ``points[perm]`` until
    :func:`forget_grids` (they then skip bucketing the cloud again).
    """
    if _backend.use_numba():
        return _order_kernels().spatial_order(points, keep_grid)
    points = np.asarray(points, dtype=np.float64)
    if points.shape[0] == 0:
        return np.zeros(0, dtype=np.int64)
    lo = points.min(axis=0)
    ext = float((points.max(axis=0) - lo).max())
    q = np.zeros(points.shape, dtype=np.uint64)
    if ext > 0 and np.isfinite(((1 << 21) - 1) / ext):  # not for subnormal extents
        q = np.clip((points - lo) * (((1 << 21) - 1) / ext), 0, (1 << 21) - 1).astype(np.uint64)
    key = np.zeros(points.shape[0], dtype=np.uint64)
    for bit in range(21):  # interleave the bits of x, y, z
        for axis in range(3):
            key |= ((q[:, axis] >> np.uint64(bit)) & np.uint64(1)) << np.uint64(3 * bit + axis)
    return np.argsort(key, kind="stable")


def forget_grids() -> None:
    """Drop the grid :func:`spatial_order` kept (``keep_grid``), if any (memory)."""
    if _backend.BACKEND == "numba" and _backend._IMPORTED:
        from .kernels import grid

        grid.forget_kept_grids()


def take_rows(a: np.ndarray, perm: np.ndarray) -> np.ndarray:
    """``a[perm]`` (rows of ``a`` in the order ``perm``), gathered in parallel on the numba
    backend for large (N, 3) float64 arrays (the same values)."""
    if _backend.use_numba():
        from .kernels import sort

        return sort.take_rows(a, perm)
    return a[perm]


def kernel_ids(a: np.ndarray) -> np.ndarray:
    """kNN ids as the compiled kernels take them (int32 or int64, C-contiguous; no copy then)."""
    if a.dtype in (np.int32, np.int64) and a.flags.c_contiguous:
        return a
    return np.ascontiguousarray(a, dtype=np.int64)


def row_ids(indptr: np.ndarray) -> np.ndarray:
    """Row index of every CSR entry, shape (indptr[-1],)."""
    return np.repeat(np.arange(indptr.size - 1), np.diff(indptr))


def size_chunks(sizes: np.ndarray, budget: int = CHUNK_ENTRIES // 4):
    """Split items of the given ``sizes`` into consecutive ranges ``(start, stop)``
    holding about ``budget`` entries each (at least one item per range).

    Kernels process one range at a time so temporary per-entry arrays stay bounded.
    """
    n = int(sizes.size)
    if n == 0:
        return
    ends = np.cumsum(sizes)
    cuts = np.searchsorted(ends, np.arange(budget, int(ends[-1]), budget), side="left") + 1
    start = 0
    for stop in list(cuts) + [n]:
        stop = int(min(max(stop, start + 1), n))
        if stop > start:
            yield start, stop
            start = stop
        if start >= n:
            return


def row_chunks(indptr: np.ndarray, budget: int = CHUNK_ENTRIES // 4):
    """:func:`size_chunks` over the rows of a CSR structure."""
    yield from size_chunks(np.diff(indptr), budget)


def sub_csr(indptr: np.ndarray, start: int, stop: int) -> tuple[np.ndarray, slice]:
    """Local indptr of rows ``start:stop`` and the slice of their entries."""
    lo, hi = int(indptr[start]), int(indptr[stop])
    return indptr[start : stop + 1] - lo, slice(lo, hi)

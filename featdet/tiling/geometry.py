"""The geometry of tiles: kd cells, a tile's core and halo, the distances that certify it.

Used by :mod:`featdet.tiling` (the detection of a tile) and :mod:`featdet.tiling.stats`
(its statistics).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: The most points a tile holds per core point (its halo: ~1.3 measured at 2M-point tiles): the
#: memory model's size of a tile (service/memory.py) and the slab cells' (:mod:`.slabs`).
TILE_HALO_FACTOR = 1.5


@dataclass(frozen=True)
class Tile:
    """One tile: its core box and the cloud's points it is detected on.

    Attributes
    ----------
    ids : ndarray of int64, shape (M,)
        Indices into the cloud of the tile's points (core and halo), ascending.
    core : ndarray of bool, shape (M,)
        Which of them are core points (each cloud point is the core of one tile).
    lo, hi : ndarray, shape (3,)
        The core's box (the kd cell; ±inf on the cloud's outer sides).
    halo : float
        H: the tile holds every cloud point within H of the box (per axis).
    """

    ids: np.ndarray
    core: np.ndarray
    lo: np.ndarray
    hi: np.ndarray
    halo: float


def kd_cells(points: np.ndarray, tile_points: int) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """Kd median splits (longest axis of the cell's points) into cells of ≤ ``tile_points``.

    Returns
    -------
    list of (ids, lo, hi)
        The cloud indices of each cell (ascending) and its box (±inf outside the cloud).
    """
    out = []
    # int32 ids below 2^31 points: the caller keeps every cell's ids (and tile's) at once.
    index = np.int32 if points.shape[0] < 2**31 else np.int64
    todo = [(np.arange(points.shape[0], dtype=index), np.full(3, -np.inf), np.full(3, np.inf))]
    while todo:
        ids, lo, hi = todo.pop()
        if ids.size <= tile_points:
            out.append((np.sort(ids), lo, hi))
            continue
        sub = points[ids]
        axis = int(np.argmax(np.ptp(sub, axis=0)))
        half = ids.size // 2
        part = np.argpartition(sub[:, axis], half)
        split = float(sub[part[half], axis])
        left, right = ids[part[:half]], ids[part[half:]]
        # Every left point has a coordinate <= split, every right one >= split: the two
        # closed boxes meet on the plane, each point is the core of one cell.
        lo_l, hi_l, lo_r, hi_r = lo.copy(), hi.copy(), lo.copy(), hi.copy()
        hi_l[axis] = split
        lo_r[axis] = split
        todo.append((right, lo_r, hi_r))
        todo.append((left, lo_l, hi_l))
    return out


def tile_of(points: np.ndarray, core_ids: np.ndarray, lo: np.ndarray, hi: np.ndarray, halo: float) -> Tile:
    """The :class:`Tile` of a kd cell: its core and every point within ``halo`` of its box."""
    inside = np.ones(points.shape[0], dtype=bool)
    for axis in range(3):
        c = points[:, axis]
        if np.isfinite(lo[axis]):
            inside &= c >= lo[axis] - halo
        if np.isfinite(hi[axis]):
            inside &= c <= hi[axis] + halo
    inside[core_ids] = True  # (points on a split plane are inside anyway)
    ids = np.flatnonzero(inside).astype(core_ids.dtype, copy=False)
    core = np.zeros(ids.size, dtype=bool)
    core[np.searchsorted(ids, core_ids)] = True
    return Tile(ids=ids, core=core, lo=lo, hi=hi, halo=float(halo))


#: A tile whose result asks for a wider halo runs again with it, this many times; then
#: with the whole cloud as its halo (always certified).
MAX_ATTEMPTS = 4


def certified_tiles(points: np.ndarray, cells, halo: float, run_tile, make_task, map_tiles,
                    sample: np.ndarray | None = None, what: str = "tiles", reruns: list[int] | None = None):
    """Run one task per kd cell through ``map_tiles`` until every tile's result is certified.

    ``make_task(index, tile, mine)`` builds a cell's task from its :class:`Tile` (core and
    every point within its halo) and ``mine``, the tile positions of its core points that
    are in ``sample`` (sorted cloud ids; None: no sample). ``run_tile(task)`` returns a
    result with ``index`` and ``needed_halo`` (None, or the halo that would certify it):
    such a tile runs again with that halo, after ``MAX_ATTEMPTS`` with the whole cloud.
    ``reruns``, when given, gets the index of every tile run again (for the log).

    Yields
    ------
    core_ids : ndarray of int
        The cloud ids of the tile's core (its cell's, ascending: the order of its core points
        in the task).
    result
        The tile's certified result, in the order ``map_tiles`` returns them.

    Raises
    ------
    RuntimeError
        A tile still uncertified with the whole cloud as its halo (``what`` names them).
    """
    todo = {i: halo for i in range(len(cells))}
    for attempt in range(MAX_ATTEMPTS + 1):
        if not todo:
            return

        def tasks(todo=todo, attempt=attempt):
            for i, h in todo.items():  # one tile's points at a time (a lazy map holds the tiles in flight)
                ids, lo, hi = cells[i]
                tile = tile_of(points, ids, lo, hi, h if attempt < MAX_ATTEMPTS else np.inf)
                mine = None
                if sample is not None:
                    mine = np.flatnonzero(tile.core & np.isin(tile.ids, sample, assume_unique=True))
                yield make_task(i, tile, mine)

        wider = {}
        for res in map_tiles(run_tile, tasks()):
            if res.needed_halo is not None:
                wider[res.index] = res.needed_halo
                if reruns is not None:
                    reruns.append(res.index)
                continue
            yield cells[res.index][0], res
        todo = wider
    if todo:
        raise RuntimeError(f"{what} {sorted(todo)} could not be certified")


def knn_halo_needed(points: np.ndarray, which: np.ndarray, rows: np.ndarray | None, lo: np.ndarray,
                    hi: np.ndarray, halo: float) -> float | None:
    """None when the k nearest neighbours found in a tile for its points ``which`` (a mask
    or indices; ``rows``: their kNN rows, in that order) are the whole cloud's, else the
    wider halo that would make them so.

    A row is the cloud's when its k-th distance is below the point's distance to the
    outside of the tile (every closer cloud point is then in the tile).
    """
    if rows is None or rows.shape[0] == 0 or rows.shape[1] == 0:
        return None
    at = points[which]
    dk = np.linalg.norm(points[rows[:, -1]] - at, axis=1)
    if bool(np.all(dk < _outside_distance(at, lo, hi, halo))):
        return None
    return _widened(halo, float(np.max(_core_distance(at, lo, hi) + dk)))


def _outside_distance(points: np.ndarray, lo: np.ndarray, hi: np.ndarray, halo: float) -> np.ndarray:
    """Per point, the distance to the nearest cloud point that can lie outside the tile:
    to the nearest face of the halo box (inf on the cloud's outer sides), shape (M,)."""
    d = np.full(points.shape[0], np.inf)
    for axis in range(3):
        if np.isfinite(lo[axis]):
            d = np.minimum(d, points[:, axis] - (lo[axis] - halo))
        if np.isfinite(hi[axis]):
            d = np.minimum(d, (hi[axis] + halo) - points[:, axis])
    return d


def _core_distance(points: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Euclidean distance of each point to the core box (0 inside), shape (M,)."""
    below = np.where(np.isfinite(lo), lo - points, -np.inf)
    above = np.where(np.isfinite(hi), points - hi, -np.inf)
    gap = np.maximum(np.maximum(below, above), 0.0)
    return np.sqrt((gap * gap).sum(axis=1))


def _kth_distance(points: np.ndarray, rows: np.ndarray | None) -> np.ndarray:
    if rows is None or rows.shape[1] == 0:
        return np.zeros(points.shape[0])
    return np.linalg.norm(points[rows[:, -1]] - points, axis=1)


def _widened(halo: float, needed: float) -> float:
    return float(max(2.0 * halo, needed * 1.05))


class TiledTree:
    """The k-NN queries of a KD-tree over the whole cloud, answered tile by tile.

    Duck-types ``cKDTree.query(x, k)`` for a step of the whole cloud that reads the k
    nearest neighbours of a few points (e.g. the crease test's window,
    :func:`featdet.levers.creases.crease_bands`): each query point is answered by the kd
    cell whose box holds it, from a tree over that cell's tile (its core and a halo of
    ``halo``), and certified as a tile's rows are (its k-th distance below its distance to
    the outside of the tile: no closer cloud point is left out); the uncertified ones are
    asked again with a wider halo (the whole cloud at last). One tile's tree at a time,
    never the whole cloud's (~17 bytes a point). The rows are the whole tree's, up to the
    order of neighbours at exactly equal distances. Radius balls too (the ridge test's,
    :func:`featdet.neighbors.radius_neighbors`): :attr:`boxes` on the numba backend,
    :meth:`ball_parts` on the NumPy one.
    """

    def __init__(self, points: np.ndarray, cells, halo: float, attempts: int = 4):
        self.points, self.cells, self.halo, self.attempts = points, cells, float(halo), attempts

    @property
    def boxes(self) -> list[tuple[np.ndarray, np.ndarray]]:
        """The cells' boxes (lo, hi): the numba backend's k-NN rows search the cloud's grid
        one box at a time (:func:`featdet.kernels.neighbors.knn_rows`), not with this tree."""
        return [(lo, hi) for _, lo, hi in self.cells]

    def ball_parts(self, radius: float, x) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
        """The open balls of radius ``radius`` around the query points ``x`` (Q, 3), cell by
        cell, as :func:`featdet.neighbors.radius_neighbors` takes them on the NumPy backend:
        [(which, indptr, indices)], the queries in each cell's box and their balls (cloud ids,
        rows sorted by distance), each from a KD-tree over its cell's tile with a halo of the
        radius (a ball around a point of the box lies in the box widened by the radius)."""
        from ..neighbors import build_tree, tree_balls

        x = np.atleast_2d(np.asarray(x, dtype=np.float64))
        todo = np.ones(x.shape[0], dtype=bool)
        parts = []
        for ids, lo, hi in self.cells:
            which = np.flatnonzero(todo & np.all((x >= lo) & (x <= hi), axis=1))
            if which.size == 0:
                continue
            todo[which] = False
            tile = tile_of(self.points, ids, lo, hi, float(radius) * (1.0 + 1e-6))  # round-off at the rim
            sub = self.points[tile.ids]
            ip, ind = tree_balls(sub, radius, build_tree(sub), x[which])
            parts.append((which, ip, tile.ids[ind].astype(np.int32, copy=False)))
            del tile, sub
        if todo.any():
            raise ValueError("query points outside every cell")
        return parts

    def query(self, x, k: int = 1, workers: int = 1, **kwargs):
        from scipy.spatial import cKDTree

        x = np.atleast_2d(np.asarray(x, dtype=np.float64))
        k = int(min(k, self.points.shape[0]))
        dist = np.empty((x.shape[0], k))
        idx = np.empty((x.shape[0], k), dtype=np.int64)
        todo = np.ones(x.shape[0], dtype=bool)
        for ids, lo, hi in self.cells:
            inside = todo & np.all((x >= lo) & (x <= hi), axis=1)
            which = np.flatnonzero(inside)
            if which.size == 0:
                continue
            todo[which] = False
            halo = self.halo
            for attempt in range(self.attempts + 1):
                tile = tile_of(self.points, ids, lo, hi, halo if attempt < self.attempts else np.inf)
                sub = self.points[tile.ids]
                d, j = cKDTree(sub, leafsize=16).query(x[which], k=k, workers=workers, **kwargs)
                d, j = d.reshape(which.size, k), j.reshape(which.size, k)
                ok = d[:, -1] < _outside_distance(x[which], lo, hi, tile.halo)
                dist[which[ok]], idx[which[ok]] = d[ok], tile.ids[j[ok]]
                which = which[~ok]
                del tile, sub
                if which.size == 0:
                    break
                halo = _widened(halo, float(np.max(_core_distance(x[which], lo, hi) + d[~ok, -1])))
        if todo.any():
            raise ValueError("query points outside every cell")
        return (dist[:, 0], idx[:, 0]) if k == 1 else (dist, idx)  # as cKDTree.query's shapes

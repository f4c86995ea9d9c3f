"""A tiled run's whole-cloud queries (``TiledTree``: k-NN rows and balls asked box by box) are the
whole cloud's, bit for bit (featdet/tiling/geometry.py, featdet/kernels/neighbors.py)."""

from __future__ import annotations

import numpy as np
import pytest

from featdet.mesh import fandisk
from featdet.tiling import kd_cells

def test_the_tiled_tree_answers_the_whole_clouds_knn_rows():
    # The crease test's k-NN, asked tile by tile (featdet.tiling.geometry.TiledTree): the
    # rows of a tree over the whole cloud, including where the first halo is too narrow
    # (a thin slab: the rows reach beyond it, so they are asked again wider).
    from scipy.spatial import cKDTree

    from featdet.tiling.geometry import TiledTree, kd_cells

    rng = np.random.default_rng(0)
    pts = rng.random((50_000, 3))
    pts[:, 2] *= 0.01
    rows = rng.choice(pts.shape[0], 3000, replace=False)
    tree = TiledTree(pts, kd_cells(pts, 6000), halo=0.001)
    dist, idx = tree.query(pts[rows], k=32, workers=-1)
    want_d, want_i = cKDTree(pts).query(pts[rows], k=32)
    assert np.array_equal(idx, want_i)
    assert np.allclose(dist, want_d)
    d1, i1 = tree.query(pts[rows], k=1)
    assert i1.shape == (rows.size,) and np.array_equal(i1, rows)


@pytest.mark.parametrize("k", [17, 33])
def test_knn_rows_by_boxes_are_the_whole_grids_bit_for_bit(k):
    # The numba backend's k-NN rows of a tiled run's crease test, from the cloud grid's cells
    # one kd box at a time: the whole grid's rows, the order of equal distances included
    # (coordinates on a coarse lattice, duplicates, a far outlier, rows listed twice).
    pytest.importorskip("numba")
    from featdet.kernels.neighbors import knn_rows

    rng = np.random.default_rng(k)
    pts = np.round(fandisk(40_000, seed=3).points * 400.0) / 400.0  # lattice: many equal distances
    pts = np.r_[pts, pts[:500], [[50.0, 50.0, 50.0]]]  # duplicates and a far outlier
    rows = np.r_[rng.choice(pts.shape[0] - 1, 4000, replace=False), pts.shape[0] - 1, 7, 7]
    boxes = [(lo, hi) for _, lo, hi in kd_cells(pts, 5000)]
    want = knn_rows(pts, k, rows)
    got = knn_rows(pts, k, rows, boxes)
    assert got.dtype == want.dtype and np.array_equal(got, want)


@pytest.mark.parametrize("k", [17, 32])
def test_knn_rows_by_boxes_in_chunks_are_the_whole_grids(k, monkeypatch):
    # A tiled run's 17-NN rows of every point (int32 ids, ascending: no int64 or unique copy)
    # and rows in any order: the box test a chunk of queries at a time and the cloud ids
    # gathered a block at a time (small chunks here: many of each) give the whole grid's rows.
    pytest.importorskip("numba")
    from featdet.kernels import neighbors as kn

    pts = np.round(fandisk(40_000, seed=5).points * 400.0) / 400.0
    pts = np.r_[pts, pts[:500], [[50.0, 50.0, 50.0]]]
    boxes = [(lo, hi) for _, lo, hi in kd_cells(pts, 5000)]
    every = kn.knn_rows(pts, k, np.arange(pts.shape[0]))  # the whole grid's
    shuffled = np.random.default_rng(k).permutation(pts.shape[0])[:6000]
    want = kn.knn_rows(pts, k, shuffled)
    monkeypatch.setattr(kn, "BOX_TEST_CHUNK", 777)
    monkeypatch.setattr(kn, "GATHER_ROWS", 100)
    got = kn.knn_rows(pts, k, np.arange(pts.shape[0], dtype=np.int32), boxes)
    assert got.dtype == every.dtype and np.array_equal(got, every)
    assert np.array_equal(kn.knn_rows(pts, k, shuffled, boxes), want)


def _lattice_cloud(seed):
    # Coordinates on a coarse lattice (many equal distances), duplicates, rows listed twice.
    pts = np.round(fandisk(40_000, seed=seed).points * 400.0) / 400.0
    pts = np.r_[pts, pts[:500]]
    rows = np.r_[np.random.default_rng(seed).choice(pts.shape[0], 4000, replace=False), 7, 7]
    return pts, rows


@pytest.mark.parametrize("sort", [False, True])
def test_radius_balls_by_boxes_are_the_whole_grids_bit_for_bit(sort):
    # The numba backend's balls of a tiled run's ridge test, from the cloud grid's cells one
    # kd box at a time: the whole grid's CSR, the order within a row included.
    pytest.importorskip("numba")
    from featdet.kernels.neighbors import radius_csr, radius_parts
    from featdet.neighbors import joined_rows

    pts, rows = _lattice_cloud(5)
    boxes = [(lo, hi) for _, lo, hi in kd_cells(pts, 5000)]
    radius = 0.1  # ~20 points a ball
    want = radius_csr(pts, radius, pts[rows], sort)
    got = joined_rows(rows.size, radius_parts(pts, radius, pts[rows], sort, boxes))
    assert want[0][-1] > 10 * rows.size  # balls of some size
    assert np.array_equal(got[0], want[0]) and got[1].dtype == want[1].dtype and np.array_equal(got[1], want[1])
    # A far outlier: no grid fits the cloud (the KD-tree's path, as radius_csr declines).
    far = np.r_[pts, [[1e7, 0.0, 0.0]]]
    assert radius_parts(far, radius, far[rows], sort, [(lo, hi) for _, lo, hi in kd_cells(far, 5000)]) is None
    assert radius_csr(far, radius, far[rows], sort) is None


def test_the_tiled_tree_answers_the_whole_clouds_balls():
    # The NumPy backend's balls asked tile by tile (TiledTree.ball_parts, a KD-tree per tile):
    # the whole tree's rows, sorted by distance (up to the order of equal distances), and
    # radius_neighbors takes them for a TiledTree, a far outlier (no grid) included.
    from featdet.neighbors import joined_rows, radius_neighbors, tree_balls
    from featdet.tiling.geometry import TiledTree

    pts, rows = _lattice_cloud(6)
    pts = np.r_[pts, [[1e7, 0.0, 0.0]]]
    rows = np.r_[rows, pts.shape[0] - 1]
    radius = 0.1  # ~20 points a ball
    tree = TiledTree(pts, kd_cells(pts, 5000), halo=1e-4)  # its k-NN halo: not the balls'
    want = tree_balls(pts, radius, None, pts[rows])
    for got in (joined_rows(rows.size, tree.ball_parts(radius, pts[rows])),
                radius_neighbors(pts, radius, tree, queries=pts[rows], sort=False)):
        assert np.array_equal(got[0], want[0]) and got[1].dtype == want[1].dtype
        assert [sorted(got[1][a:b]) for a, b in zip(want[0][:-1], want[0][1:])] == \
            [sorted(want[1][a:b]) for a, b in zip(want[0][:-1], want[0][1:])]
        d = np.linalg.norm(pts[got[1]] - np.repeat(pts[rows], np.diff(got[0]), axis=0), axis=1)
        assert all(np.all(np.diff(d[a:b]) >= 0) for a, b in zip(got[0][:-1], got[0][1:]))
    assert np.diff(want[0])[-1] == 1  # the outlier's ball: itself


def test_ridge_distances_in_chunks_grouped_by_tile_are_the_whole_clouds(monkeypatch):
    # A tiled run's ridge test asks its feature rows' balls in chunks of rows grouped by tile
    # (a chunk then touches few tiles, not all): the same distance for every row as one
    # whole-cloud query, in the rows' own order.
    from featdet import _backend
    from featdet.levers import ridge
    from featdet.tiling.geometry import TiledTree

    pts, rows = _lattice_cloud(7)
    rng = np.random.default_rng(7)
    normals = rng.normal(size=pts.shape)
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    saliency = rng.random(pts.shape[0])
    want = ridge.ridge_distance(pts, normals, saliency, rows, 0.1, 0.3)
    tree = TiledTree(pts, kd_cells(pts, 5000), halo=1e-4)
    asked = []
    real = ridge.radius_neighbors
    monkeypatch.setattr(ridge, "RIDGE_QUERY_ROWS", 500)

    def spy(p, r, t, queries, **k):  # the tiles a chunk asks: each query's first box holding it
        inside = np.stack([np.all((queries >= lo) & (queries <= hi), axis=1) for lo, hi in t.boxes])
        asked.append(np.unique(np.argmax(inside, axis=0)).size)
        return real(p, r, t, queries, **k)

    monkeypatch.setattr(ridge, "radius_neighbors", spy)
    got = ridge.ridge_distance(pts, normals, saliency, rows, 0.1, 0.3, tree)
    assert np.count_nonzero(want) > rows.size // 2
    if _backend.use_numba():  # the whole grid's balls, bit for bit
        assert np.array_equal(got, want)
    else:  # per-tile KD-trees: equal distances' neighbours in another order (sums to the last bit)
        np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-15)
    # consecutive runs of tiles: no more tile visits than chunks + tiles (all of them: chunks × tiles)
    assert len(asked) == -(-rows.size // 500) and sum(asked) <= len(asked) + len(tree.boxes) < len(asked) * 3

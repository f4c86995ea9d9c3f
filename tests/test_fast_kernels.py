"""The compiled helpers added for speed equal what they replace: the radix argsort
equals NumPy's stable argsort, the parallel gather equals fancy indexing, and the kNN
grid's search for some rows equals the full kNN's rows and brute force."""

from __future__ import annotations

import numpy as np
import pytest

import featdet
from featdet import _backend, neighbors, synthetic

needs_numba = pytest.mark.skipif(not _backend.HAVE_NUMBA, reason="numba is not installed")


@needs_numba
@pytest.mark.parametrize("high", [1, 3, 1000, 2**21, 2**40, 2**62])
def test_radix_argsort_is_the_stable_argsort(high):
    from featdet.kernels import grid, sort

    rng = np.random.default_rng(high % 97)
    for n in (1, 2, 17, 5000):
        keys = rng.integers(0, high, n).astype(np.int64)
        order, skeys = sort._radix_argsort(keys)
        assert np.array_equal(order, np.argsort(keys, kind="stable")) and np.array_equal(skeys, np.sort(keys))
        keys.sort()
        assert np.array_equal(sort._radix_argsort(keys)[0], np.arange(n))
    negative = np.array([3, -1, 2, -1], dtype=np.int64)  # NumPy's sort
    assert np.array_equal(sort.stable_argsort(negative), [1, 3, 2, 0])


@needs_numba
def test_stable_argsort_wrapper_above_and_below_the_radix_size(monkeypatch):
    from featdet.kernels import grid, sort

    keys = np.random.default_rng(1).integers(0, 50, 3000).astype(np.int64)
    for size in (10, 10**9):
        monkeypatch.setattr(sort, "RADIX_MIN", size)
        assert np.array_equal(sort.stable_argsort(keys), np.argsort(keys, kind="stable"))
        order, skeys = sort.stable_argsort(keys, with_keys=True)
        assert np.array_equal(skeys, keys[order])


@needs_numba
def test_take_rows_is_fancy_indexing(monkeypatch):
    from featdet.kernels import grid, sort

    monkeypatch.setattr(sort, "RADIX_MIN", 10)
    rng = np.random.default_rng(2)
    a = rng.random((1000, 3))
    perm = rng.permutation(1000)
    assert np.array_equal(sort.take_rows(a, perm), a[perm])
    b = a.astype(np.float32)  # other dtypes and shapes: NumPy
    assert np.array_equal(sort.take_rows(b, perm), b[perm])
    assert np.array_equal(sort.take_rows(a[:, 0], perm), a[perm, 0])


@needs_numba
@pytest.mark.parametrize("k", [1, 9, 17, 33])
def test_knn_of_some_rows_is_the_full_knn(monkeypatch, k):
    monkeypatch.setattr(_backend, "BACKEND", "numba")
    c = synthetic.cube(6000, seed=3)
    rng = np.random.default_rng(k)
    pts = c.points + 1e-4 * rng.standard_normal(c.points.shape)  # no equal distances
    rows = np.sort(rng.choice(len(pts), 700, replace=False))
    got = neighbors.knn(pts, k, rows=rows)
    full = neighbors.knn(pts, k)[rows]
    assert got.dtype == full.dtype and np.array_equal(got, full)
    d = np.linalg.norm(pts[rows][:, None, :] - pts[None, :, :], axis=2)
    np.testing.assert_allclose(np.take_along_axis(d, got.astype(np.int64), 1), np.sort(d, axis=1)[:, :k],
                               rtol=1e-12)
    # any order, repeated rows and none at all
    some = np.array([5, 4000, 5, 17, 4000])
    assert np.array_equal(neighbors.knn(pts, k, rows=some), neighbors.knn(pts, k)[some])
    assert neighbors.knn(pts, k, rows=np.zeros(0, np.int64)).shape == (0, k)


@needs_numba
def test_knn_of_some_rows_of_a_far_outlier(monkeypatch):
    monkeypatch.setattr(_backend, "BACKEND", "numba")
    pts = np.random.default_rng(4).random((3000, 3))
    pts[:, 2] *= 0.01
    pts[-1] = (0.5, 0.5, 400.0)  # beyond MAX_RING rings: the far rows' scan answers it
    rows = np.array([0, 2999])
    got = neighbors.knn(pts, 12, rows=rows)
    d = np.linalg.norm(pts[rows][:, None, :] - pts[None, :, :], axis=2)
    np.testing.assert_allclose(np.take_along_axis(d, got.astype(np.int64), 1), np.sort(d, axis=1)[:, :12],
                               rtol=1e-12)


@needs_numba
@pytest.mark.parametrize("cloud", ["random", "lattice", "duplicates"])
def test_far_rows_scan_is_the_sorted_brute_force_and_the_kd_tree(cloud):
    """The far rows' scan: rows by (d², id) of the brute force, its distances bit for bit; on
    distinct distances the KD-tree's rows themselves (which it replaces below FAR_SCAN_PAIRS)."""
    from featdet.kernels import neighbors as kn

    rng = np.random.default_rng(7)
    pts = {"random": rng.random((2000, 3)), "lattice": rng.integers(0, 5, (1500, 3)).astype(float),
           "duplicates": np.repeat(rng.random((400, 3)), 3, axis=0)}[cloud]
    rows = rng.choice(pts.shape[0], 60, replace=False)
    for k in (1, 8, 17, 33):
        dist, idx = kn._far_knn(pts, k, rows)
        diff = pts[rows][:, None, :] - pts[None, :, :]
        d2 = (diff[..., 0] * diff[..., 0] + diff[..., 1] * diff[..., 1]) + diff[..., 2] * diff[..., 2]
        ref = np.argsort(d2, axis=1, kind="stable")[:, :k]  # equal d²: the smaller id first
        assert np.array_equal(idx, ref)
        tree_d, tree_i = kn._tree_knn(pts, k, rows)
        assert np.array_equal(dist, tree_d)  # the same distances, bit for bit
        if cloud == "random":
            assert np.array_equal(idx, tree_i)


@needs_numba
def test_far_rows_beyond_the_scan_budget_take_the_kd_tree(monkeypatch):
    from featdet.kernels import neighbors as kn

    pts = np.random.default_rng(4).random((3000, 3))
    pts[:, 2] *= 0.01
    pts[-5:] = [(0.5, 0.5, 400.0 + dz) for dz in (0.0, 0.3, 0.7, 1.6, 2.9)]  # beyond MAX_RING rings (no tie)
    scanned = kn.knn(pts, 12)
    monkeypatch.setattr(kn, "FAR_SCAN_PAIRS", 0)
    assert np.array_equal(kn.knn(pts, 12), scanned)
    assert np.array_equal(kn.knn_rows(pts, 12, np.arange(2990, 3000)), scanned[2990:])


def test_detection_in_input_order_on_large_clouds_is_the_same(monkeypatch):
    """The gathers above RADIX_MIN rows (parallel) give the labels of plain indexing."""
    if not _backend.HAVE_NUMBA:
        pytest.skip("numba is not installed")
    from featdet.kernels import grid, sort

    c = synthetic.cube(4000, seed=5)
    monkeypatch.setattr(_backend, "BACKEND", "numba")
    a = featdet.detect(c.points)
    monkeypatch.setattr(sort, "RADIX_MIN", 100)
    grid._CELL_CACHE.clear()
    b = featdet.detect(c.points)
    assert np.array_equal(a.feature, b.feature) and np.array_equal(a.saliency, b.saliency)
    assert np.array_equal(a.normals, b.normals)


@needs_numba
@pytest.mark.parametrize("walls", [False, True])
def test_two_scale_variances_are_the_numpy_ones_bit_for_bit(monkeypatch, walls):
    from featdet.levers import adaptive

    rng = np.random.default_rng(6)
    pts = rng.random((3000, 3))
    pts[:, 2] = 0.1 * np.sin(4 * pts[:, 0]) + 0.003 * rng.standard_normal(3000)
    nb = neighbors.knn(pts, 17)
    face = (rng.random(3000) < 0.2, 0.01 * rng.random(3000)) if walls else None
    pair = adaptive.plane_residual_pair(pts, nb, 8, 16)  # the same residuals for both
    out = []
    for name in ("numpy", "numba"):
        monkeypatch.setattr(_backend, "BACKEND", name)
        out.append(adaptive.two_scale_variances(pts, nb, 8, 16, face, pair))
    assert np.array_equal(out[0], out[1])
    assert out[0].std() > 0


@needs_numba
def test_the_kept_grid_is_the_grid_of_the_ordered_points(monkeypatch):
    from featdet.kernels import grid, order, sort

    monkeypatch.setattr(_backend, "BACKEND", "numba")
    monkeypatch.setattr(sort, "RADIX_MIN", 100)
    pts = synthetic.cube(5000, seed=7).points
    perm = order.spatial_order(pts, keep_grid=True)
    ordered = pts[perm]
    kept = grid._kept_grid(ordered, grid.KNN_OCCUPANCY)
    grid._KEPT.clear()
    fresh = grid._grid_for_knn(ordered, grid.KNN_OCCUPANCY)
    assert kept is not None and kept is not fresh
    for name in ("order", "sp", "ukeys", "cstart", "dims", "params"):
        assert np.array_equal(getattr(kept, name), getattr(fresh, name)), name
    assert kept.h == fresh.h
    # only for those very coordinates, in that order
    order.spatial_order(pts, keep_grid=True)
    moved = ordered.copy()
    moved[10, 2] += 1e-9
    assert grid._kept_grid(moved, grid.KNN_OCCUPANCY) is None
    assert grid._kept_grid(ordered[::-1].copy(), grid.KNN_OCCUPANCY) is None
    assert grid._kept_grid(ordered, 2 * grid.KNN_OCCUPANCY) is None
    # a detection forgets it after its statistics, and labels as without it
    a = featdet.detect(pts)
    assert grid._KEPT == []
    monkeypatch.setattr(sort, "RADIX_MIN", 10**9)
    b = featdet.detect(pts)
    assert np.array_equal(a.feature, b.feature) and np.array_equal(a.saliency, b.saliency)


@needs_numba
def test_band_selection_is_the_insertion():
    """The kNN shortlist by distance bands keeps what inserting each candidate in turn
    keeps, in the same order, equal distances (here: many) included."""
    from featdet.kernels import neighbors as kn

    rng = np.random.default_rng(6)
    for trial in range(300):
        nin = int(rng.integers(1, 80))
        k = int(rng.integers(1, nin + 1))
        levels = int(rng.integers(1, 12))  # few distinct distances: ties
        cd = rng.integers(0, levels, nin).astype(np.float64) * (0.81 / levels)
        if trial % 3 == 0:
            cd = rng.random(nin) * 0.81
        ci = rng.permutation(1000)[:nin].astype(np.int64)
        ref_d, ref_i = np.empty(k), np.empty(k, dtype=np.int64)
        cnt = 0
        for p in range(nin):
            cnt = kn._insert(ref_d, ref_i, cnt, k, cd[p], ci[p])
        for nbands in (1, 3, 32):
            bd, bi = np.empty(k), np.empty(k, dtype=np.int64)
            cb, sd, si = np.empty(nin, np.int64), np.empty(nin), np.empty(nin, np.int64)
            got = kn._band_select(cd, ci, nin, k, bd, bi, nbands / 0.81, nbands, np.empty(nbands, np.int64),
                                  cb, sd, si)
            assert got == cnt == k
            assert np.array_equal(bd, ref_d) and np.array_equal(bi, ref_i)
            assert np.array_equal(bd, np.sort(cd, kind="stable")[:k])


@needs_numba
@pytest.mark.parametrize("cloud", ["lattice", "surface"])
def test_knn_grid_bands_equal_the_reference_insertion(cloud):
    """knn_grid's rows with the banded shortlist equal those of the plain insertion (its
    reference), ties in the same order (a lattice: every distance repeated)."""
    from featdet.kernels import grid, neighbors as kn

    rng = np.random.default_rng(7)
    if cloud == "lattice":
        g = np.arange(18, dtype=np.float64)
        pts = np.stack(np.meshgrid(g, g, g[:6], indexing="ij"), -1).reshape(-1, 3)
    else:
        pts = synthetic.cube(6000, seed=8).points
    pts = pts[rng.permutation(len(pts))]
    for k, ring0, target in ((9, 1, None), (17, 1, None), (33, 2, grid.KNN_OCCUPANCY)):
        g_ = grid._grid_for_knn(pts, target or max(grid.KNN_OCCUPANCY, k / 2.0))
        n = len(pts)
        rows = {}
        for nbands in (0, 1, kn.KNN_BANDS, kn.knn_bands(k)):
            out, todo = np.empty((n, k), np.int32), np.empty(n, np.bool_)
            kn.knn_grid(g_.sp, g_.order, g_.ukeys, g_.cstart, g_.dims, g_.h, k, out, np.empty((1, 1)), False,
                        todo, kn._ALL_ROWS, ring0, nbands)
            assert not todo.any()
            rows[nbands] = out
        assert all(np.array_equal(rows[0], r) for r in rows.values())
        d = np.linalg.norm(pts[:300, None, :] - pts[None, :, :], axis=2)
        np.testing.assert_allclose(np.take_along_axis(d, rows[0][:300].astype(np.int64), 1),
                                   np.sort(d, axis=1)[:, :k], rtol=1e-12, atol=1e-12)

"""Shortcuts taken for speed or memory give exactly what the plain code gives.

Each fast path below replaces a simpler computation whose result it must reproduce
bit for bit (the labels must not move): the fused residual pass, the compiled
neighbour distances, the partial ranking of the last round, the CSR compaction of
the wall split, the orientation working in place, and the kNN rows as int32.
"""

from __future__ import annotations

import numpy as np
import pytest

import featdet
from featdet import _backend, neighbors, normals, synthetic
from featdet.levers import adaptive
from featdet.levers.sheets import keep_entries

BACKENDS = ["numpy"] + (["numba"] if _backend.HAVE_NUMBA else [])
needs_numba = pytest.mark.skipif(not _backend.HAVE_NUMBA, reason="numba is not installed")


@pytest.fixture(params=BACKENDS)
def backend(request, monkeypatch):
    monkeypatch.setattr(_backend, "BACKEND", request.param)
    return request.param


def _noisy_part(n=3000, seed=0):
    cloud = synthetic.cube(n, seed=seed, noise=0.004)
    return cloud.points + 1e3  # far from the origin: sums relative to each point matter


def test_residual_pair_equals_two_residual_passes(backend):
    pts = _noisy_part()
    nb = neighbors.knn(pts, 17)
    r8, r16 = adaptive.plane_residual_pair(pts, nb, 8, 16)
    assert np.array_equal(r8, adaptive.plane_residuals(pts, nb, 8))
    assert np.array_equal(r16, adaptive.plane_residuals(pts, nb, 16))
    # and the two-scale noise estimate given them is the one computing them
    assert adaptive.estimate_noise_two_scale(pts, nb, residuals=(r8, r16)) == adaptive.estimate_noise_two_scale(pts, nb)


def test_neighbour_distances_equal_numpys_norm(backend):
    pts = _noisy_part(seed=1)
    nb = neighbors.knn(pts, 17)
    for col in (1, 16):
        want = np.linalg.norm(pts[nb[:, col]] - pts, axis=1)
        assert np.array_equal(adaptive.neighbour_distances(pts, nb, col), want)
        assert np.array_equal(adaptive.neighbour_distances(pts, nb.astype(np.int64), col), want)


def _ranked_by_sort(ids, values, take):
    return np.sort(ids[np.lexsort((ids, -values))][:take])


@pytest.mark.parametrize("seed", range(4))
def test_top_ranked_is_the_sorted_prefix(seed):
    rng = np.random.default_rng(seed)
    ids = np.sort(rng.choice(10_000, size=2000, replace=False))
    values = np.round(rng.random(2000), 2)  # many ties, across the cut
    values[::7] = 0.0
    values[::11] = -0.0
    for take in (0, 1, 5, 999, 1000, 1999, 2000, 2500):
        assert np.array_equal(adaptive.top_ranked(ids, values, take), _ranked_by_sort(ids, values, take))
    values[3] = np.nan
    for take in (10, 1999):
        assert np.array_equal(adaptive.top_ranked(ids, values, take), _ranked_by_sort(ids, values, take))


def _keep_entries_reference(indptr, indices, keep):
    rows = [indices[indptr[i]:indptr[i + 1]][keep[indptr[i]:indptr[i + 1]]] for i in range(indptr.size - 1)]
    ptr = np.zeros_like(indptr)
    np.cumsum([r.size for r in rows], out=ptr[1:])
    return ptr, np.concatenate(rows).astype(indices.dtype)


def test_keep_entries_equals_a_row_by_row_filter():
    rng = np.random.default_rng(5)
    sizes = rng.integers(0, 6, size=400)  # empty rows too
    indptr = np.zeros(401, dtype=np.int64)
    np.cumsum(sizes, out=indptr[1:])
    indices = rng.integers(0, 400, size=int(indptr[-1])).astype(np.int32)
    for share in (0.0, 0.02, 0.5, 1.0):
        keep = rng.random(indices.size) >= share
        got, want = keep_entries(indptr, indices, keep), _keep_entries_reference(indptr, indices, keep)
        assert np.array_equal(got[0], want[0]) and np.array_equal(got[1], want[1])


@needs_numba
def test_keep_entries_in_place_equals_the_copy(monkeypatch):
    """The compiled in-place compaction (the balls' own arrays) gives the NumPy copy's CSR."""
    monkeypatch.setattr(_backend, "BACKEND", "numba")
    rng = np.random.default_rng(6)
    sizes = rng.integers(0, 6, size=400)
    indptr = np.zeros(401, dtype=np.int64)
    np.cumsum(sizes, out=indptr[1:])
    indices = rng.integers(0, 400, size=int(indptr[-1])).astype(np.int32)
    for share in (0.0, 0.02, 0.5, 1.0):
        keep = rng.random(indices.size) >= share
        want = _keep_entries_reference(indptr, indices, keep)
        ptr, ind = indptr.copy(), indices.copy()
        got = keep_entries(ptr, ind, keep, in_place=True)
        assert np.array_equal(got[0], want[0]) and np.array_equal(got[1], want[1])
        assert got[0] is ptr and (got[1] is ind or got[1].base is ind)  # in place


@needs_numba
def test_orientation_in_place_equals_on_a_copy(monkeypatch):
    monkeypatch.setattr(_backend, "BACKEND", "numba")
    pts = _noisy_part(seed=2)
    nb = neighbors.knn(pts, 17)
    assert nb.dtype == np.int32
    raw = normals.covariance_normals(pts, nb)
    ref = normals.orient_mst_reference(pts, raw, nb)
    copy = nb.copy()
    assert np.array_equal(normals.orient_mst(pts, raw, nb), ref)
    assert np.array_equal(nb, copy)  # not asked to: untouched
    assert np.array_equal(normals.orient_mst(pts, raw, nb.astype(np.int64), overwrite=True), ref)
    assert np.array_equal(normals.orient_mst(pts, raw, nb, overwrite=True), ref)
    # in place: each row keeps its entries, in another order
    assert np.array_equal(np.sort(nb, axis=1), np.sort(copy, axis=1))
    # the normals flipped in place (out=normals), on both backends
    for backend in ("numba", "numpy"):
        monkeypatch.setattr(_backend, "BACKEND", backend)
        own = raw.copy()
        assert normals.orient_mst(pts, own, copy, out=own) is own
        assert np.array_equal(own, ref)


@pytest.mark.slow  # compiles every kernel a second time, for int64 rows (minutes on a loaded machine)
def test_detect_keeps_its_labels_with_int64_neighbours(backend, monkeypatch):
    # The kNN rows are int32 below 2**31 points; the same detection from int64 rows
    # (clouds above that) gives the same result.
    cloud = synthetic.cube(4000, seed=6, noise=0.002)
    a = featdet.detect(cloud.points)
    real = neighbors.knn

    def knn64(*args, **kw):
        return real(*args, **kw).astype(np.int64)

    monkeypatch.setattr("featdet.stages.knn", knn64)
    b = featdet.detect(cloud.points)
    assert np.array_equal(a.labels, b.labels) and np.array_equal(a.saliency, b.saliency)
    assert np.array_equal(a.normals, b.normals)


def test_wall_rows_only_keep_the_own_face_mask(backend):
    from featdet.levers.sheets import own_face_mask, sheet_split, wall_rows_only

    rng = np.random.default_rng(7)
    xy = rng.random((3000, 2)) * 20
    pts = np.column_stack([xy, np.where(rng.random(3000) < 0.5, 0.0, 0.6)])  # a thin wall
    pts[:1000, 2] = xy[:1000, 0] * 0.3  # and a slope beside it
    nb = neighbors.knn(pts, 17)
    walls = sheet_split(pts, nb, 0.4)
    assert walls.wall.any()
    indptr, indices = neighbors.radius_neighbors(pts, 1.2, sort=False)
    small = wall_rows_only(walls)
    assert small.spread is None
    assert np.array_equal(own_face_mask(pts, indptr, indices, small.wall, small.normal, small.cut),
                          own_face_mask(pts, indptr, indices, walls.wall, walls.normal, walls.cut))


def _lattice(n_side=12):
    g = np.arange(n_side, dtype=np.float64)
    x, y = np.meshgrid(g, g)
    return np.column_stack([x.ravel(), y.ravel(), np.zeros(x.size)])  # every row ties


def test_leading_ties_equal_the_reference_and_find_ties(backend, monkeypatch):
    rng = np.random.default_rng(3)
    random = rng.random((3000, 3)) * [10.0, 10.0, 0.1] + 1e3
    copies = random.copy()
    copies[1::97] = copies[::97][: copies[1::97].shape[0]]  # some points duplicated
    for pts in (random, _lattice(), copies):
        rows = neighbors.knn(pts, 32)
        got = neighbors.leading_ties(pts, rows, 18)
        monkeypatch.setattr(_backend, "BACKEND", "numpy")
        ref = neighbors.leading_ties(pts, rows, 18)
        monkeypatch.setattr(_backend, "BACKEND", backend)
        d = np.linalg.norm(pts[rows[:, :18]] - pts[:, None], axis=2)
        exact = (np.diff(d, axis=1) == 0).any(axis=1)  # the exact ties are among those found
        assert np.array_equal(got, ref) and not (exact & ~got).any()
    assert not neighbors.leading_ties(random, neighbors.knn(random, 32), 18).any()  # a random sample: none
    assert neighbors.leading_ties(_lattice(), neighbors.knn(_lattice(), 32), 18).all()
    assert neighbors.leading_ties(copies, neighbors.knn(copies, 32), 18)[::97].any()  # a copy ties at 0


def test_shared_knn_rows_are_the_separate_queries(backend):
    from featdet.stages import shared_knn

    rng = np.random.default_rng(4)
    for pts in (rng.random((4000, 3)) * [10.0, 10.0, 0.2], _lattice(15)):
        rows, wide = shared_knn(pts, 17, 32)
        assert np.array_equal(rows, neighbors.knn(pts, 17)) and rows.flags.c_contiguous
        assert np.array_equal(wide, neighbors.knn(pts, 32))
    rows, wide = shared_knn(pts, 17, 0)
    assert wide is None and np.array_equal(rows, neighbors.knn(pts, 17))


def _fandisk_part(n=12_000):
    from featdet.mesh import fandisk

    return fandisk(n, seed=1).points


def test_detect_with_shared_face_rows_equals_separate_queries(backend, monkeypatch):
    # crease_faces' 32-NN rows from the statistics' query, its codes before the balls: the labels,
    # saliency and normals of separate queries (the faces' codes computed in the creases stage).
    from featdet import stages
    from featdet.stages import cloud_stats

    pts = _fandisk_part()
    stats = cloud_stats(pts)
    assert stats.noise == 0
    shared = featdet.detect(pts)
    given = featdet.detect(pts, stats=stats)
    assert "faces" in shared.timings and "faces" in given.timings  # the shared rows were used
    monkeypatch.setattr(stages, "face_rows_width", lambda params: 0)
    for fast, kw in ((shared, {}), (given, {"stats": stats})):
        plain = featdet.detect(pts, **kw)
        assert "faces" not in plain.timings
        assert np.array_equal(fast.feature, plain.feature) and np.array_equal(fast.boundary, plain.boundary)
        assert np.array_equal(fast.saliency, plain.saliency) and np.array_equal(fast.normals, plain.normals)
    assert shared.feature.sum() > 100


def test_noisy_clouds_hold_no_face_rows(backend):
    from featdet.stages import statistics_and_face_rows, spatially_ordered
    from featdet.params import parse_params

    cloud = synthetic.cube(4000, seed=6, noise=0.01)
    points, _, _, tree = spatially_ordered(featdet.cloud.PointCloud.from_arrays(cloud.points), None)
    stats, rows, _, wide = statistics_and_face_rows(points, parse_params({}), tree)
    assert stats.noise > 0 and wide is None and rows.shape[1] == 17
    assert "faces" not in featdet.detect(cloud.points).timings
    # and on the clean cube the rows are kept, 32 wide
    clean = synthetic.cube(4000, seed=6)
    points, _, _, tree = spatially_ordered(featdet.cloud.PointCloud.from_arrays(clean.points), None)
    stats, rows, _, wide = statistics_and_face_rows(points, parse_params({}), tree)
    assert stats.noise == 0 and wide.shape[1] == 32 and np.array_equal(wide[:, :17], rows)


def test_the_noise_guess_decides_the_speed_only(backend, monkeypatch):
    # looks_noisy only chooses the width of the statistics' query: a noisy cloud read as clean (the
    # wider query, dropped) and a clean one read as noisy (crease_faces' own query) keep their labels.
    from featdet import stages

    # 20K points: above the guess's floor (4 x NOISE_GUESS_SAMPLE), below it every cloud reads clean.
    noisy = synthetic.cube(20_000, seed=6, noise=0.01).points
    clean = _fandisk_part(20_000)
    params = featdet.params.parse_params({})
    assert stages.looks_noisy(noisy, params) and not stages.looks_noisy(clean, params)
    for pts in (noisy, clean):
        want = featdet.detect(pts)  # the cloud's own guess
        assert ("faces" in want.timings) == (pts is clean)
        guess = pts is clean  # the other guess (the own one would repeat want's run)
        monkeypatch.setattr(stages, "looks_noisy", lambda *a, g=guess: g)
        got = featdet.detect(pts)
        assert np.array_equal(got.feature, want.feature) and np.array_equal(got.saliency, want.saliency)
        assert ("faces" in got.timings) == (pts is clean and not guess)
        monkeypatch.undo()
        monkeypatch.setattr(_backend, "BACKEND", backend)

"""The compiled (Numba) kernels equal the NumPy reference path and brute force.

Every test that takes the ``backend`` fixture runs once per implementation (the
SciPy-style "one fixture running a test over both implementations"); the
``both`` helper runs a function under each backend and returns the two results.
"""

from __future__ import annotations

import numpy as np
import pytest

import brute

import featdet
from featdet import _backend, boundary, neighbors, normals, saliency, splitting, synthetic
from featdet.levers import adaptive, denoise

BACKENDS = ["numpy"] + (["numba"] if _backend.HAVE_NUMBA else [])
needs_numba = pytest.mark.skipif(not _backend.HAVE_NUMBA, reason="numba is not installed")


@pytest.fixture(params=BACKENDS)
def backend(request, monkeypatch):
    """Runs a test over both implementations."""
    monkeypatch.setattr(_backend, "BACKEND", request.param)
    return request.param


def both(monkeypatch, fn, *args, **kw):
    """(numpy result, numba result) of ``fn(*args, **kw)``."""
    out = []
    for name in ("numpy", "numba"):
        monkeypatch.setattr(_backend, "BACKEND", name)
        out.append(fn(*args, **kw))
    return out


def crease(n, seed=0, noise=0.01):
    """A noisy crease (two planes meeting at x = 0.5) in the unit square, and random normals."""
    rng = np.random.default_rng(seed)
    pts = rng.random((n, 3))
    pts[:, 2] = 0.15 * np.abs(pts[:, 0] - 0.5) + noise * rng.standard_normal(n)
    nrm = rng.standard_normal((n, 3))
    nrm /= np.linalg.norm(nrm, axis=1)[:, None]
    return pts, nrm


def brute_dist(points, queries=None):
    queries = points if queries is None else queries
    return np.linalg.norm(queries[:, None, :] - points[None, :, :], axis=2)


# ----------------------------------------------------------------------------- neighbours


@pytest.mark.parametrize("seed", range(3))
def test_mean_spacing_is_brute_force(backend, seed):
    pts, _ = crease(700, seed)
    pts[5] = pts[6]  # a duplicate contributes 0
    d = brute_dist(pts)
    np.fill_diagonal(d, np.inf)
    assert neighbors.mean_spacing(pts) == pytest.approx(d.min(axis=1).mean(), rel=1e-12)


@pytest.mark.parametrize("k", [1, 2, 7, 17])
def test_knn_is_brute_force(backend, k):
    pts, _ = crease(600, 1)
    pts = np.vstack([pts, [[5.0, 5.0, 5.0]]])  # an outlier: the ring search must reach it
    idx = neighbors.knn(pts, k)
    assert idx.shape == (len(pts), k) and idx.dtype == np.int32  # ids as the CSR balls' (int64 from 2**31 points)
    d = brute_dist(pts)
    got = np.take_along_axis(d, idx, axis=1)
    ref = np.sort(d, axis=1)[:, :k]
    assert np.allclose(got, ref, rtol=0, atol=1e-15)  # same distances: same neighbours up to ties
    assert (np.diff(got, axis=1) >= 0).all()  # rows sorted by distance
    assert (idx[:, 0] == np.arange(len(pts))).all()  # no duplicates here: itself first


def test_knn_with_more_neighbours_than_points(backend):
    pts = np.random.default_rng(0).random((5, 3))
    idx = neighbors.knn(pts, 9)
    assert idx.shape == (5, 5)
    assert all(sorted(r) == list(range(5)) for r in idx.tolist())


@pytest.mark.parametrize("sort", [True, False])
def test_radius_neighbors_are_brute_force(backend, sort):
    rng = np.random.default_rng(3)
    pts = rng.random((500, 3))
    pts[:60] *= 0.1  # uneven density
    ip, ind = neighbors.radius_neighbors(pts, 0.15, sort=sort)
    d = brute_dist(pts)
    assert ind.dtype == np.int32 and ip[-1] == (d < 0.15).sum()
    for i in range(len(pts)):
        row = ind[ip[i] : ip[i + 1]]
        assert sorted(row.tolist()) == np.flatnonzero(d[i] < 0.15).tolist()
        if sort:
            assert (np.diff(d[i, row]) >= 0).all()


def test_radius_neighbors_of_other_queries(backend):
    rng = np.random.default_rng(4)
    pts = rng.random((300, 3))
    qs = np.vstack([rng.random((25, 3)), [[3.0, 3.0, 3.0], [-0.1, 0.5, 0.5]]])  # one far, one just outside
    ip, ind = neighbors.radius_neighbors(pts, 0.2, queries=qs)
    d = brute_dist(pts, qs)
    for i in range(len(qs)):
        assert sorted(ind[ip[i] : ip[i + 1]].tolist()) == np.flatnonzero(d[i] < 0.2).tolist()


def test_spatial_order_is_a_local_permutation(backend):
    pts, _ = crease(3000, 2)
    perm = neighbors.spatial_order(pts)
    assert perm.dtype == np.int64 and np.array_equal(np.sort(perm), np.arange(len(pts)))
    # neighbours in space are near in the order: the mean index gap of nearest neighbours shrinks
    nn = neighbors.knn(pts, 2)[:, 1]
    inv = np.empty_like(perm)
    inv[perm] = np.arange(perm.size)
    assert np.abs(inv[nn] - inv).mean() < 0.2 * np.abs(nn - np.arange(len(pts))).mean()


@needs_numba
def test_morton_order_equals_the_numpy_one(monkeypatch):
    from featdet.kernels import order

    pts, _ = crease(2000, 2)
    monkeypatch.setattr(_backend, "BACKEND", "numpy")
    assert np.array_equal(order.morton_order(pts), neighbors.spatial_order(pts))


@needs_numba
def test_degenerate_grids(monkeypatch):
    monkeypatch.setattr(_backend, "BACKEND", "numba")
    same = np.zeros((6, 3))
    assert neighbors.knn(same, 3).shape == (6, 3)
    ip, ind = neighbors.radius_neighbors(same, 0.5)
    assert (np.diff(ip) == 6).all()
    line = np.c_[np.arange(50.0), np.zeros(50), np.zeros(50)]  # flat in two axes
    assert neighbors.mean_spacing(line) == pytest.approx(1.0)
    ip, ind = neighbors.radius_neighbors(line, 1.5)
    assert np.diff(ip).tolist() == [2] + [3] * 48 + [2]
    ip, ind = neighbors.radius_neighbors(line, 0.0)
    assert ip[-1] == 0


def far_outlier(z, n=300, at=152):
    """The fuzzing's cube with one point moved to height ``z`` (far outside the cloud)."""
    pts = synthetic.cube(n, seed=2).points.copy()
    pts[at, 2] = z
    return pts


def assert_neighbours_are_brute_force(pts, ks=(1, 2, 9, 31), radius=None):
    """mean_spacing, knn (for each k) and radius balls of ``pts`` equal brute force."""
    d = brute_dist(pts)
    off = d.copy()
    np.fill_diagonal(off, np.inf)
    assert neighbors.mean_spacing(pts) == pytest.approx(off.min(axis=1).mean(), rel=1e-12)
    ref_sorted = np.sort(d, axis=1)
    for k in ks:
        idx = neighbors.knn(pts, k)
        k = min(k, len(pts))
        assert idx.shape == (len(pts), k) and idx.min() >= 0 and idx.max() < len(pts)
        got = np.take_along_axis(d, idx, axis=1)
        assert np.allclose(got, ref_sorted[:, :k], rtol=1e-12, atol=1e-15)
    radius = 0.15 if radius is None else radius
    ip, ind = neighbors.radius_neighbors(pts, radius)
    assert ip[-1] == (d < radius).sum()
    for i in range(len(pts)):
        assert sorted(ind[ip[i] : ip[i + 1]].tolist()) == np.flatnonzero(d[i] < radius).tolist()


@pytest.mark.parametrize("z", [1e6, 1e9, -1e9, 1e30, 1e100])
def test_far_outlier_neighbours_are_brute_force(backend, z):
    # Once the grid's ring search grew to distance / h rings (shells of ring²
    # cells, scratch allocated per ring) for such a point: MemoryError inside a
    # parallel loop, rows left unwritten, out-of-bounds reads downstream.
    assert_neighbours_are_brute_force(far_outlier(z))


@pytest.mark.parametrize("z", [1e9, 1e100])
def test_far_outlier_boundary_tensors_are_brute_force(backend, z):
    pts = far_outlier(z)
    rb = 0.3
    got = boundary.voting_tensors(pts, rb)
    score, _ = boundary.detect_boundary(pts, rb, 0.4)
    for i in list(range(0, len(pts), 11)) + [152]:
        assert np.allclose(got[i], brute.voting_tensor(pts, i, rb), rtol=1e-10, atol=1e-14)
    assert np.allclose(score, boundary.boundary_scores(got), atol=1e-12)


def test_far_queries_have_no_radius_neighbours(backend):
    pts = synthetic.cube(300, seed=2).points
    qs = np.array([[0.5, 0.5, 1e9], [-1e100, 0.5, 0.5], [0.5, 1e100, 1e100], [0.5, 0.5, 0.5]])
    ip, ind = neighbors.radius_neighbors(pts, 0.2, queries=qs)
    d = brute_dist(pts, qs)
    for i in range(len(qs)):
        assert sorted(ind[ip[i] : ip[i + 1]].tolist()) == np.flatnonzero(d[i] < 0.2).tolist()


def test_duplicated_points(backend):
    rng = np.random.default_rng(5)
    pts = rng.random((200, 3))
    pts = np.vstack([pts, pts[:50], np.repeat(pts[7:8], 40, axis=0)])  # pairs and a pile of 41
    assert_neighbours_are_brute_force(pts, ks=(1, 2, 9, 45))


@pytest.mark.parametrize("shape", ["line", "plane", "diagonal"])
def test_collinear_and_coplanar_clouds(backend, shape):
    rng = np.random.default_rng(6)
    t = rng.random((400, 3))
    if shape == "line":
        pts = np.c_[t[:, 0], np.zeros(400), np.zeros(400)]
    elif shape == "plane":
        pts = np.c_[t[:, :2], np.full(400, 3.0)]
    else:  # a line along the diagonal, far from the origin
        pts = 1e6 + t[:, :1] * np.array([[1.0, 1.0, 1.0]])
    assert_neighbours_are_brute_force(pts, radius=0.02)


@pytest.mark.parametrize("gap", [1e3, 1e9])
def test_two_far_clusters(backend, gap):
    rng = np.random.default_rng(7)
    pts = np.vstack([rng.random((40, 3)), gap + rng.random((260, 3))])
    # k = 50 > 40: the small cluster's rows reach into the far one
    assert_neighbours_are_brute_force(pts, ks=(1, 9, 50), radius=0.3)


def test_huge_extents(backend):
    rng = np.random.default_rng(8)
    pts = np.vstack([rng.random((250, 3)), rng.uniform(-1e9, 1e9, (50, 3))])
    assert_neighbours_are_brute_force(pts, ks=(1, 2, 9, 31), radius=0.25)


def test_a_dense_cluster_in_a_sparse_cloud(backend):
    # One cell size cannot fit both parts: the numba backend gives up its grid
    # (GRID_MAX_POPULATION) rather than scanning the cluster quadratically.
    rng = np.random.default_rng(9)
    pts = np.vstack([rng.random((400, 3)), 0.5 + 1e-4 * rng.random((2600, 3))])
    d = None
    for k in (2, 31):
        idx = neighbors.knn(pts, k)
        sub = np.arange(0, len(pts), 13)
        d = np.linalg.norm(pts[sub, None, :] - pts[None, :, :], axis=2)
        got = np.take_along_axis(d, idx[sub], axis=1)
        assert np.allclose(got, np.sort(d, axis=1)[:, :k], rtol=1e-12, atol=1e-15)
    assert neighbors.spatial_order(pts).size == len(pts)


@needs_numba
def test_grids_decline_what_they_cannot_search_exactly():
    from featdet.kernels import grid as kgrid
    from featdet.kernels import neighbors as kneighbors

    pts = far_outlier(1e9)
    assert kgrid.Grid(np.delete(pts, 152, axis=0), 0.15).fits  # without the outlier
    assert not kgrid.Grid(pts, 0.15).fits  # 7e9 cells along z: imprecise cell indices
    assert not kgrid.Grid(far_outlier(1e100), 0.15).fits  # coarsened to keep int64 keys
    # the ring search stops at MAX_RING and flags the outlier for the KD-tree
    grid = kgrid._occupancy_grid(far_outlier(1e6), 9.0)
    todo = np.empty(len(pts), dtype=np.bool_)
    out = np.empty((len(pts), 5), dtype=np.int32)  # the rows' dtype below 2**31 points
    # Every argument as the wrappers pass it (nbands too): the signature warm_up() compiled, none of its own.
    kneighbors.knn_grid(grid.sp, grid.order, grid.ukeys, grid.cstart, grid.dims, grid.h, 5, out,
                        np.empty((1, 1)), False, todo, np.empty(0, dtype=np.int64), 1, kneighbors.knn_bands(5))
    assert np.flatnonzero(todo).tolist() == [152]
    # one dense cluster: no grid for the kNN (it would hold 2600 points in a cell)
    rng = np.random.default_rng(9)
    dense = np.vstack([rng.random((400, 3)), 0.5 + 1e-4 * rng.random((2600, 3))])
    assert kgrid._grid_for_knn(dense, 9.0) is None


@pytest.mark.parametrize("params", [None, {"preset": "paper"}])
def test_clouds_of_duplicates_are_refused_as_before(backend, params):
    # The default run no longer computes the mean spacing (the density spacing
    # replaces it); its zero test comes from the kNN rows instead, same error.
    pts = np.random.default_rng(10).random((40, 3))
    for cloud in (np.vstack([pts, pts]), np.zeros((30, 3))):
        with pytest.raises(featdet.CloudFormatError, match="all points coincide with a neighbour"):
            featdet.detect(cloud, params)
    one_apart = np.vstack([pts, pts, pts[:1] + 1e-3])  # one point without a duplicate
    assert featdet.detect(one_apart, params).labels.shape == (81,)


@pytest.mark.parametrize("scale", [5e-324, 1e-310, 1e-300])
def test_subnormal_extents(backend, scale):
    # The kNN grid's cell-size estimate divided by ext / 2**21 (0 for subnormal
    # extents: ZeroDivisionError); every distance underflows to 0 here.
    pts = np.zeros((60, 3))
    pts[:, 0] = np.arange(60) * scale
    pts[:, 1] = (np.arange(60) % 7) * scale
    assert neighbors.mean_spacing(pts) == 0.0
    idx = neighbors.knn(pts, 5)
    assert idx.shape == (60, 5) and idx.min() >= 0 and idx.max() < 60
    assert np.array_equal(np.sort(neighbors.spatial_order(pts)), np.arange(60))
    with pytest.raises(featdet.CloudFormatError, match="mean spacing is 0"):
        featdet.detect(pts, None)


@pytest.mark.parametrize(
    "z, params",
    [(z, p) for z in (1e6, 1e9, 1e30, -1e100) for p in ({"denoise": 0}, {"preset": "paper"})] + [(1e6, None)],
)
def test_detect_with_a_far_outlier_is_the_same_on_both_backends(monkeypatch, z, params):
    # Not the default run beyond ~1e7: the outlier's plane residual (the PCA of a
    # neighbourhood 1e9 long and 0.1 wide, condition ~1e20) is round-off in both
    # backends, and whether it falls above or below the median moves the noise
    # estimate, hence the denoising, of the whole cloud.
    # Nor the paper preset beyond ~1e7: its mean spacing (3.3e6 at z = 1e9) puts the whole
    # cube and the outlier in every ball, so the balls' sums carry the outlier's round-off,
    # which differs between the backends on some CPUs (two of 300 points swapped on an
    # AVX-512 AMD EPYC, whichever instruction set Numba compiles for; none on the Xeon of
    # earlier runs) and decides between near-tied points. There the rounds take as many
    # points on both backends and agree on all but a few.
    if not _backend.HAVE_NUMBA:
        pytest.skip("numba is not installed")
    a, b = both(monkeypatch, featdet.detect, far_outlier(z), params)
    assert a.params.spacing == pytest.approx(b.params.spacing, rel=1e-12)
    if params == {"preset": "paper"} and abs(z) > 1e7:
        assert a.feature.sum() == b.feature.sum() and np.array_equal(a.boundary, b.boundary)
        assert np.count_nonzero(a.labels != b.labels) <= 0.02 * a.labels.size
    else:
        assert np.array_equal(a.labels, b.labels)


# ----------------------------------------------------------------------------- normals


def test_pca_normals_are_the_reference_up_to_sign(monkeypatch):
    if not _backend.HAVE_NUMBA:
        pytest.skip("numba is not installed")
    pts, _ = crease(3000, 5, noise=0.002)
    nb = neighbors.knn(pts, 12)
    a, b = both(monkeypatch, normals.covariance_normals, pts, nb)
    assert np.allclose(np.linalg.norm(b, axis=1), 1.0)
    assert np.abs(np.einsum("ij,ij->i", a, b)).min() > 1 - 1e-9


@pytest.mark.parametrize("seed", range(3))
def test_orientation_equals_the_reference(monkeypatch, seed):
    if not _backend.HAVE_NUMBA:
        pytest.skip("numba is not installed")
    rng = np.random.default_rng(seed)
    a = rng.standard_normal((700, 3))
    a /= np.linalg.norm(a, axis=1)[:, None]
    b = a[:300] * 0.4 + np.array([4.0, 0, 0])  # a second component
    pts = np.vstack([a, b, crease(600, seed)[0] + np.array([0, 6.0, 0])])  # and a third
    nb = neighbors.knn(pts, 10)
    raw = normals.covariance_normals(pts, nb) * rng.choice([-1.0, 1.0], size=(len(pts), 1))
    ref = normals.orient_mst_reference(pts, raw, nb)
    fast_np, fast_nb = both(monkeypatch, normals.orient_mst, pts, raw, nb)
    assert np.array_equal(fast_np, ref)
    assert np.array_equal(fast_nb, ref)


@pytest.mark.parametrize("seed", range(3))
def test_orientation_with_tied_costs_and_many_components(monkeypatch, seed):
    """Signs from the union-find's parities: exact cost ties (a lattice with one normal up
    to sign: every edge costs the same), many small components (far clusters of 3-5
    points and single points) and deep trees, against the BFS of the reference."""
    if not _backend.HAVE_NUMBA:
        pytest.skip("numba is not installed")
    rng = np.random.default_rng(seed)
    g = np.stack(np.meshgrid(np.arange(30.0), np.arange(20.0), indexing="ij"), axis=-1).reshape(-1, 2)
    lattice = np.column_stack([g, 0.01 * g[:, 0]])
    clusters = [rng.random((int(rng.integers(1, 6)), 3)) * 0.3 + np.array([100.0 + 10 * c, 0, 0])
                for c in range(40)]
    pts = np.vstack([lattice] + clusters)
    nb = neighbors.knn(pts, 7)
    raw = np.tile([0.0, 0.0, 1.0], (len(pts), 1))
    raw[len(lattice):] = rng.standard_normal((len(pts) - len(lattice), 3))
    raw /= np.linalg.norm(raw, axis=1)[:, None]
    raw *= rng.choice([-1.0, 1.0], size=(len(pts), 1))
    ref = normals.orient_mst_reference(pts, raw, nb)
    fast_np, fast_nb = both(monkeypatch, normals.orient_mst, pts, raw, nb)
    assert np.array_equal(fast_np, ref)
    assert np.array_equal(fast_nb, ref)


# ----------------------------------------------------------------------------- saliency


def brute_rows(ip, ind):
    return [ind[ip[i] : ip[i + 1]] for i in range(ip.size - 1)]


def test_weight_terms_are_brute_force(backend):
    pts, nrm = crease(800, 6)
    ip, ind = neighbors.radius_neighbors(pts, 0.1)
    rho, pi = saliency.weight_terms(pts, nrm, ip, ind)
    for i, row in enumerate(brute_rows(ip, ind)[:200]):
        theta = np.arccos(np.clip(nrm[row] @ nrm[i], -1, 1))
        c = pts[row] - pts[row].mean(0)
        _, vecs = np.linalg.eigh(c.T @ c / len(row))
        dist = np.abs(c @ vecs[:, 0])
        # arccos near 1 turns round-off of n_i.n_i into ~1e-8 rad: compare loosely
        assert rho[i] == pytest.approx(theta.std(), abs=1e-7)
        assert pi[i] == pytest.approx(dist.std(), rel=1e-7, abs=1e-13)


def test_centroids_with_a_mask_are_brute_force(backend):
    pts, nrm = crease(600, 7)
    ip, ind = neighbors.radius_neighbors(pts, 0.12)
    mask = np.random.default_rng(0).random(ind.size) < 0.6
    off, cnt = saliency.centroid_offsets(pts, ip, ind, mask)
    proj = saliency.centroid_projection(pts, nrm, ip, ind, mask)
    full = saliency.centroid_projection(pts, nrm, ip, ind)
    for i, row in enumerate(brute_rows(ip, ind)):
        m = mask[ip[i] : ip[i + 1]]
        want = (pts[row[m]] - pts[i]).mean(0) if m.any() else np.zeros(3)
        assert cnt[i] == m.sum()
        assert np.allclose(off[i], want, atol=1e-15)
        assert proj[i] == pytest.approx(abs(want @ nrm[i]), abs=1e-15)
        assert full[i] == pytest.approx(abs((pts[row] - pts[i]).mean(0) @ nrm[i]), abs=1e-15)


# ----------------------------------------------------------------------------- splitting


@pytest.fixture(params=["brute", "sweep"])
def split_path(request, monkeypatch):
    """The Numba splitting evaluates short rows by brute force, long ones by the sweep."""
    if _backend.HAVE_NUMBA:
        from featdet.kernels import splitting as ksplitting

        monkeypatch.setattr(ksplitting, "SPLIT_BRUTE_MAX", 10**6 if request.param == "brute" else 0)
    return request.param


#: The reference halves (Ω¹, Ω²) of each seed's balls (as listed: each backend lists them in its order):
#: the brute and sweep paths read the same ones (split_reference, ~1 CPU-s a round, knows no path).
_REFERENCE_HALVES: dict[tuple[int, bytes, bytes], list[np.ndarray]] = {}


@pytest.mark.parametrize("seed", range(3))
def test_sweep_selects_the_reference_half_on_both_backends(backend, split_path, seed):
    if backend == "numpy" and split_path == "sweep":
        pytest.skip("one NumPy path")
    pts, nrm = crease(1500, seed)
    ip, ind = neighbors.radius_neighbors(pts, 0.08, sort=backend == "numpy")
    rows = np.arange(0, len(pts), 2)
    mask = np.ones(ind.size, dtype=bool)
    halves = _REFERENCE_HALVES.setdefault((seed, ip.tobytes(), ind.tobytes()), [])
    for r in range(2):  # Ω¹ then Ω²
        fast = splitting.split_sweep(pts, nrm, ip, ind, mask, rows)
        if len(halves) == r:
            halves.append(splitting.split_reference(pts, nrm, ip, ind, mask, rows))
        ref = halves[r]
        d_fast = saliency.centroid_projection(pts, nrm, ip, ind, fast)
        d_ref = saliency.centroid_projection(pts, nrm, ip, ind, ref)
        # Halves may differ only where two of them tie: δ must agree all the same.
        assert np.allclose(d_fast[rows], d_ref[rows], rtol=1e-9, atol=1e-15)
        differ = np.unique(neighbors.row_ids(ip)[fast != ref])
        assert differ.size <= max(1, rows.size // 200)
        assert not (fast & ~mask).any()
        mask = ref


def test_sweep_keeps_rows_without_a_plane(backend, split_path):
    pts = np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0.0]])
    nrm = np.tile([0, 0, 1.0], (3, 1))
    ip = np.array([0, 3, 4, 5])
    ind = np.array([0, 1, 2, 1, 2], dtype=np.int32)
    mask = np.ones(5, dtype=bool)
    assert splitting.split_sweep(pts, nrm, ip, ind, mask, np.array([0])).all()


# ----------------------------------------------------------------------------- wide scale


def brute_wide_projection(pts, nrm, r):
    d = brute_dist(pts)
    return np.array([abs((pts[d[i] < r].mean(axis=0) - pts[i]) @ nrm[i]) for i in range(len(pts))])


@pytest.mark.parametrize("chunked", [False, True])
def test_wide_projection_is_brute_force(backend, chunked, monkeypatch):
    # scale_noise's wide balls: one fused grid scan with Numba; CSR at once or by
    # chunks of queries with NumPy.
    pts, nrm = crease(900, seed=3)
    pts[10] = pts[11]  # a duplicate counts twice in its ball
    if chunked:
        monkeypatch.setattr(saliency, "WIDE_SINGLE_ENTRIES", 0)
        monkeypatch.setattr(saliency, "WIDE_CHUNK_ENTRIES", 5000)
    for r in (0.03, 0.12, 0.4):
        np.testing.assert_allclose(saliency.centroid_projection_wide(pts, nrm, r),
                                   brute_wide_projection(pts, nrm, r), rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize("z", [1e6, 1e9, 1e100])
def test_far_outlier_wide_projection_is_brute_force(backend, z):
    pts = far_outlier(z)
    rng = np.random.default_rng(0)
    nrm = rng.standard_normal(pts.shape)
    nrm /= np.linalg.norm(nrm, axis=1)[:, None]
    got = saliency.centroid_projection_wide(pts, nrm, 0.3)
    np.testing.assert_allclose(got, brute_wide_projection(pts, nrm, 0.3), rtol=1e-9, atol=1e-9)


# ----------------------------------------------------------------------------- boundary


def test_voting_tensors_and_scores_are_brute_force(backend):
    rng = np.random.default_rng(1)
    pts = np.vstack([rng.random((250, 3)), np.c_[rng.random((250, 2)), np.zeros(250)]])
    rb = 0.3
    got = boundary.voting_tensors(pts, rb)
    score, mask = boundary.detect_boundary(pts, rb, 0.4)
    for i in range(0, len(pts), 7):
        assert np.allclose(got[i], brute.voting_tensor(pts, i, rb), rtol=1e-10, atol=1e-14)
    assert np.allclose(score, boundary.boundary_scores(got), atol=1e-12)
    assert np.array_equal(mask, score > 0.4)


@pytest.mark.parametrize("t", [(3.0, 1.0, 0.0), (1.0, 1.0, 0.0), (4.0, 2.0, 0.5), (1.0, 0.0, 0.0),
                               (1.0, 0.4, 0.3), (2.0, 2.0, 2.0), (1.0, 1e-6, 1e-6), (5.0, 5.0 - 1e-9, 1.0)])
def test_boundary_score_formula_on_hard_spectra(backend, t):
    q, _ = np.linalg.qr(np.random.default_rng(0).standard_normal((3, 3)))
    tensor = q @ np.diag(t) @ q.T
    t1, t2, t3 = t
    want = 0.0 if not (t2 > 1e-12 * t1) else (t1 - t2) / (t1 + t2 + t3) * (t2 - 2 * t3) / t2
    assert boundary.boundary_scores(tensor[None])[0] == pytest.approx(want, abs=1e-9)


# ----------------------------------------------------------------------------- levers


def test_local_planes_and_residuals_equal_the_reference(monkeypatch):
    if not _backend.HAVE_NUMBA:
        pytest.skip("numba is not installed")
    pts, _ = crease(2000, 8, noise=0.003)
    nb = neighbors.knn(pts, 17)
    (c0, n0), (c1, n1) = both(monkeypatch, denoise.local_planes, pts, nb)
    assert np.allclose(c0, c1, atol=1e-14)
    assert np.abs(np.einsum("ij,ij->i", n0, n1)).min() > 1 - 1e-9
    r0, r1 = both(monkeypatch, adaptive.plane_residuals, pts, nb, 8)
    assert np.allclose(r0, r1, rtol=1e-8, atol=1e-9)


def test_residuals_of_a_sample_of_rows_are_those_of_the_full_rows(backend):
    # noise_model='wide' measures 33-NN residuals of a sample of a large cloud.
    pts, _ = crease(3000, 9, noise=0.003)
    pts += 1e4  # summed relative to each row's own point: precise away from the origin
    nb = neighbors.knn(pts, 33)
    rows = np.linspace(0, 2999, 400).round().astype(np.int64)
    for k in (16, 32):
        np.testing.assert_allclose(adaptive._rows_plane_residuals(pts, nb[rows], k),
                                   adaptive.plane_residuals(pts, nb, k)[rows], rtol=1e-7, atol=1e-12)


def test_knn_of_some_rows_is_brute_force(backend):
    pts, _ = crease(1500, 10)
    rows = np.array([0, 7, 700, 1499])
    got = neighbors.knn(pts, 9, rows=rows)
    d = brute_dist(pts)[rows]
    assert got.shape == (4, 9) and (got[:, 0] == rows).all()
    np.testing.assert_allclose(np.take_along_axis(d, got, 1), np.sort(d, axis=1)[:, :9], rtol=1e-12)


# ----------------------------------------------------------------------------- whole runs


@pytest.mark.parametrize("params", [None, {"preset": "paper"}, {"preset": "paper", "radius": 3.0}])
def test_detect_is_the_same_on_both_backends(monkeypatch, params):
    if not _backend.HAVE_NUMBA:
        pytest.skip("numba is not installed")
    cloud = synthetic.cube(6000, seed=3, noise=0.002)
    a, b = both(monkeypatch, featdet.detect, cloud.points, params)
    assert a.params.spacing == pytest.approx(b.params.spacing, rel=1e-12)
    assert np.abs(np.einsum("ij,ij->i", a.normals, b.normals)).min() > 1 - 1e-6
    assert (a.feature != b.feature).mean() <= 0.002  # ties (equal δ) may be ranked apart
    assert (a.boundary != b.boundary).mean() <= 0.001
    assert np.allclose(a.boundary_score, b.boundary_score, atol=1e-5)

"""The tangential (in-plane) noise bound read from the sampling's regularity (featdet/levers/faces.py)."""

import numpy as np
from scipy.spatial import cKDTree

from featdet.levers.faces import _frame
from featdet.levers.tangential import SHORT_PAIR, closest_feet, disk_probability, short_pair_ratio, tangential_noise


def _lattice_plane(n=60, jitter=0.05, seed=0):
    """A hexagonal lattice of side 1 in the z = 0 plane, each site jittered by ``jitter`` an axis
    (a regular sample, like a Poisson-disk one), shape (n², 3)."""
    rng = np.random.default_rng(seed)
    i, j = np.meshgrid(np.arange(n), np.arange(n))
    uv = np.c_[(i + 0.5 * (j % 2)).ravel(), (j * np.sqrt(3) / 2).ravel()].astype(float)
    uv += rng.normal(scale=jitter, size=uv.shape)
    return np.c_[uv, np.zeros(len(uv))]


def _bound(points, coef=np.zeros(6)):
    """tangential_noise of ``points`` as one face: the z = 0 plane's frame with quadric ``coef``."""
    rows = cKDTree(points).query(points, 17)[1]
    face = np.zeros(len(points), dtype=np.int64)
    return tangential_noise(points, face, np.zeros((1, 3)), _frame(np.array([0, 0, 1.0]))[None],
                            np.asarray(coef, dtype=float)[None], rows)


def test_disk_probability_is_the_noncentral_chi2_cdf():
    # The slow reference: SciPy's noncentral χ² of two degrees of freedom, over the sites a lattice
    # has (r ≥ 2 × radius) and, nearer, for Gaussians no narrower than a tenth of the disk.
    from scipy.stats import ncx2

    far, var = np.geomspace(4 * SHORT_PAIR**2, 330.0, 40), np.geomspace(2e-4, 18.0, 50)[:, None]
    ref = ncx2.cdf(SHORT_PAIR**2 / var, 2, far / var)
    np.testing.assert_allclose(disk_probability(far, var, SHORT_PAIR), ref, rtol=1e-9, atol=1e-15)
    near, var = np.linspace(0.0, 1.0, 21), np.geomspace((0.1 * SHORT_PAIR) ** 2, 18.0, 30)[:, None]
    ref = ncx2.cdf(SHORT_PAIR**2 / var, 2, near / var)
    np.testing.assert_allclose(disk_probability(near, var, SHORT_PAIR), ref, rtol=1e-6, atol=1e-9)


def test_short_pair_ratio_rises_from_zero_to_one():
    sigma = np.geomspace(0.01, 3.0, 60)
    r = short_pair_ratio(sigma)
    assert np.all(np.diff(r) >= 0)
    assert r[0] < 1e-12 and 0.97 < r[-1] < 1.0
    # Lattice pairs are ≥ 1.07 ρ^-1/2 apart: below ~0.1 ρ^-1/2 of noise none comes within 0.54.
    assert short_pair_ratio(0.1) < 1e-3


def test_normal_only_noise_reads_no_tangential_noise_and_isotropic_noise_reads_its_sigma():
    clean = _lattice_plane()
    rng = np.random.default_rng(1)
    n = len(clean)
    normal_only = clean + np.c_[np.zeros((n, 2)), rng.normal(scale=0.4, size=n)]
    for pts in (clean, normal_only):
        bound, ratio, used = _bound(pts)
        assert bound < 0.05 and ratio < 0.01 and used > 0.8 * n
    for sigma in (0.2, 0.4):  # the lattice's own 0.05 jitter adds a little
        bound, ratio, _ = _bound(clean + rng.normal(scale=sigma, size=clean.shape))
        assert sigma <= bound <= 1.25 * sigma and 0.05 < ratio < 0.9


def test_a_uniformly_random_sample_bounds_nothing():
    # Noise moves a Poisson sample into a Poisson sample: its in-plane noise cannot be read.
    rng = np.random.default_rng(2)
    pts = np.c_[rng.uniform(0, 60, size=(3600, 2)) * [1, np.sqrt(3) / 2], np.zeros(3600)]
    bound, ratio, _ = _bound(pts)
    assert bound > 1.0 and ratio > 0.9


def test_normal_noise_on_a_curved_face_reads_no_tangential_noise():
    # A bent sheet z = c u² (slopes up to 45°), sampled as a lattice in arc length (regular on the
    # surface), noise along the surface's normal: the nearest points on the face undo it, where
    # feet along the plane's normal would leave 0.4 sin(slope) in the plane.
    c = 0.02
    sheet = _lattice_plane(n=50)
    u = np.linspace(-30, 30, 20001)
    arc = np.concatenate([[0], np.cumsum(np.hypot(np.diff(u), np.diff(c * u * u)))])
    arc -= np.interp(0.0, u, arc)
    uu = np.interp(sheet[:, 0] - 25.0, arc, u)
    clean = np.c_[uu, sheet[:, 1], c * uu * uu]
    nrm = np.c_[-2 * c * uu, np.zeros(len(uu)), np.ones(len(uu))]
    nrm /= np.linalg.norm(nrm, axis=1)[:, None]
    noisy = clean + np.random.default_rng(3).normal(scale=0.4, size=len(clean))[:, None] * nrm
    coef = np.array([0, 0, c, 0, 0, 0])  # the frame of +z has u = +y, v = −x
    assert _bound(clean, coef)[0] < 0.05
    assert _bound(noisy, coef)[0] < 0.1
    # Isotropic noise on the same sheet still reads its σ.
    iso = clean + np.random.default_rng(5).normal(scale=0.3, size=clean.shape)
    assert 0.3 <= _bound(iso, coef)[0] <= 0.4


def test_closest_feet_are_the_nearest_points_of_the_face():
    # x − foot is along the surface normal at the foot, and no sampled surface point is nearer.
    rng = np.random.default_rng(4)
    coef = np.array([0.05, 0.02, -0.03, 0.1, 0.0, 0.2])
    frame = np.linalg.qr(rng.normal(size=(3, 3)))[0].T
    cen = rng.normal(size=3)
    m = 200
    uv = rng.uniform(-3, 3, size=(m, 2))
    h = np.c_[uv, uv[:, 0] ** 2 * coef[0] + uv[:, 0] * uv[:, 1] * coef[1] + uv[:, 1] ** 2 * coef[2]
              + uv @ coef[3:5] + coef[5] + rng.normal(scale=0.5, size=m)]
    x = cen + h @ frame
    foot = closest_feet(x, np.tile(cen, (m, 1)), np.tile(frame, (m, 1, 1)), np.tile(coef, (m, 1)), iterations=8)
    g = np.linspace(-6, 6, 601)
    gu, gv = np.meshgrid(g, g)
    gq = coef[0] * gu**2 + coef[1] * gu * gv + coef[2] * gv**2 + coef[3] * gu + coef[4] * gv + coef[5]
    surf = cen + np.c_[gu.ravel(), gv.ravel(), gq.ravel()] @ frame
    nearest = cKDTree(surf).query(x)[0]  # over a 0.02 grid: ≤ 0.015 too far
    dist = np.linalg.norm(x - foot, axis=1)
    assert np.all(dist <= nearest + 1e-9) and np.all(nearest - dist < 0.015)


def test_too_short_rows_bound_nothing():
    pts = _lattice_plane(n=10)
    rows = cKDTree(pts).query(pts, 2)[1]
    bound, ratio, used = tangential_noise(pts, np.zeros(len(pts), dtype=np.int64), np.zeros((1, 3)),
                                          _frame(np.array([0, 0, 1.0]))[None], np.zeros((1, 6)), rows)
    assert np.isinf(bound) and np.isnan(ratio) and used == 0


def test_the_parts_counts_reduce_to_the_whole_clouds_bound():
    # A tiled run sums each core's short pairs and gathers its scales (tangential_counts with
    # ``count``) and its face heights: the reduction is the whole cloud's figure, exactly.
    from featdet.levers.faces import face_heights, face_noise, noise_of_heights
    from featdet.levers.tangential import tangential_bound, tangential_counts

    rng = np.random.default_rng(4)
    pts = _lattice_plane(n=50, seed=4) + rng.normal(scale=0.2, size=(2500, 3))  # isotropic noise
    rows = cKDTree(pts).query(pts, 17)[1]
    face = np.where(pts[:, 0] < 25.0, 0, 1)  # two faces (one plane): rows across x = 25 are no interior
    fits = (np.zeros((2, 3)), np.repeat(_frame(np.array([0, 0, 1.0]))[None], 2, axis=0), np.zeros((2, 6)))
    whole = tangential_noise(pts, face, *fits, rows)
    assert 0 < whole[0] < np.inf and whole[2] > 1000
    part = np.digitize(pts[:, 1], [12.0, 30.0])  # three parts, cut across both faces
    masks = [part == i for i in range(3)]
    counts = [tangential_counts(pts, face, *fits, rows, count=m) for m in masks]
    assert all(c.rows > 0 for c in counts) and sum(c.points for c in counts) == whole[2]
    assert tangential_bound(counts) == whole
    heights = np.concatenate([face_heights(pts, face, *fits, count=m) for m in masks])
    assert noise_of_heights(heights) == face_noise(pts, face, *fits)
    assert face_noise(pts, np.full(len(pts), -1), *fits) == 0.0

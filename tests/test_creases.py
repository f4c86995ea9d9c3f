"""Creases located by two planes (featdet.levers.creases, crease_band): where the rule must act and
where it must not."""

from __future__ import annotations

import numpy as np
import pytest

import featdet
from featdet import synthetic
from featdet.levers.creases import (CREASE_K, ambiguous_rows, crease_bands, low_rows, two_plane_fit,
                             two_plane_fit_reference)
from featdet.neighbors import knn


def _fit(points, rows=None):
    """The detection without the rule (its normals, spacing), some rows and their kNN."""
    points = getattr(points, "points", points)
    det = featdet.detect(points, {"crease_band": 0.0})
    rows = np.arange(0, len(points), 7) if rows is None else rows
    return det, det.params.spacing, rows, knn(points, CREASE_K, rows=rows)


@pytest.mark.parametrize("make", [lambda: synthetic.two_planes(6000, seed=1, dihedral_deg=120.0),
                                  lambda: synthetic.cube(6000, seed=2),
                                  lambda: synthetic.cylinder(6000, seed=3)])
def test_vectorised_fit_equals_the_reference(monkeypatch, make):
    monkeypatch.setattr(featdet._backend, "BACKEND", "numpy")  # the NumPy code (the kernel: below)
    cloud = make()
    # A tiny jitter: on exact synthetic faces many neighbours are equally near both planes
    # (round-off then decides their side, differently in the two codes).
    pts = cloud.points + np.random.default_rng(0).normal(0.0, 1e-6, cloud.points.shape)
    det, h, rows, idx = _fit(pts)
    fast = two_plane_fit(pts, det.normals, rows, idx, h)
    ref = two_plane_fit_reference(pts, det.normals, rows, idx, h)
    np.testing.assert_array_equal(fast[0], ref[0])
    # Angle and distance are what the rule reads where a crease is found (elsewhere a
    # flat patch's faces are degenerate and their planes arbitrary).
    # (A face whose two smallest spreads are nearly equal, as a curved strip, leaves its
    # plane's normal to round-off: allow a few such rows.)
    ok = ref[0]
    assert ok.sum() > 20
    same = (np.abs(fast[1] - ref[1]) < 1e-6) & np.isclose(fast[2], ref[2], rtol=1e-6, atol=1e-9)
    assert same[ok].mean() > 0.98


def test_a_crease_is_found_with_its_angle_and_distance():
    # Two faces meeting along the y axis at a dihedral of 120 degrees: normals 60 degrees apart.
    cloud = synthetic.two_planes(20000, seed=4, dihedral_deg=120.0)
    p = cloud.points
    det, h, _, _ = _fit(cloud)
    line = np.hypot(p[:, 0], p[:, 2])  # distance to the y axis
    inner = (p[:, 1] > 0.15) & (p[:, 1] < 0.85) & (line < 2.0 * h)
    rows = np.flatnonzero(inner)
    crease, angle, distance = two_plane_fit(p, det.normals, rows, knn(p, CREASE_K, rows=rows), h)
    assert crease.mean() > 0.9
    assert np.abs(angle[crease] - 60.0).max() < 3.0
    assert np.abs(distance[crease] - line[rows][crease]).max() < 0.1 * h


def test_no_crease_on_a_curved_surface_or_a_shallow_one():
    # A cylinder's side (no crease: the faces are not flat) and a 20 degree crease (below
    # the 30 degree rule) are left to the cut.
    cyl = synthetic.cylinder(20000, seed=5, radius=0.5, height=1.0)
    p = cyl.points
    det, h, _, _ = _fit(cyl)
    side = np.flatnonzero((np.abs(p[:, 2]) < 0.2) & (np.hypot(p[:, 0], p[:, 1]) > 0.49))
    assert two_plane_fit(p, det.normals, side, knn(p, CREASE_K, rows=side), h)[0].mean() < 0.02
    shallow = synthetic.two_planes(20000, seed=6, dihedral_deg=160.0)
    q = shallow.points
    det, h, _, _ = _fit(shallow)
    near = np.flatnonzero((q[:, 1] > 0.15) & (q[:, 1] < 0.85) & (np.hypot(q[:, 0], q[:, 2]) < 2.0 * h))
    assert not two_plane_fit(q, det.normals, near, knn(q, CREASE_K, rows=near), h)[0].any()


def test_the_band_is_measured_from_the_line():
    # A 90-degree crease: its δ stays above the cut far from the line; with the rule, the
    # points near the cut are features iff within crease_band spacings of the line.
    cloud = synthetic.two_planes(20000, seed=7, dihedral_deg=90.0)
    p = cloud.points
    off = featdet.detect(p, {"crease_band": 0.0})
    # The two-plane rule alone: crease_faces also adds band points below the window
    # (tests/test_face_creases.py).
    on = featdet.detect(p, {"crease_faces": False})
    h, cut = on.params.spacing, on.params.saliency_threshold_abs
    line = np.hypot(p[:, 0], p[:, 2])
    inner = (p[:, 1] > 0.1) & (p[:, 1] < 0.9) & (line < 0.9)
    rows = ambiguous_rows(off.saliency, cut, on.params.min_saliency_abs)
    assert rows.size > 50
    changed = on.feature != off.feature
    assert changed.any()
    # Every change is a point near the cut, and it now agrees with the band of 0.6 h.
    assert np.isin(np.flatnonzero(changed), rows).all()
    ch = np.flatnonzero(changed & inner)
    # (within 0.1 h of round-off of the fitted line: randomly sampled faces)
    assert (line[ch][on.feature[ch]] <= 0.7 * h).all() and (line[ch][~on.feature[ch]] >= 0.5 * h).all()
    band = inner & (line <= 0.6 * h)
    assert on.feature[band].mean() >= off.feature[band].mean()
    far = inner & (line > 1.2 * h)
    assert on.feature[far].mean() <= off.feature[far].mean()


def test_the_rule_is_inert_on_noisy_clouds_and_in_the_paper_preset():
    noisy = synthetic.cube(8000, seed=8, noise=0.01)
    # The clipped cloud's face-pair lines (declined_lines) read crease_band as their band's width: off here.
    on = featdet.detect(noisy.points, {"declined_lines": False})
    assert on.params.noise_abs > 0 and on.diagnostics["denoising"] == "clip"
    np.testing.assert_array_equal(on.feature, featdet.detect(noisy.points, {"crease_band": 0.0,
                                                                            "declined_lines": False}).feature)
    assert featdet.parse_params({"preset": "paper"}).crease_band == 0.0
    assert featdet.parse_params({}).crease_band == 0.6


def test_crease_bands_leaves_labels_alone_without_ambiguous_points():
    cloud = synthetic.cube(3000, seed=9)
    det = featdet.detect(cloud.points, {"crease_band": 0.0})
    h = det.params.spacing
    # A cut no δ comes near: nothing to re-decide.
    huge = float(det.saliency.max()) * 10
    out = crease_bands(cloud.points, det.normals, det.saliency, det.feature, cut=huge, band=0.6 * h, spacing=h)
    np.testing.assert_array_equal(out, det.feature)


def test_quadric_residuals_equal_the_reference():
    from featdet.levers.creases import quadric_residuals, quadric_residuals_reference

    cloud = synthetic.cube(4000, seed=10)
    rows = np.arange(0, 4000, 11)
    idx = knn(cloud.points, CREASE_K, rows=rows)
    np.testing.assert_allclose(quadric_residuals(cloud.points, rows, idx),
                               quadric_residuals_reference(cloud.points, rows, idx), rtol=1e-6, atol=1e-12)


def test_a_smooth_patch_fits_one_quadric_and_a_crease_does_not():
    from featdet.levers.creases import quadric_residuals

    # A cylinder of radius 5 spacings (a hole's kind) is smooth: its patches fit one quadric.
    cyl = synthetic.cylinder(30000, seed=11, radius=0.5, height=1.0)
    p = cyl.points
    h = featdet.detect(p, {"crease_band": 0.0, "smooth_residual": 0.0}).params.spacing
    side = np.flatnonzero((np.abs(p[:, 2]) < 0.3) & (np.hypot(p[:, 0], p[:, 1]) > 0.499))[::5]
    assert np.median(quadric_residuals(p, side, knn(p, CREASE_K, rows=side))) < 0.03 * h
    # A crease of 30 degrees (normals 30 apart: dihedral 150) does not, on its line.
    wedge = synthetic.two_planes(20000, seed=12, dihedral_deg=150.0)
    q = wedge.points
    hq = featdet.detect(q, {"crease_band": 0.0, "smooth_residual": 0.0}).params.spacing
    on = np.flatnonzero((q[:, 1] > 0.2) & (q[:, 1] < 0.8) & (np.hypot(q[:, 0], q[:, 2]) < 0.5 * hq))
    assert np.quantile(quadric_residuals(q, on, knn(q, CREASE_K, rows=on)), 0.1) > 0.03 * hq


def bumpy_crease(n: int = 60, seed: int = 0) -> np.ndarray:
    """A height field on an evenly sampled square (spacing ~1): a V crease along x (normals
    62 degrees apart) crossed by a smooth ridge along y (a Gaussian of width 5: radius of
    curvature ~4 spacings on its crest, the kind of a hole or a fillet)."""
    rng = np.random.default_rng(seed)
    gx, gy = np.meshgrid(np.arange(n), np.arange(n))
    g = np.c_[gx.ravel(), gy.ravel()] + 0.5 + rng.uniform(-0.3, 0.3, (n * n, 2))
    x, y = g[:, 0], g[:, 1]
    return np.c_[x, y, 0.6 * np.abs(y - n / 2) + 6.0 * np.exp(-(x - n / 2) ** 2 / (2 * 5.0 ** 2))]


def test_smooth_residual_drops_smooth_curvature_and_keeps_the_crease():
    p = bumpy_crease()
    # With 32 neighbours the two-plane rule reads the smooth ridge as a ~32-degree crease and
    # labels its crest; the quadric test then drops it.
    on = featdet.detect(p, {"crease_neighbours": 32})
    off = featdet.detect(p, {"smooth_residual": 0.0, "crease_neighbours": 32})
    assert on.params.noise_abs == 0.0
    ridge = (np.abs(p[:, 0] - 30) < 6) & (np.abs(p[:, 1] - 30) > 6) & (p[:, 1] > 3) & (p[:, 1] < 57)
    crease = (np.abs(p[:, 1] - 30) < 0.6) & (p[:, 0] > 3) & (p[:, 0] < 57)
    assert off.feature[ridge].mean() > 0.05
    assert on.feature[ridge].mean() < 0.5 * off.feature[ridge].mean()
    assert on.feature[crease].mean() > 0.85
    assert on.feature[crease].mean() >= off.feature[crease].mean() - 0.02
    assert featdet.parse_params({"preset": "paper"}).smooth_residual == 0.0
    # The defaults' 20-neighbour patch does not read the ridge as a crease at all.
    default = featdet.detect(p)
    assert default.feature[ridge].mean() < 0.02 and default.feature[crease].mean() > 0.85


def _first_face_sizes(normals, rows, idx):
    """The smaller of the two faces of each row's two-means on the normals (before any fit)."""
    from featdet.levers.creases import CREASE_ITERATIONS, CREASE_PURITY, _unit

    out = []
    for i, row in zip(rows, idx):
        nn = normals[row]
        a = nn[np.argmin(nn @ normals[i])]
        b = nn[np.argmin(nn @ a)]
        for _ in range(CREASE_ITERATIONS):
            in_a = nn @ a >= nn @ b
            a, b = _unit(nn[in_a].sum(axis=0)), _unit(nn[~in_a].sum(axis=0))
        da, db = nn @ a, nn @ b
        pure = np.cos(CREASE_PURITY)
        out.append(min(((da >= pure) & (da >= db)).sum(), ((db >= pure) & (db > da)).sum()))
    return np.array(out)


@pytest.mark.skipif(not featdet._backend.HAVE_NUMBA, reason="numba is not installed")
@pytest.mark.parametrize("make", [lambda: synthetic.two_planes(6000, seed=1, dihedral_deg=120.0),
                                  lambda: synthetic.cube(6000, seed=2),
                                  lambda: synthetic.cylinder(6000, seed=3)])
def test_compiled_fits_equal_the_numpy_ones(monkeypatch, make):
    """featdet.kernels.creases computes two_plane_fit and quadric_residuals as the NumPy code.

    Where a face holds one or two points its plane is undetermined (two equal eigenvalues
    0): LAPACK and the kernel's Jacobi pick different ones and the refits may end in
    another pair of planes (a cube's corners, a cylinder's rim: 3 % of the rows), so the
    kernel flags those rows and the wrapper takes the reference's values there."""
    from featdet import _backend
    from featdet.kernels import creases as kernel
    from featdet.levers.creases import (CREASE_ITERATIONS, CREASE_MIN_ANGLE, CREASE_MIN_POINTS, CREASE_MIN_WIDTH,
                                        CREASE_FLATNESS, CREASE_OFF_PLANE, CREASE_PURITY, CREASE_REFITS,
                                        quadric_residuals)

    cloud = make()
    pts = cloud.points + np.random.default_rng(0).normal(0.0, 1e-6, cloud.points.shape)
    det, h, rows, idx = _fit(pts)
    out = {}
    for name in ("numpy", "numba"):
        monkeypatch.setattr(_backend, "BACKEND", name)
        out[name] = two_plane_fit(pts, det.normals, rows, idx, h), quadric_residuals(pts, rows, idx)
    (ref, qref), (fast, qfast) = out["numpy"], out["numba"]
    np.testing.assert_array_equal(fast[0], ref[0])
    ok = ref[0]
    assert ok.sum() > 20
    np.testing.assert_allclose(fast[1][ok], ref[1][ok], atol=1e-6)
    np.testing.assert_allclose(fast[2][ok], ref[2][ok], rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(qfast, qref, rtol=1e-6, atol=1e-12)
    # The kernel alone (before the wrapper's redo): the same on every row it is sure of.
    m = rows.size
    crease, angle, distance, unsure = np.zeros(m, bool), np.zeros(m), np.zeros(m), np.zeros(m, bool)
    kernel.two_plane_rows(pts, det.normals, rows.astype(np.int64), idx, h, float(np.cos(CREASE_PURITY)),
                          CREASE_ITERATIONS, CREASE_REFITS, CREASE_MIN_POINTS, CREASE_FLATNESS, CREASE_OFF_PLANE,
                          CREASE_MIN_ANGLE, CREASE_MIN_WIDTH, crease, angle, distance, unsure)
    sure = ~unsure
    assert sure.mean() > 0.6
    np.testing.assert_array_equal(crease[sure], ref[0][sure])
    np.testing.assert_allclose(angle[sure & ok], ref[1][sure & ok], atol=1e-6)
    assert (_first_face_sizes(det.normals, rows, idx)[sure] >= 3).all()


def test_twenty_neighbours_reach_closer_to_corners_and_keep_the_edges():
    # On a cube, the 32 nearest neighbours of an edge point 2-3 spacings from a corner hold
    # the third face; the 20 nearest mostly do not: the rule then decides there too. Along the
    # edges, away from the corners, both find the crease.
    cube = synthetic.cube(60000, seed=2)
    p = cube.points
    det, h, _, _ = _fit(cube, rows=np.zeros(0, np.int64))
    s = np.sort(np.minimum(p - p.min(axis=0), p.max(axis=0) - p), axis=1)
    edge, corner = s[:, 1] < 0.6 * h, s[:, 2]  # within 0.6 h of an edge; along it to a corner

    def share(rows, k):
        return two_plane_fit(p, det.normals, rows, knn(p, k, rows=rows), h)[0].mean()

    near = np.flatnonzero(edge & (corner >= 2 * h) & (corner < 3 * h))
    far = np.flatnonzero(edge & (corner >= 6 * h))
    assert near.size > 15 and far.size > 100
    assert share(near, 20) >= 0.75 and share(near, 32) <= 0.6
    assert share(far, 20) >= 0.9


def test_twenty_neighbours_find_no_crease_on_a_cylinder_or_a_shallow_one():
    cyl = synthetic.cylinder(20000, seed=5, radius=0.5, height=1.0)
    p = cyl.points
    det, h, _, _ = _fit(cyl, rows=np.zeros(0, np.int64))
    side = np.flatnonzero((np.abs(p[:, 2]) < 0.2) & (np.hypot(p[:, 0], p[:, 1]) > 0.49))
    assert two_plane_fit(p, det.normals, side, knn(p, 20, rows=side), h)[0].mean() < 0.02
    shallow = synthetic.two_planes(20000, seed=6, dihedral_deg=160.0)
    q = shallow.points
    det, h, _, _ = _fit(shallow, rows=np.zeros(0, np.int64))
    near = np.flatnonzero((q[:, 1] > 0.15) & (q[:, 1] < 0.85) & (np.hypot(q[:, 0], q[:, 2]) < 2.0 * h))
    assert not two_plane_fit(q, det.normals, near, knn(q, 20, rows=near), h)[0].any()


def test_crease_neighbours_is_the_fit_size_of_the_stage():
    # crease_neighbours=32 is the fifth pass's rule; the default (20) changes only the points
    # the two-plane rule decides (δ near the cut, or below it down to crease_floor × cut), and the paper preset keeps the rule off.
    cube = synthetic.cube(20000, seed=13)
    # (feature_support off: it reads every feature's neighbours, so it may act anywhere)
    alone = {"smooth_residual": 0.0, "feature_support": 0}
    off = featdet.detect(cube.points, {**alone, "crease_band": 0.0})
    k20 = featdet.detect(cube.points, alone)
    k32 = featdet.detect(cube.points, {**alone, "crease_neighbours": 32})
    assert featdet.parse_params({}).crease_neighbours == 20
    assert k20.params.crease_neighbours == 20 and k32.params.crease_neighbours == 32
    cut, floor = k20.params.saliency_threshold_abs, k20.params.min_saliency_abs
    # (the window, and below it the points crease_floor decides by the same fit)
    rows = np.union1d(ambiguous_rows(off.saliency, cut, floor),
                      low_rows(off.saliency, cut, k20.params.crease_floor, floor))
    changed = np.flatnonzero(k20.feature != k32.feature)
    assert changed.size > 0 and np.isin(changed, rows).all()
    paper = featdet.parse_params({"preset": "paper"})
    assert paper.crease_band == 0.0 and paper.crease_neighbours == 32


@pytest.mark.parametrize("turn", [30.0, 60.0, 90.0])
def test_the_v_residual_calibration_holds_on_sampled_creases(turn):
    # CREASE_V_RESIDUAL: a V crease's 32 neighbours leave their best quadric ~0.21 sin(θ/2) h.
    from featdet.levers.creases import CREASE_V_RESIDUAL, quadric_residuals

    cloud = synthetic.two_planes(20000, seed=14, dihedral_deg=180.0 - turn)
    p = cloud.points
    h = featdet.detect(p, {"crease_band": 0.0, "smooth_residual": 0.0}).params.spacing
    line = np.hypot(p[:, 0], p[:, 2])
    on = np.flatnonzero((p[:, 1] > 0.2) & (p[:, 1] < 0.8) & (line < 0.6 * h))
    ratio = np.median(quadric_residuals(p, on, knn(p, CREASE_K, rows=on))) / (
        CREASE_V_RESIDUAL * np.sin(np.radians(turn) / 2) * h)
    assert 0.75 < ratio < 1.33


def _rule_inputs(points, **over):
    """Normals and spacing of the detection without the rules, and a saliency that puts every
    point below the window and above half the cut (δ = 0.6 × cut), so that the two-plane and
    bend tests alone decide what crease_floor adds."""
    det = featdet.detect(points, {"crease_band": 0.0, "smooth_residual": 0.0, **over})
    return det.normals, det.params.spacing, np.full(len(points), 0.6), np.zeros(len(points), dtype=bool)


def test_crease_floor_finds_a_sharp_crease_the_ball_underrates():
    # A 35-degree crease (dihedral 145) whose δ lies below the window: the window leaves it to
    # the cut; crease_floor 0.5 finds it, within crease_band of its line only, and nothing on the
    # flat faces.
    cloud = synthetic.two_planes(20000, seed=13, dihedral_deg=145.0)
    p = cloud.points
    normals, h, delta, base = _rule_inputs(p)
    line = np.hypot(p[:, 0], p[:, 2])
    inner = (p[:, 1] > 0.15) & (p[:, 1] < 0.85) & (np.linalg.norm(p - [0, p[:, 1].mean(), 0], axis=1) < 0.8)
    kw = dict(cut=1.0, band=0.6 * h, spacing=h, smooth=0.03 * h, neighbours=20)
    off = crease_bands(p, normals, delta, base, **kw)
    on = crease_bands(p, normals, delta, base, low=0.5, **kw)
    assert not off.any()
    assert on[inner & (line < 0.4 * h)].mean() > 0.8
    assert not on[inner & (line > 0.8 * h)].any()
    # Below the floor (δ at 0.4 × cut) nothing is decided.
    assert not crease_bands(p, normals, np.full(len(p), 0.4), base, low=0.5, **kw).any()


def test_crease_floor_leaves_a_smooth_bend_read_as_two_planes(monkeypatch):
    # The crest of a smooth ridge (radius of curvature ~4 spacings) that a 32-neighbour patch
    # reads as two planes at ~32 degrees: its quadric residual (0.015 h typical) is far below a
    # crease's of that angle (0.06 h), so the V test keeps most of it out (smooth_residual off:
    # the V test alone decides), while the 62-degree V crease across it is found.
    from featdet.levers import creases

    p = bumpy_crease()
    normals, h, delta, base = _rule_inputs(p, crease_neighbours=32)
    crest = (np.abs(p[:, 0] - 30) < 1.5) & (np.abs(p[:, 1] - 30) > 6) & (p[:, 1] > 3) & (p[:, 1] < 57)
    crease = (np.abs(p[:, 1] - 30) < 0.4) & (np.abs(p[:, 0] - 30) > 8) & (p[:, 0] > 3) & (p[:, 0] < 57)
    kw = dict(cut=1.0, band=0.6 * h, spacing=h, smooth=0.0, neighbours=32, low=0.5)
    on = crease_bands(p, normals, delta, base, **kw)
    monkeypatch.setattr(creases, "CREASE_SHARPNESS", 1e12)  # no V test: every two-plane fit counts
    blind = crease_bands(p, normals, delta, base, **kw)
    assert blind[crest].mean() > 0.6
    assert on[crest].mean() < 0.2
    assert on[crease].mean() > 0.8


def test_like_a_crease_is_a_v_residual_within_a_factor_two():
    from featdet.levers.creases import CREASE_V_RESIDUAL, like_a_crease

    h, angle = 2.0, np.full(4, 60.0)
    v = CREASE_V_RESIDUAL * np.sin(np.radians(30.0)) * h  # a 60-degree V's residual
    got = like_a_crease(np.array([0.2, 0.6, 1.9, 2.5]) * v, angle, h)
    # a smooth bend (a fifth of a V's), a V, a V and a half, a corner (2.5 V's)
    np.testing.assert_array_equal(got, [False, True, True, False])
    # smooth_residual is a floor of its own
    assert not like_a_crease(np.array([0.6 * v]), angle[:1], h, smooth=0.7 * v)[0]


def test_crease_floor_is_on_by_default_and_off_in_the_paper_preset():
    assert featdet.parse_params({}).crease_floor == 0.5
    assert featdet.parse_params({"preset": "paper"}).crease_floor == 0.0
    cube = synthetic.cube(6000, seed=15)
    det = featdet.detect(cube.points)
    assert det.params.crease_floor == 0.5
    # On a cube the edges are far above the cut: the option only adds, and only a few points.
    off = featdet.detect(cube.points, {"crease_floor": 0.0}).feature
    assert not (off & ~det.feature).any()
    assert 0 <= (det.feature & ~off).sum() <= 0.005 * len(off)
    with pytest.raises(featdet.errors.ParameterError):
        featdet.parse_params({"crease_floor": 0.9})

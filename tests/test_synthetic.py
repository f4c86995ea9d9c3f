"""Tests of featdet.synthetic: exact counts, geometry, analytic truth, noise, density."""

from __future__ import annotations

import math

import numpy as np
import pytest

from featdet import synthetic as S
from featdet.cloud import PointCloud

N = 4000

PYRAMID_VERTS = np.array([[-0.5, -0.5, 0], [0.5, -0.5, 0], [0.5, 0.5, 0], [-0.5, 0.5, 0], [0, 0, 1.0]])


def support(name: str, n: np.ndarray) -> np.ndarray:
    """max over the shape of n . x, per normal (N, 3); 0 for the flat/open shapes."""
    if name == "cube":
        return 0.5 * np.abs(n).sum(axis=1)
    if name == "pyramid":
        return (n @ PYRAMID_VERTS.T).max(axis=1)
    if name == "cylinder":
        return 0.5 * np.hypot(n[:, 0], n[:, 1]) + 0.5 * np.abs(n[:, 2])
    return np.zeros(len(n))  # plane, disk, two_planes: every face plane contains the origin


@pytest.fixture(scope="module")
def clouds():
    return {name: fn(N, seed=3) for name, fn in S.SHAPES.items()}


@pytest.mark.parametrize("name", list(S.SHAPES))
def test_count_types_and_unit_normals(name, clouds):
    c = clouds[name]
    assert len(c) == N and c.points.shape == (N, 3) and c.normals.shape == (N, 3)
    assert c.points.dtype == np.float64 and c.normals.dtype == np.float64
    assert c.feature.dtype == bool and c.boundary.dtype == bool
    assert c.feature.shape == c.boundary.shape == (N,)
    np.testing.assert_allclose(np.linalg.norm(c.normals, axis=1), 1.0, atol=1e-12)
    assert c.name in (name, "disk")
    odd = S.SHAPES[name](1237, seed=1, nonuniform=0.5)
    assert len(odd) == 1237


@pytest.mark.parametrize("name", list(S.SHAPES))
def test_points_on_surface_with_true_normals(name, clouds):
    """Each clean point lies on the face plane of its normal (n . p = support(n))."""
    c = clouds[name]
    np.testing.assert_allclose(np.einsum("ij,ij->i", c.normals, c.points),
                               support(name, c.normals), atol=1e-12)


def test_surfaces_extents(clouds):
    cube = clouds["cube"].points
    np.testing.assert_allclose(np.abs(cube).max(axis=1), 0.5, atol=1e-12)
    assert np.abs(cube).max() <= 0.5 + 1e-12
    plane = clouds["plane"].points
    assert np.all(plane[:, 2] == 0) and np.abs(plane[:, :2]).max() <= 0.5
    disk = clouds["disk"].points
    assert np.all(disk[:, 2] == 0) and np.hypot(disk[:, 0], disk[:, 1]).max() <= 0.5
    cyl = clouds["cylinder"].points
    rho = np.hypot(cyl[:, 0], cyl[:, 1])
    on_side = np.isclose(rho, 0.5, atol=1e-12)
    on_cap = np.isclose(np.abs(cyl[:, 2]), 0.5, atol=1e-12)
    assert np.all(on_side | on_cap) and rho.max() <= 0.5 + 1e-12
    tp = clouds["two_planes"].points
    assert np.all((tp[:, 2] == 0) | (tp[:, 0] == 0)) and tp.min() >= 0 and tp.max() <= 1


def test_spacing_is_sqrt_area_over_n(clouds):
    areas = {"plane": 1.0, "disk": math.pi / 4, "cube": 6.0, "two_planes": 2.0,
             "pyramid": 1.0 + 2 * math.sqrt(1.25), "cylinder": math.pi + math.pi / 2}
    for name, area in areas.items():
        assert clouds[name].spacing == pytest.approx(math.sqrt(area / N))


def _binomial_tol(p, n):
    return 4 * math.sqrt(p * (1 - p) / n) + 1e-3


def test_cube_truth_matches_in_face_distance(clouds):
    c = clouds["cube"]
    b = c.spacing
    a = np.abs(c.points)
    face_axis = a.argmax(axis=1)
    a[np.arange(N), face_axis] = 0  # keep the two in-face coordinates
    np.testing.assert_array_equal(c.feature, (0.5 - a.max(axis=1)) < b)
    expected = 1 - (1 - 2 * b) ** 2  # band strip of each face / face area
    assert c.feature.mean() == pytest.approx(expected, abs=_binomial_tol(expected, N))
    assert not c.boundary.any()


def test_pyramid_feature_fraction(clouds):
    c = clouds["pyramid"]
    b = c.spacing
    slant = math.sqrt(1.25)                              # height of a lateral triangle
    tri_area = 0.5 * slant
    inradius = tri_area / (0.5 * (1 + 2 * math.sqrt(slant ** 2 + 0.25)))
    strip = (1 - (1 - 2 * b) ** 2) + 4 * tri_area * (1 - (1 - b / inradius) ** 2)
    expected = strip / (1 + 4 * tri_area)
    assert c.feature.mean() == pytest.approx(expected, abs=_binomial_tol(expected, N))


def test_cylinder_truth(clouds):
    c = clouds["cylinder"]
    b, p = c.spacing, c.points
    rho = np.hypot(p[:, 0], p[:, 1])
    on_cap = np.isclose(np.abs(p[:, 2]), 0.5)
    ref = np.where(on_cap, 0.5 - rho, 0.5 - np.abs(p[:, 2])) < b
    np.testing.assert_array_equal(c.feature, ref)
    strips = 2 * math.pi * 0.5 * 2 * b + 2 * math.pi * (0.25 - (0.5 - b) ** 2)
    expected = strips / (math.pi * 1.5)
    assert c.feature.mean() == pytest.approx(expected, abs=_binomial_tol(expected, N))


def test_two_planes_truth_and_angle():
    c = S.two_planes(N, seed=2)
    assert c.feature.mean() == pytest.approx(c.spacing, abs=_binomial_tol(c.spacing, N))
    np.testing.assert_array_equal(c.feature, np.hypot(c.points[:, 0], c.points[:, 2]) < c.spacing)
    assert not c.boundary.any()
    for dihedral in (135.0, 60.0, 250.0):
        d = S.two_planes(500, dihedral_deg=dihedral)
        cosines = np.unique(np.round(d.normals @ np.array([0, 0, -1.0]), 9))
        np.testing.assert_allclose(sorted(cosines), sorted([1.0, math.cos(math.radians(180 - dihedral))]),
                                   atol=1e-9)
        assert d.feature.any()
    flat = S.two_planes(500, dihedral_deg=170.0)  # normals differ by 10 < 30 degrees
    assert not flat.feature.any()


def test_plane_has_no_truth(clouds):
    c = clouds["plane"]
    assert not c.feature.any() and not c.boundary.any()


def test_disk_boundary_only_at_rim(clouds):
    c = clouds["disk"]
    rho = np.hypot(c.points[:, 0], c.points[:, 1])
    assert not c.feature.any()
    np.testing.assert_array_equal(c.boundary, rho > 0.5 - c.spacing)
    expected = 1 - ((0.5 - c.spacing) / 0.5) ** 2
    assert c.boundary.mean() == pytest.approx(expected, abs=_binomial_tol(expected, N))
    assert S.open_disk is S.disk


def test_band_parameter_widens_truth():
    thin = S.cube(N, seed=1, band=0.01)
    wide = S.cube(N, seed=1, band=0.05)
    np.testing.assert_array_equal(thin.points, wide.points)
    assert np.all(wide.feature[thin.feature]) and wide.feature.sum() > 3 * thin.feature.sum()


def test_noise_std_isotropic_and_truth_on_clean():
    clean = S.cube(20000, seed=5)
    noisy = S.cube(20000, seed=5, noise=0.01)
    sigma = 0.01 * math.sqrt(3)  # level * bbox diagonal of the unit cube
    disp = noisy.points - clean.points
    np.testing.assert_allclose(disp.std(axis=0), sigma, rtol=0.03)
    np.testing.assert_allclose(disp.mean(axis=0), 0, atol=4 * sigma / math.sqrt(20000))
    # Along the normal, too (isotropic).
    assert np.einsum("ij,ij->i", disp, clean.normals).std() == pytest.approx(sigma, rel=0.03)
    np.testing.assert_array_equal(noisy.feature, clean.feature)
    np.testing.assert_array_equal(noisy.normals, clean.normals)


def test_nonuniform_changes_density_keeps_count():
    n = 20000
    u = S.plane(n, seed=1)
    v = S.plane(n, seed=1, nonuniform=0.8)
    assert len(v) == n

    def ratio(c):  # density where sin(2 pi u) = 1 over density where it is -1
        x = c.points[:, 0]
        return np.sum(np.abs(x - -0.25) < 0.05) / np.sum(np.abs(x - 0.25) < 0.05)

    assert ratio(u) == pytest.approx(1.0, abs=0.15)
    assert 0.1 < ratio(v) < 0.35   # analytic: 1 - 0.8 = 0.2 at the extremes, ~0.22 on the strips
    # Truth still follows geometry on a non-uniform cube.
    c = S.cube(3000, seed=2, nonuniform=0.6)
    assert len(c) == 3000 and c.feature.any()
    np.testing.assert_allclose(np.abs(c.points).max(axis=1), 0.5, atol=1e-12)


def test_same_seed_same_cloud():
    for fn in S.SHAPES.values():
        a, b = fn(800, seed=9, noise=0.002, nonuniform=0.3), fn(800, seed=9, noise=0.002, nonuniform=0.3)
        np.testing.assert_array_equal(a.points, b.points)
        np.testing.assert_array_equal(a.feature, b.feature)
    assert not np.array_equal(S.cube(800, seed=1).points, S.cube(800, seed=2).points)


def test_points_are_not_grouped_by_face():
    c = S.cube(1200, seed=0)
    axis = np.abs(c.points).argmax(axis=1)
    face = axis * 2 + (c.points[np.arange(len(c)), axis] > 0)
    assert np.count_nonzero(np.diff(face)) > 600   # ~1000 expected for random order


def test_to_cloud_labels_boundary_wins():
    c = S.SyntheticCloud("x", np.zeros((3, 3)), np.tile([0, 0, 1.0], (3, 1)),
                         np.array([True, True, False]), np.array([False, True, False]), 0.1)
    np.testing.assert_array_equal(c.labels, [1, 2, 0])
    pc = c.to_cloud()
    assert isinstance(pc, PointCloud) and len(pc) == 3
    assert pc.properties["label"].dtype == np.uint8
    np.testing.assert_array_equal(pc.properties["label"], [1, 2, 0])
    np.testing.assert_array_equal(pc.normals, c.normals)


def test_add_noise_helper():
    pts = np.random.default_rng(0).random((20000, 3)) * [2.0, 1.0, 0.0]
    before = pts.copy()
    out = S.add_noise(pts, 0.01, seed=4)
    np.testing.assert_array_equal(pts, before)          # input untouched
    sigma = 0.01 * np.linalg.norm(pts.max(0) - pts.min(0))
    np.testing.assert_allclose((out - pts).std(axis=0), sigma, rtol=0.03)
    np.testing.assert_array_equal(S.add_noise(pts, 0.01, seed=4), out)
    np.testing.assert_array_equal(S.add_noise(pts, 0.0), pts)
    np.testing.assert_allclose((S.add_noise(pts, 0.01, 4, diagonal=1.0) - pts).std(axis=0), 0.01, rtol=0.03)
    with pytest.raises(ValueError, match="noise level"):
        S.add_noise(pts, -0.1)


def test_allocate_is_exact_and_proportional():
    rng = np.random.default_rng(0)
    w = np.array([0.0, 1.0, 2.5, 0.0, 0.3, 7.2])
    for n in (1, 7, 100, 1001):
        idx = S.allocate(w, n, rng)
        counts = np.bincount(idx, minlength=len(w))
        assert counts.sum() == n and counts[0] == counts[3] == 0
        exact = n * w / w.sum()
        assert np.all(counts >= np.floor(exact)) and np.all(counts <= np.ceil(exact))


def test_point_segment_distance_small_case():
    a = np.array([[0, 0, 0.0], [5, 5, 5.0]])
    b = np.array([[1, 0, 0.0], [5, 5, 5.0]])  # second one has zero length
    p = np.array([[0.5, 2, 0], [-3, 0, 4], [2, 0, 0], [5, 5, 6]], float)
    np.testing.assert_allclose(S.point_segment_distance(p, a, b), [2, 5, 1, 1])
    assert np.isinf(S.point_segment_distance(p, a[:0], b[:0])).all()


@pytest.mark.parametrize("kwargs, match", [
    ({"n_points": 0}, "n_points"), ({"n_points": 2.5}, "n_points"), ({"noise": -0.1}, "noise"),
    ({"seed": -1}, "seed"), ({"band": 0.0}, "band"), ({"nonuniform": 1.0}, "nonuniform"),
])
def test_invalid_arguments(kwargs, match):
    args = {"n_points": 100, **kwargs}
    with pytest.raises(ValueError, match=match):
        S.cube(args.pop("n_points"), **args)
    with pytest.raises(ValueError, match="dihedral_deg"):
        S.two_planes(10, dihedral_deg=0)

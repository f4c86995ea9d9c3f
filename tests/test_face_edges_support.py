"""face_edges_support: only the face pairs whose angle the faces' fits support (featdet/levers/facelines.py)."""

import numpy as np
import pytest

import featdet
import noise_support
from featdet import synthetic
from featdet.levers.facelines import (SUPPORT_Z, dihedral_error_reference, dihedral_errors, face_pair_distances,
                                      face_pair_distances_reference, slope_errors)
from featdet.params import PRESETS


def _random_faces(rng, n_faces=5, n=300, k=9):
    frames = np.array([np.linalg.qr(rng.normal(size=(3, 3)))[0].T for _ in range(n_faces)])
    cen, coefs = rng.normal(size=(n_faces, 3)), rng.normal(scale=0.1, size=(n_faces, 6))
    points = rng.normal(size=(n, 3))
    face = rng.integers(-1, n_faces, size=n)
    rows = rng.integers(0, n, size=(n, k))
    rows[:, 0] = np.arange(n)
    return points, face, rows, cen, frames, coefs


@pytest.mark.parametrize("noise", [0.5, 1.0, 2.0])
def test_distances_with_the_test_agree_with_the_reference(noise):
    # Random quadric faces of ~50 points each: the vectorised delta method (analytic gradient of the
    # angle, per-face scaled designs) against one point and pair at a time (central differences over
    # the six linear coefficients, unscaled designs); at these noises part of the pairs fail.
    rng = np.random.default_rng(0)
    points, face, rows, cen, frames, coefs = _random_faces(rng)
    ref = face_pair_distances_reference(points, face, rows, cen, frames, coefs, noise=noise)
    errors = slope_errors(points, face, cen, frames, noise)
    plain = face_pair_distances(points, face, rows, cen, frames, coefs)
    for chunk in (1, 37, 4096):
        fast = face_pair_distances(points, face, rows, cen, frames, coefs, chunk=chunk, errors=errors)
        np.testing.assert_array_equal(np.isinf(fast), np.isinf(ref))
        np.testing.assert_allclose(fast[np.isfinite(ref)], ref[np.isfinite(ref)], rtol=1e-6, atol=1e-9)
    # The test only removes pairs: no distance gets smaller, and some rows lose their line.
    assert np.all(fast >= plain)
    if noise >= 1.0:
        assert np.count_nonzero(np.isfinite(fast)) < np.count_nonzero(np.isfinite(plain))
    assert np.isfinite(fast).any()


def test_the_angle_errors_agree_with_the_reference():
    rng = np.random.default_rng(5)
    points, face, rows, cen, frames, coefs = _random_faces(rng, n=400)
    errors = slope_errors(points, face, cen, frames, 0.3)
    pairs = [(0, 1), (2, 3), (4, 0), (1, 3)]
    xs = np.repeat(points[:len(pairs)], 2, axis=0)
    f = np.array(pairs).ravel()
    first, second = np.arange(0, 2 * len(pairs), 2), np.arange(1, 2 * len(pairs), 2)
    fast = dihedral_errors(xs, f, cen, frames, coefs, errors, first, second)
    ref = [dihedral_error_reference(points[i], a, b, points, face, cen, frames, coefs, 0.3)
           for i, (a, b) in enumerate(pairs)]
    np.testing.assert_allclose(fast, ref, rtol=1e-5)
    # Linear in σ.
    double = slope_errors(points, face, cen, frames, 0.6)
    np.testing.assert_allclose(dihedral_errors(xs, f, cen, frames, coefs, double, first, second), 2 * fast, rtol=1e-12)


def _two_planes(points_a, points_b):
    """Faces z = 0 (id 0) and x = 0 (id 1) through the origin, their members given."""
    frames = np.array([np.eye(3), [[0, 1, 0], [0, 0, 1], [1, 0, 0]]], dtype=float)
    pts = np.vstack([points_a, points_b])
    face = np.r_[np.zeros(len(points_a), dtype=np.int64), np.ones(len(points_b), dtype=np.int64)]
    return pts, face, np.zeros((2, 3)), frames, np.zeros((2, 6))


def test_a_wide_pair_keeps_its_line_and_a_small_far_pair_loses_it():
    # Two planes at 90°: with 400 points each over [0, 1] x [-1, 1] (σ 0.01) the angle's error is
    # ~0.1°, the line counts and the distance is the plain one; with 8 points each in a patch 0.02
    # wide one unit away from the query, the extrapolated normals are undetermined at that σ.
    rng = np.random.default_rng(3)
    q = np.array([[0.05, 0.0, 0.05]])
    wide_a = np.c_[rng.uniform(0, 1, 400), rng.uniform(-1, 1, 400), np.zeros(400)]
    wide_b = np.c_[np.zeros(400), rng.uniform(-1, 1, 400), rng.uniform(0, 1, 400)]
    small_a, small_b = wide_a[:8] * 0.02 + [1, 0, 0], wide_b[:8] * 0.02 + [0, 0, 1]
    for a, b, supported in ((wide_a, wide_b, True), (small_a, small_b, False)):
        pts, face, cen, frames, coefs = _two_planes(a, b)
        pts = np.vstack([q, pts])
        face = np.r_[-1, face]
        rows = np.array([[0, 1, 1 + len(a)]])
        errors = slope_errors(pts, face, cen, frames, 0.01)
        got = face_pair_distances(pts[:1], face, rows, cen, frames, coefs, errors=errors)[0]
        plain = face_pair_distances(pts[:1], face, rows, cen, frames, coefs)[0]
        assert plain == pytest.approx(np.hypot(0.05, 0.05))
        if supported:
            assert got == plain
        else:
            assert np.isinf(got)


def test_a_face_with_fewer_points_than_its_plane_terms_supports_no_line():
    rng = np.random.default_rng(4)
    a = np.c_[rng.uniform(0, 1, 2), rng.uniform(-1, 1, 2), np.zeros(2)]
    b = np.c_[np.zeros(400), rng.uniform(-1, 1, 400), rng.uniform(0, 1, 400)]
    pts, face, cen, frames, coefs = _two_planes(a, b)
    errors = slope_errors(pts, face, cen, frames, 0.01)
    assert np.isinf(errors.inverse[0]).all() and np.isfinite(errors.inverse[1]).all()
    rows = np.array([[0, 2]])
    assert np.isinf(face_pair_distances(pts[:1], face, rows, cen, frames, coefs, errors=errors)[0])
    assert np.isfinite(face_pair_distances(pts[:1], face, rows, cen, frames, coefs)[0])


def test_an_option_off_in_the_defaults_and_the_paper_preset():
    assert PRESETS["default"]["face_edges_support"] == "off"
    assert PRESETS["paper"]["face_edges_support"] == "off"
    assert featdet.parse_params({"face_edges_support": "off"}).face_edges_support == "off"
    with pytest.raises(Exception):
        featdet.parse_params({"face_edges_support": "yes"})
    assert SUPPORT_Z == 2.0


def test_on_a_noisy_cube_it_only_removes_union_points(noisy_cube, shared_runs):
    c, noisy = noisy_cube
    base = shared_runs.detect(noise_support.NOISY_CUBE, noisy)
    new = featdet.detect(noisy, {"face_edges_support": "dihedral"})
    bare = shared_runs.detect(noise_support.NOISY_CUBE, noisy, {"face_edges": "off"})
    assert new.diagnostics["denoising"] == "normal_filter"
    # The saliency's labels stay; the option keeps a subset of the lines' points.
    assert not np.any(bare.feature & ~new.feature)
    assert not np.any(new.feature & ~base.feature)
    # A cube's faces are wide planes meeting at 90°: nearly every line is supported.
    assert np.mean(new.labels == base.labels) >= 0.995


def test_inert_on_a_clean_cloud_and_in_the_paper_preset(noisy_cube, shared_runs):
    c = synthetic.cube(6000, seed=1)
    np.testing.assert_array_equal(featdet.detect(c.points, {"face_edges_support": "dihedral"}).labels,
                                  shared_runs.detect(noise_support.CLEAN_CUBE, c.points).labels)
    _, noisy = noisy_cube
    paper = shared_runs.detect(noise_support.NOISY_CUBE, noisy, {"preset": "paper"})
    np.testing.assert_array_equal(featdet.detect(noisy, {"preset": "paper", "face_edges_support": "dihedral"}).labels,
                                  paper.labels)


def test_tiled_lines_read_each_tiles_faces_and_noise():
    pts = synthetic.two_planes(8_000, seed=3, noise=0.003).points
    untiled = featdet.detect(pts, {"face_edges_support": "dihedral"})
    assert untiled.diagnostics["denoising"] == "normal_filter"
    tiled = featdet.detect(pts, {"face_edges_support": "dihedral", "tile_points": 2_000}, map_tiles=map)
    assert np.mean(tiled.labels == untiled.labels) >= 0.999

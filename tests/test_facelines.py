"""face_edges: distances to the lines where two fitted faces meet (featdet/levers/facelines.py)."""

import numpy as np
import pytest

import featdet
import noise_support
from featdet import synthetic
from featdet.levers.denoise import gated_normal_filter
from featdet.levers.facelines import face_pair_distances, face_pair_distances_reference, surface_tangents
from featdet.levers.faces import face_projected
from featdet.neighbors import knn, mean_spacing
from featdet.params import PRESETS


def _random_faces(rng, n_faces=5):
    frames = np.array([np.linalg.qr(rng.normal(size=(3, 3)))[0].T for _ in range(n_faces)])
    return rng.normal(size=(n_faces, 3)), frames, rng.normal(scale=0.1, size=(n_faces, 6))


def test_face_pair_distances_agree_with_the_reference():
    # Random quadric faces, random face ids and rows: the vectorised pairs (closed-form distance to
    # the tangent planes' line) against one point and one pair at a time (finite-difference
    # normals, the line as a point and a direction), in several chunk sizes.
    rng = np.random.default_rng(0)
    cen, frames, coefs = _random_faces(rng)
    n, k = 400, 9
    points = rng.normal(size=(n, 3))
    face = rng.integers(-1, cen.shape[0], size=n)
    rows = rng.integers(0, n, size=(n, k))
    rows[:, 0] = np.arange(n)
    ref = face_pair_distances_reference(points, face, rows, cen, frames, coefs)
    for chunk in (1, 37, 4096):
        fast = face_pair_distances(points, face, rows, cen, frames, coefs, chunk=chunk)
        np.testing.assert_array_equal(np.isinf(fast), np.isinf(ref))
        np.testing.assert_allclose(fast[np.isfinite(ref)], ref[np.isfinite(ref)], rtol=1e-6, atol=1e-9)
    assert np.isfinite(ref).mean() > 0.5 and np.isinf(ref).any()
    # A wider angle test admits fewer pairs, so no distance gets smaller.
    wide = face_pair_distances(points, face, rows, cen, frames, coefs, min_angle=60.0)
    assert np.all(wide >= fast) and np.count_nonzero(np.isfinite(wide)) < np.count_nonzero(np.isfinite(fast))


def test_face_pair_distance_of_two_exact_planes_is_the_distance_to_their_line():
    # z = 0 and x = 0 (frames with those normals, zero quadrics): the distance to the x = z = 0
    # line is hypot(x, z) for any point; faces within 30 degrees of each other make no pair.
    rng = np.random.default_rng(1)
    frames = np.array([np.eye(3), [[0, 1, 0], [0, 0, 1], [1, 0, 0]],
                       [[1, 0, 0], [0, np.cos(0.3), np.sin(0.3)], [0, -np.sin(0.3), np.cos(0.3)]]], dtype=float)
    cen, coefs = rng.normal(size=(3, 3)) * [[1, 1, 0], [0, 1, 1], [1, 1, 0]], np.zeros((3, 6))
    points = rng.normal(size=(50, 3))
    rows = np.tile([0, 1], (50, 1))
    face = np.array([0, 1] + [-1] * 48)
    np.testing.assert_allclose(face_pair_distances(points, face, rows, cen, frames, coefs),
                               np.hypot(points[:, 0], points[:, 2]), rtol=1e-9)
    face_near = np.array([0, 2] + [-1] * 48)  # planes 17 degrees apart: no crease
    assert np.isinf(face_pair_distances(points, face_near, rows, cen, frames, coefs)).all()
    # The tangent heights are signed distances to the planes.
    nrm, hgt = surface_tangents(points, cen[[0] * 50], frames[[0] * 50], coefs[[0] * 50])
    np.testing.assert_allclose(hgt, points[:, 2] - cen[0, 2])
    np.testing.assert_allclose(nrm, np.tile([0, 0, 1.0], (50, 1)))


def test_the_faces_of_a_noisy_cube_give_its_edges(mildly_noisy_cube):
    # Noise 0.3 h: the cube's faces are fitted to ~σ/√n, so a point's distance to its row's face
    # line is its noisy position's distance to the true edge, and the faces read the noise σ.
    c, noisy = mildly_noisy_cube
    h = mean_spacing(c.points)
    rows = knn(noisy, 17)
    work, _, normals = gated_normal_filter(noisy, rows)
    assert work is not None
    _, info = face_projected(noisy, work, normals, rows, 0.3 * h, 1.2 * h)
    assert info["noise"] == pytest.approx(0.3 * h, rel=0.15)
    dist = face_pair_distances(noisy, info["face"], rows, info["centroids"], info["frames"], info["coefs"])
    half = 0.5
    a = np.sort(np.abs(np.abs(noisy) - half), axis=1)[:, :2]  # to the two nearest face planes
    edge = np.hypot(a[:, 0], a[:, 1])  # to their edge (near an edge, the true nearest edge)
    near = np.sort(np.abs(np.abs(c.points) - half), axis=1)[:, 1] < 0.8 * h  # truth band
    assert np.isfinite(dist[near]).mean() > 0.95  # the band's rows hold both faces
    ok = np.isfinite(dist) & (edge < 3 * h)
    assert np.median(np.abs(dist[ok] - edge[ok])) < 0.1 * h
    # Far from the edges (small regions of band points accepted as faces give a few lines there,
    # measured ≥ 1.28 h away) no point is near a line.
    far = np.sort(np.abs(np.abs(c.points) - half), axis=1)[:, 1] > 4 * h
    assert np.isinf(dist[far]).mean() > 0.95 and np.all(dist[far] > h)


def test_face_edges_union_adds_band_points_on_a_noisy_cube(mildly_noisy_cube, shared_runs):
    c, noisy = mildly_noisy_cube
    off = featdet.detect(noisy, {"face_edges": "off"})
    on = shared_runs.detect(noise_support.MILD_CUBE, noisy, {"face_edges": "union"})
    assert on.diagnostics["denoising"] == "normal_filter"
    assert np.all(on.labels[off.labels != 0] != 0)  # a union
    truth = c.feature
    assert np.count_nonzero((on.labels != 0) & truth) > np.count_nonzero((off.labels != 0) & truth)


def test_face_edges_is_inert_on_a_clean_cloud_off_in_the_paper_preset_and_allowed_with_tiles():
    c = synthetic.cube(6000, seed=1)
    a = featdet.detect(c.points, {"face_edges": "union"})
    b = featdet.detect(c.points, {"face_edges": "off"})
    np.testing.assert_array_equal(a.labels, b.labels)
    assert PRESETS["paper"]["face_edges"] == "off"
    # The filter's tiles compute the face lines (tests/test_tiling.py holds them to the untiled ones).
    for mode in ("union", "tangential"):
        assert featdet.parse_params({"face_edges": mode, "tile_points": 100_000}).face_edges == mode


def _lattice_cube(n, rng):
    """The unit cube's six faces, each a hexagonal lattice of n rows (jittered 0.05 spacing, like a
    Poisson-disk sample), their outward normals, and the spacing: shapes (M, 3), (M, 3), float."""
    a = 1.0 / n
    i, j = np.meshgrid(np.arange(n), np.arange(int(n / (np.sqrt(3) / 2))))
    uv = np.c_[(i + 0.5 * (j % 2) + 0.25).ravel() * a, (j + 0.5).ravel() * a * np.sqrt(3) / 2]
    uv = uv[(uv < 1.0).all(axis=1)] - 0.5
    pts, nrm = [], []
    for axis in range(3):
        for sign in (-1.0, 1.0):
            p = np.insert(uv + rng.normal(scale=0.05 * a, size=uv.shape), axis, 0.5 * sign, axis=1)
            pts.append(p)
            nrm.append(np.tile(np.eye(3)[axis] * sign, (len(p), 1)))
    return np.concatenate(pts), np.concatenate(nrm), a


def test_face_edges_tangential_reads_the_noise_direction():
    # A regularly sampled cube: with noise along the normals only the in-plane noise reads ~0 and
    # 'tangential' adds nothing; with isotropic noise it reads the noise and adds the union's points.
    rng = np.random.default_rng(6)
    clean, nrm, a = _lattice_cube(30, rng)
    sigma = 0.3 * a
    normal_only = clean + rng.normal(scale=sigma, size=len(clean))[:, None] * nrm
    isotropic = clean + rng.normal(scale=sigma, size=clean.shape)
    runs = {}
    for name, pts in (("normal", normal_only), ("iso", isotropic)):
        for mode in ("off", "union", "tangential") if name == "normal" else ("union", "tangential"):
            runs[name, mode] = featdet.detect(pts, {"face_edges": mode})
        assert runs[name, "tangential"].diagnostics["denoising"] == "normal_filter"
    t_normal = runs["normal", "tangential"].diagnostics["tangential_noise_spacings"]
    t_iso = runs["iso", "tangential"].diagnostics["tangential_noise_spacings"]
    h = runs["iso", "tangential"].params.spacing
    assert t_normal < 0.1 * sigma / h and 0.8 * sigma / h < t_iso < 1.5 * sigma / h
    np.testing.assert_array_equal(runs["normal", "tangential"].labels, runs["normal", "off"].labels)
    assert not np.array_equal(runs["normal", "union"].labels, runs["normal", "off"].labels)
    np.testing.assert_array_equal(runs["iso", "tangential"].labels, runs["iso", "union"].labels)
    assert runs["normal", "off"].diagnostics["tangential_noise_spacings"] is None


def test_face_edges_tangential_reads_a_random_sample_as_isotropic(mildly_noisy_cube, shared_runs):
    # A uniformly random sample stays one under any noise: no in-plane noise can be ruled out, so
    # the in-plane noise reads as the normal one and 'tangential' is the union.
    _, noisy = mildly_noisy_cube
    on = shared_runs.detect(noise_support.MILD_CUBE, noisy, {"face_edges": "tangential"})  # the default
    union = shared_runs.detect(noise_support.MILD_CUBE, noisy, {"face_edges": "union"})
    np.testing.assert_array_equal(on.labels, union.labels)
    assert on.diagnostics["tangential_noise_spacings"] > 0.5 * on.diagnostics["noise_spacings"]


@pytest.mark.slow
def test_tiled_face_edges_tangential_gate_is_the_untiled_ones():
    # In tiles (featdet.tiling.filter) the in-plane noise is reduced from the cores' short-pair
    # counts: normal-only noise still reads ~0 (the union is not applied), isotropic noise its σ.
    rng = np.random.default_rng(6)
    clean, nrm, a = _lattice_cube(30, rng)
    sigma = 0.3 * a
    clouds = {"normal": clean + rng.normal(scale=sigma, size=len(clean))[:, None] * nrm,
              "iso": clean + rng.normal(scale=sigma, size=clean.shape)}
    for name, pts in clouds.items():
        runs = {mode: featdet.detect(pts, {"face_edges": mode, "tile_points": 2_000}, map_tiles=map)
                for mode in ("off", "union", "tangential")}
        untiled = featdet.detect(pts, {"face_edges": "tangential"})
        t_tiled = runs["tangential"].diagnostics["tangential_noise_spacings"]
        t_untiled = untiled.diagnostics["tangential_noise_spacings"]
        assert t_tiled == pytest.approx(t_untiled, rel=0.05, abs=0.01)
        assert np.mean(runs["tangential"].labels == untiled.labels) >= 0.999
        same = "off" if name == "normal" else "union"  # the gate: declined, or the union
        np.testing.assert_array_equal(runs["tangential"].labels, runs[same].labels)
        assert not np.array_equal(runs["union"].labels, runs["off"].labels)

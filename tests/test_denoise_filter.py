"""``denoise_mode='normal_filter'``: bilateral normal filtering and the position update
(featdet/levers/denoise.py), and how the detector uses the filtered cloud."""

from __future__ import annotations

import numpy as np
import pytest

import featdet
import noise_support
from featdet import synthetic
from featdet.errors import ParameterError
from featdet.levers.denoise import (SEPARABLE_SCATTER, clipped_projection, gated_normal_filter, local_planes,
                                    normal_filtered,
                                    normal_scatter)
from featdet.metrics import score
from featdet.neighbors import knn, mean_spacing
from featdet.params import PRESETS, parse_params


def _crease_distance(p: np.ndarray) -> np.ndarray:
    """Distance to the union of the squares z = 0 (x >= 0) and x = 0 (z >= 0)."""
    x, z = p[:, 0], p[:, 2]
    corner = np.hypot(x, z)
    da = np.where(x >= 0, np.abs(z), corner)
    db = np.where(z >= 0, np.abs(x), corner)
    return np.minimum(da, db)


@pytest.fixture(scope="module")
def noisy_crease():
    c = synthetic.two_planes(8000, seed=3, noise=0.003)  # σ ≈ 0.004 ≈ 0.35 spacings
    p = c.points
    inner = (p[:, 1] > 0.1) & (p[:, 1] < 0.9) & (p[:, 0] < 0.85) & (p[:, 2] < 0.85)
    return c, inner


def test_normal_filter_pulls_points_onto_the_faces_and_keeps_the_crease(noisy_crease):
    c, inner = noisy_crease
    rows = knn(c.points, 17)
    out = normal_filtered(c.points, rows)
    assert out.shape == c.points.shape
    before, after = _crease_distance(c.points), _crease_distance(out)
    h = c.spacing
    near = inner & (np.hypot(c.points[:, 0], c.points[:, 2]) < 2.0 * h)
    face = inner & ~near
    assert after[face].mean() < 0.5 * before[face].mean()
    # The crease stays sharp: near the line the points are on the two planes, unlike a
    # plain projection onto each point's PCA plane, which rounds the crease off.
    plain = clipped_projection(c.points, rows, np.inf)
    assert after[near].mean() < 0.75 * before[near].mean()
    assert after[near].mean() < 0.8 * _crease_distance(plain)[near].mean()
    # No crease collapses onto its line.
    assert (np.hypot(out[inner, 0], out[inner, 2]) < 0.1 * h).mean() < 0.01


def test_normal_filter_keeps_the_order_and_a_clean_plane():
    rng = np.random.default_rng(0)
    p = np.c_[rng.random((2000, 2)), np.zeros(2000)]
    rows = knn(p, 17)
    out = normal_filtered(p, rows)
    np.testing.assert_allclose(out[:, 2], 0.0, atol=1e-12)  # nothing leaves a flat plane
    np.testing.assert_allclose(out[:, :2], p[:, :2], atol=1e-12)  # nor moves within it
    perm = rng.permutation(p.shape[0])
    inv = np.argsort(perm)
    noisy = p + rng.normal(0, 0.003, p.shape)
    a = normal_filtered(noisy, knn(noisy, 17))
    b = normal_filtered(noisy[perm], knn(noisy[perm], 17))
    np.testing.assert_allclose(b[inv], a, atol=1e-9)  # per point, whatever the order


def test_normal_scatter_is_the_face_noise_of_the_pca_normals():
    rng = np.random.default_rng(1)
    flat = np.c_[rng.random((3000, 2)), np.zeros(3000)]
    rows = knn(flat, 17)
    _, n0 = local_planes(flat, rows)
    assert normal_scatter(n0, rows) < 1e-9
    noisy = flat + np.c_[np.zeros((3000, 2)), rng.normal(0, 0.004, 3000)]
    _, n1 = local_planes(noisy, rows)
    s = normal_scatter(n1, rows)
    assert 0.02 < s < 0.5  # well below the 0.52 of two faces 30 degrees apart


def test_denoise_mode_validates_and_the_paper_preset_clips():
    assert PRESETS["paper"]["denoise_mode"] == "clip"
    assert parse_params({"preset": "paper"}).denoise == 0
    assert parse_params({}).denoise_mode == "normal_filter"
    with pytest.raises(ParameterError, match="denoise_mode"):
        parse_params({"denoise_mode": "median"})


def test_the_filter_does_not_fire_on_a_clean_cloud():
    c = synthetic.cube(4000, seed=2)
    a = featdet.detect(c.points)
    b = featdet.detect(c.points, {"denoise_mode": "clip"})
    assert a.params.noise_abs == 0
    np.testing.assert_array_equal(a.labels, b.labels)
    assert "filtered_stats" not in a.timings


def test_detection_on_the_filtered_crease(noisy_crease, shared_runs):
    c, _ = noisy_crease
    r = shared_runs.detect(noise_support.TWO_PLANES, c.points)
    assert "filtered_stats" in r.timings and r.diagnostics["noise_spacings"] > 0.1
    f = score(r.labels != 0, c.feature)["f1"]
    clip = score(featdet.detect(c.points, {"denoise_mode": "clip"}).labels != 0, c.feature)["f1"]
    assert f >= 0.6 and f >= clip - 0.05


def test_too_noisy_normals_fall_back_to_the_clipped_projection():
    # Normals whose scatter exceeds half the difference of two faces 30 degrees apart
    # cannot keep such faces apart: the filter declines, the detector clips instead.
    c = synthetic.cube(4000, seed=5, noise=0.02)
    rows = knn(c.points, 17)
    _, n0 = local_planes(c.points, rows)
    assert normal_scatter(n0, rows) > SEPARABLE_SCATTER
    assert normal_filtered(c.points, rows) is None
    assert normal_filtered(c.points, rows, max_scatter=None) is not None
    a = featdet.detect(c.points, {"declined_lines": False})
    b = featdet.detect(c.points, {"denoise_mode": "clip"})
    assert a.params.noise_abs > 0 and "filtered_stats" not in a.timings
    np.testing.assert_array_equal(a.labels, b.labels)
    # With declined_lines (the default) the slabs' face-pair lines, read after the clip, only add labels.
    lined = featdet.detect(c.points)
    assert lined.diagnostics["denoising"] == "clip"
    assert not (a.feature & ~lined.feature).any()


def test_given_statistics_are_kept_and_the_part_clips(noisy_crease):
    from featdet.stages import cloud_stats
    c, _ = noisy_crease
    stats = cloud_stats(c.points)
    a = featdet.detect(c.points, stats=stats)
    b = featdet.detect(c.points, {"denoise_mode": "clip"}, stats=stats)
    assert a.params.denoise_mode == "clip" and "filtered_stats" not in a.timings
    assert a.params.noise_abs == stats.noise > 0
    np.testing.assert_array_equal(a.labels, b.labels)


def test_normal_scatter_of_a_large_cloud_reads_an_even_sample(monkeypatch):
    import featdet.levers.denoise as dn
    rng = np.random.default_rng(4)
    p = np.c_[rng.random((6000, 2)), rng.normal(0, 0.004, 6000)]
    rows = knn(p, 17)
    _, nr = local_planes(p, rows)
    full = normal_scatter(nr, rows)
    monkeypatch.setattr(dn, "NOISE_SAMPLE", 1500)  # every 4th row
    assert dn.normal_scatter(nr, rows) == pytest.approx(full, rel=0.05)


def _noisy_wall(gap: float, sigma: float, n: int = 3000, seed: int = 5):
    """Two parallel sheets z = 0 and z = gap (spacing units: each sheet holds n points on the
    unit square, spacing h = 1/sqrt(n)), with Gaussian noise sigma (× h) along z."""
    rng = np.random.default_rng(seed)
    h = 1.0 / np.sqrt(n)
    xy = rng.random((2 * n, 2))
    side = np.repeat([0.0, 1.0], n)
    clean = np.c_[xy, side * gap * h]
    noisy = clean + np.c_[np.zeros((2 * n, 2)), rng.normal(0.0, sigma * h, 2 * n)]
    inner = ((xy > 0.1) & (xy < 0.9)).all(axis=1)
    return clean, noisy, inner, h


def test_filter_reach_keeps_a_thin_walls_faces_apart():
    # A wall 2.5 spacings thick at noise 0.3 spacings (the gate admits it: sigma_r ~0.23): the
    # 17 nearest neighbours hold both faces, whose (sign-aligned) normals agree, so without a
    # height limit the position update pulls each face towards the other (measured: the gap
    # 2.5 -> 2.1 spacings, no noise removed); with the clip's limit (4 sigma) each point reads
    # only its own face (measured: error 0.10 spacings instead of 0.23, the gap kept).
    clean, noisy, inner, h = _noisy_wall(2.5, 0.3)
    rows = knn(noisy, 17)
    free, _, _ = gated_normal_filter(noisy, rows)
    held, _, _ = gated_normal_filter(noisy, rows, reach=4 * 0.3 * h)
    assert free is not None and held is not None  # the gate admits the wall
    err_free = np.abs(free[inner, 2] - clean[inner, 2]).mean() / h
    err_held = np.abs(held[inner, 2] - clean[inner, 2]).mean() / h
    noise = np.abs(noisy[inner, 2] - clean[inner, 2]).mean() / h
    assert err_held < 0.6 * noise  # the filter still denoises each face
    assert err_held < 0.7 * err_free
    # The faces stay apart: the mean gap is kept within a tenth of a spacing (not without).
    def gap(q):
        return (q[inner & (clean[:, 2] > 0), 2].mean() - q[inner & (clean[:, 2] == 0), 2].mean()) / h

    assert abs(gap(held) - 2.5) < 0.1
    assert gap(free) < 2.5 - 0.2


def test_filter_reach_is_inert_on_one_flat_face():
    # On a single noisy plane every neighbour lies within 4 sigma of a point's plane but for
    # a few tails: the limit changes the result by a small fraction of the noise.
    rng = np.random.default_rng(2)
    n = 3000
    h = 1.0 / np.sqrt(n)
    p = np.c_[rng.random((n, 2)), rng.normal(0.0, 0.3 * h, n)]
    rows = knn(p, 17)
    free, _, _ = gated_normal_filter(p, rows, max_scatter=None)
    held, _, _ = gated_normal_filter(p, rows, max_scatter=None, reach=4 * 0.3 * h)
    assert np.abs(held[:, 2] - free[:, 2]).mean() < 0.05 * 0.3 * h
    assert np.abs(held[:, 2]).mean() < 0.5 * np.abs(p[:, 2]).mean()


def test_filter_reach_option_changes_only_filtered_clouds():
    from featdet.stages import filter_reach
    from featdet.stages import CloudStats

    assert PRESETS["paper"]["filter_reach"] == "off"
    on = parse_params({"filter_reach": "noise"})
    assert filter_reach(on, CloudStats(spacing=1.0, noise=0.25)) == pytest.approx(on.denoise * 0.25)
    assert filter_reach(parse_params({"filter_reach": "off"}), CloudStats(spacing=1.0, noise=0.25)) is None
    with pytest.raises(ParameterError):
        parse_params({"filter_reach": "yes"})
    clean = synthetic.cube(3000, seed=1)  # noise-free: nothing is filtered, the labels agree
    a = featdet.detect(clean.points, {"filter_reach": "noise"})
    b = featdet.detect(clean.points, {"filter_reach": "off"})
    np.testing.assert_array_equal(a.labels, b.labels)


# ----------------------------------------------------------------------------- denoise_faces


def _filtered_wall(gap: float, sigma: float, n: int = 3000):
    """``_noisy_wall`` through the normal filter (no gate): the input, the filtered points
    and normals, the rows, σ (a length) and the clean points, inner mask and spacing."""
    clean, noisy, inner, h = _noisy_wall(gap, sigma, n)
    rows = knn(noisy, 17)
    work, _, normals = gated_normal_filter(noisy, rows, max_scatter=None)
    return noisy, work, normals, rows, sigma * h, clean, inner, h


def test_face_projection_makes_a_noisy_walls_faces_flat():
    # Two faces 8 spacings apart, noise 0.5 spacings (the cadset's): each face is one region,
    # its fitted plane is within ~σ/√n of the true one, so its points come out flat, far
    # flatter than the filter leaves them (measured: RMS 0.027 against 0.117 spacings).
    from featdet.levers.faces import face_projected
    noisy, work, normals, rows, sigma, clean, inner, h = _filtered_wall(8.0, 0.5)
    moved, info = face_projected(noisy, work, normals, rows, sigma, 4 * sigma)
    assert info["faces"] == 2 and info["share"] > 0.99
    err_filter = np.sqrt(np.mean((work[inner, 2] - clean[inner, 2]) ** 2)) / h
    err_faces = np.sqrt(np.mean((moved[inner, 2] - clean[inner, 2]) ** 2)) / h
    assert err_faces < 0.4 * err_filter
    assert err_faces < 0.05
    # Only along the face normal: the tangential positions are the filter's.
    np.testing.assert_allclose(moved[:, :2], work[:, :2], atol=1e-3 * h)
    # The faces stay apart, each on its own plane.
    top = clean[:, 2] > 0
    assert abs(np.median(moved[top, 2]) - 8.0 * h) < 0.05 * h and abs(np.median(moved[~top, 2])) < 0.05 * h


def test_face_projection_of_a_box_keeps_its_creases_sharp(mildly_noisy_cube):
    # A noisy cube: six planar faces; after the projection the points near an edge lie on one
    # of the two faces (the crease stays a crease), and the face points are on their planes
    # (measured: RMS distance to the nearest face 0.108 -> 0.041 spacings, median 0.047 -> 0.012).
    from featdet.levers.faces import face_projected
    c, noisy = mildly_noisy_cube
    h = mean_spacing(c.points)
    rows = knn(noisy, 17)
    work, _, normals = gated_normal_filter(noisy, rows)
    assert work is not None  # σ 0.3 h: the gate admits it
    moved, info = face_projected(noisy, work, normals, rows, 0.3 * h, 1.2 * h)
    half = np.abs(c.points).max()
    dist = lambda q: np.min(np.abs(np.abs(q) - half), axis=1) / h  # to the nearest face plane
    assert np.sqrt(np.mean(dist(moved) ** 2)) < 0.5 * np.sqrt(np.mean(dist(work) ** 2))
    assert np.median(dist(moved)) < 0.02
    assert info["faces"] >= 6


def test_face_regions_kernel_agrees_with_the_reference():
    from featdet import _backend
    from featdet.levers import faces
    if not _backend.HAVE_NUMBA:
        pytest.skip("numba not installed")
    noisy, work, normals, rows, sigma, *_ = _filtered_wall(3.0, 0.5, n=1500)
    order = faces.flatness_order(normals, rows)
    cos_min = float(np.cos(np.radians(faces.FACE_ANGLE)))
    for height in (2 * sigma, 4 * sigma):
        ref = faces.grow_regions_reference(work, normals, rows, order, height, cos_min)
        for ids in (rows, rows.astype(np.int64)):  # the detector's int32 rows, taken without a copy; int64
            fast = faces._kernels().grow_regions(work, normals, ids, ids.shape[1], order, height, cos_min)
            np.testing.assert_array_equal(ref, fast)
        assert ref.min() == 0 and ref.max() >= 1


def test_denoise_faces_is_inert_on_a_clean_cloud_and_off_in_the_paper_preset(shared_runs):
    c = synthetic.cube(6000, seed=1)
    a = shared_runs.detect(noise_support.CLEAN_CUBE, c.points, {"denoise_faces": "planes"})  # the default
    b = featdet.detect(c.points, {"denoise_faces": "off"})
    np.testing.assert_array_equal(a.labels, b.labels)
    assert PRESETS["paper"]["denoise_faces"] == "off"


def test_denoise_faces_moves_the_filtered_cloud(noisy_crease, shared_runs):
    c, _ = noisy_crease
    a = shared_runs.detect(noise_support.TWO_PLANES, c.points, {"denoise_faces": "planes"})  # the default
    b = shared_runs.detect(noise_support.TWO_PLANES, c.points, {"denoise_faces": "off"})
    assert a.diagnostics["denoising"] == b.diagnostics["denoising"] == "normal_filter"
    assert a.params.denoise_faces == "planes"
    assert not np.array_equal(a.normals, b.normals)  # the detection read other positions

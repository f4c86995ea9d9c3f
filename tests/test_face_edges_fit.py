"""face_edges_fit: the face-pair lines read from the faces refitted to the input positions
(docs/method.md, fourteenth pass)."""

import numpy as np
import pytest

import featdet
import noise_support
from featdet import synthetic
from featdet.levers.faces import _design, _frame, surface_heights
from featdet.levers.facerefit import REFIT_CONDITION, input_refit, input_refit_reference
from featdet.params import PRESETS


def _faces(rng, n_faces=4, per_face=200, noise=0.02):
    """Points on random quadric height fields over random frames: (points, face, cen, frm, true coef)."""
    pts, face, cens, frms, coefs = [], [], [], [], []
    for j in range(n_faces):
        nrm = rng.normal(size=3)
        frame = _frame(nrm / np.linalg.norm(nrm))
        cen = rng.normal(size=3)
        coef = rng.normal(scale=[0.3, 0.3, 0.3, 0.5, 0.5, 0.1])
        uv = rng.uniform(-1.0, 1.0, size=(per_face, 2)) * rng.uniform(0.5, 3.0)
        w = _design(uv) @ coef + rng.normal(scale=noise, size=per_face)
        pts.append(cen + np.c_[uv, w] @ frame)
        face.append(np.full(per_face, j))
        cens.append(cen)
        frms.append(frame)
        coefs.append(coef)
    return (np.vstack(pts), np.concatenate(face), np.array(cens), np.array(frms), np.array(coefs))


def _heights(pts, face, cen, frm, coef):
    ok = face >= 0
    return surface_heights(pts[ok], cen[face[ok]], frm[face[ok]], coef[face[ok]])[1]


@pytest.mark.parametrize("keep_curvature", [True, False])
def test_refit_equals_the_per_face_least_squares(keep_curvature):
    rng = np.random.default_rng(0)
    pts, face, cen, frm, coef = _faces(rng)
    start = coef + rng.normal(scale=0.2, size=coef.shape)  # the "filtered" fit the refit starts from
    face[::7] = -1  # points of no face are not read
    got = input_refit(pts, face, cen, frm, start, keep_curvature)
    ref = input_refit_reference(pts, face, cen, frm, start, keep_curvature)
    np.testing.assert_allclose(_heights(pts, face, cen, frm, got), _heights(pts, face, cen, frm, ref), atol=1e-10)
    np.testing.assert_allclose(got, ref, rtol=1e-8, atol=1e-10)
    if keep_curvature:  # only the linear part moves
        np.testing.assert_array_equal(got[:, :3], start[:, :3])
    else:
        assert np.all(np.abs(got[:, :3] - start[:, :3]) > 0)


def test_refit_recovers_an_exact_surface_and_keeps_the_frame():
    rng = np.random.default_rng(1)
    pts, face, cen, frm, coef = _faces(rng, noise=0.0)
    # The whole quadric from any start; the linear part given the right curvature.
    wrong_plane = coef.copy()
    wrong_plane[:, 3:] += 0.3
    for start, keep in ((np.zeros_like(coef), False), (wrong_plane, True)):
        got = input_refit(pts, face, cen, frm, start, keep)
        np.testing.assert_allclose(got, coef, atol=1e-9)
        for j in range(cen.shape[0]):
            ids = face == j
            loc = (pts[ids] - cen[j]) @ frm[j].T
            np.testing.assert_allclose(_design(loc[:, :2]) @ got[j], loc[:, 2], atol=1e-9)


@pytest.mark.parametrize("keep_curvature", [True, False])
def test_degenerate_faces_take_the_minimum_norm_least_squares(keep_curvature):
    rng = np.random.default_rng(2)
    pts, face, cen, frm, coef = _faces(rng, n_faces=3)
    # Face 1's points on a line in its plane (v = 0): its fit is not determined; face 2 has 2 points.
    ids = np.flatnonzero(face == 1)
    loc = (pts[ids] - cen[1]) @ frm[1].T
    loc[:, 1] = 0.0
    pts[ids] = cen[1] + loc @ frm[1]
    face[np.flatnonzero(face == 2)[2:]] = -1
    got = input_refit(pts, face, cen, frm, coef, keep_curvature)
    ref = input_refit_reference(pts, face, cen, frm, coef, keep_curvature)
    np.testing.assert_allclose(got, ref, rtol=1e-8, atol=1e-10)
    assert REFIT_CONDITION > 1e6
    # A face with no points keeps its coefficients.
    face[face == 0] = -1
    start = coef.copy()
    start[0] = 7.0
    np.testing.assert_array_equal(input_refit(pts, face, cen, frm, start, keep_curvature)[0], start[0])


@pytest.mark.parametrize("keep_curvature", [True, False])
def test_refit_averages_the_noise_of_independent_input_positions(keep_curvature):
    # A plane z = 0 sampled with isotropic noise, its "filtered" fit tilted and raised: the refit is
    # off by a few σ/√n, not by the start's error nor by σ.
    rng = np.random.default_rng(4)
    n, sigma = 2000, 0.05
    uv = rng.uniform(-1.0, 1.0, size=(n, 2))
    pts = np.c_[uv, np.zeros(n)] + rng.normal(scale=sigma, size=(n, 3))
    start = np.array([[0.0, 0.0, 0.0, 0.2, -0.1, 0.3]])
    got = input_refit(pts, np.zeros(n, dtype=np.int64), np.zeros((1, 3)), np.eye(3)[None], start, keep_curvature)[0]
    grid = rng.uniform(-1.0, 1.0, size=(500, 2))
    assert np.max(np.abs(_design(grid) @ got)) < 18 * sigma / np.sqrt(n)  # 0.02; the start is off by up to 0.6


def test_in_the_defaults_and_not_in_the_paper_preset():
    assert PRESETS["default"]["face_edges_fit"] == "input"
    assert PRESETS["paper"]["face_edges_fit"] == "filtered"
    assert featdet.parse_params({"face_edges_fit": "filtered", "tile_points": 100_000}).face_edges_fit == "filtered"
    with pytest.raises(Exception):
        featdet.parse_params({"face_edges_fit": "clean"})


def test_the_refit_moves_only_the_unions_lines_on_a_noisy_cube(noisy_cube, shared_runs):
    c, noisy = noisy_cube
    new = shared_runs.detect(noise_support.NOISY_CUBE, noisy)
    old = featdet.detect(noisy, {"face_edges_fit": "filtered"})
    bare = shared_runs.detect(noise_support.NOISY_CUBE, noisy, {"face_edges": "off"})
    assert new.diagnostics["denoising"] == "normal_filter"
    # The saliency's labels are the same; what differs is the union's lines.
    assert not np.any(bare.feature & ~new.feature) and not np.any(bare.feature & ~old.feature)
    assert np.any(new.feature != old.feature)
    truth = c.feature

    def f1(pred):
        tp = np.count_nonzero(pred & truth)
        return 2 * tp / (np.count_nonzero(pred) + np.count_nonzero(truth))

    # A cube's faces are planes meeting at 90°: the refitted lines are at least as good.
    assert f1(new.feature) >= f1(old.feature) - 0.005


def test_inert_on_a_clean_cloud_and_in_the_paper_preset(noisy_cube, shared_runs):
    c = synthetic.cube(6000, seed=1)
    np.testing.assert_array_equal(featdet.detect(c.points, {"face_edges_fit": "filtered"}).labels,
                                  shared_runs.detect(noise_support.CLEAN_CUBE, c.points).labels)
    _, noisy = noisy_cube
    np.testing.assert_array_equal(featdet.detect(noisy, {"preset": "paper", "face_edges_fit": "input"}).labels,
                                  shared_runs.detect(noise_support.NOISY_CUBE, noisy, {"preset": "paper"}).labels)


def test_tiled_lines_read_each_tiles_refitted_faces(shared_runs):
    pts = synthetic.two_planes(8_000, seed=3, noise=0.003).points
    untiled = shared_runs.detect(noise_support.TWO_PLANES, pts)
    assert untiled.diagnostics["denoising"] == "normal_filter"
    tiled = shared_runs.detect(noise_support.TWO_PLANES, pts, {"tile_points": 2_000})
    assert np.mean(tiled.labels == untiled.labels) >= 0.999
    tiled_old = featdet.detect(pts, {"tile_points": 2_000, "face_edges_fit": "filtered"}, map_tiles=map)
    untiled_old = featdet.detect(pts, {"face_edges_fit": "filtered"})
    assert np.mean(tiled_old.labels == untiled_old.labels) >= 0.999

"""``declined_cut='faces'``: on a noisy cloud the normal filter and the slabs decline (the clip runs),
the cut raised to the one that maximises the F1 estimated against the cloud's own face points
(:mod:`featdet.levers.nullcut`; docs/method.md, fifteenth pass)."""

from __future__ import annotations

import numpy as np
import pytest

import featdet
import noise_support
from featdet import synthetic
from featdet.errors import ParameterError
from featdet.levers import nullcut
from featdet.levers.nullcut import face_interior, null_mixture_cut, null_mixture_cut_reference
from featdet.levers.slabs import slab_projected
from featdet.metrics import score
from featdet.neighbors import knn
from featdet.params import PRESETS, parse_params
from featdet.stages import CloudStats, auto_cut, cloud_stats, declined_null, declined_slabs


def _declined_cube():
    """A 4,000-point cube at 2 % noise: the filter and the slabs decline it, the clip denoises it."""
    return synthetic.cube(4000, noise=0.02, seed=1)


def test_declined_cut_option():
    assert PRESETS["default"]["declined_cut"] == "faces" and PRESETS["paper"]["declined_cut"] == "otsu"
    assert parse_params({}).declined_cut == "faces"
    assert parse_params({"preset": "paper"}).declined_cut == "otsu"
    assert parse_params({"declined_cut": "otsu"}).declined_cut == "otsu"
    with pytest.raises(ParameterError):
        parse_params({"declined_cut": "mixture"})
    # Tiled runs take it (the slab tiles return their face points).
    assert parse_params({"tile_points": 20_000}).declined_cut == "faces"


def test_auto_cut_is_only_raised_by_the_null():
    # 900 face-like values and 100 edge-like ones with Otsu's cut low in the face mode: the null (the
    # face-like values) raises the cut to the mixture's; a null that would lower it leaves Otsu's.
    rng = np.random.default_rng(3)
    delta0 = np.r_[rng.gamma(4.0, 0.05, 9000), rng.normal(1.0, 0.1, 100)]
    params = parse_params({})
    resolved = params.resolve(1.0)
    stats = CloudStats(spacing=1.0, noise=0.3)
    alpha0, cut0 = auto_cut(delta0, delta0, resolved, stats)
    null = np.zeros(delta0.size, dtype=bool)
    null[:9000:2] = True
    alpha, cut = auto_cut(delta0, delta0, resolved, stats, null)
    assert cut == null_mixture_cut(delta0, delta0[null])[0] and cut > cut0
    assert alpha == np.count_nonzero(delta0 > cut) / delta0.size < alpha0
    assert np.count_nonzero(delta0[9000:] > cut) >= 95 and np.count_nonzero(delta0[:9000] > cut) < 50
    edges = np.zeros(delta0.size, dtype=bool)
    edges[9000:] = True  # a "null" of edges: its mixture cut is lower, so Otsu's stays
    assert auto_cut(delta0, delta0, resolved, stats, edges) == (alpha0, cut0)


def test_face_interior():
    face = np.array([0, 0, 0, 1, 1, -1])
    rows = np.array([[0, 1, 2], [1, 0, 3], [2, 1, 0], [3, 4, 4], [4, 3, 5], [5, 4, 3]])
    np.testing.assert_array_equal(face_interior(face, rows), [True, False, True, True, False, False])
    assert face_interior(face, rows[:0]).shape == (0,)
    # Rows of a subset of the points (a slab tile's core): each row's own face read at its point.
    np.testing.assert_array_equal(face_interior(face, rows[[3, 0]], np.array([3, 0])), [True, True])


def test_face_interior_with_a_duplicate_point():
    # Points 0 and 1 coincide; the query put 1 first in 0's row. Point 0 is of no surface (-1), so it is
    # no face point, though its row's first column (the duplicate) and the rest lie on face 0.
    face = np.array([-1, 0, 0, 0])
    rows = np.array([[1, 0, 2], [0, 1, 2], [2, 1, 3], [3, 2, 1]])
    np.testing.assert_array_equal(face_interior(face, rows), [False, False, True, True])
    face = np.array([1, 0, 0, 0])  # on face 1, its duplicate on 0: not one surface either
    np.testing.assert_array_equal(face_interior(face, rows)[0], False)


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_mixture_cut_equals_its_reference(seed):
    rng = np.random.default_rng(seed)
    values = np.round(np.r_[rng.gamma(2.0, 1.0, 150), rng.normal(6.0, 1.0, 12 * seed)], 1)  # ties
    null = values[: 150][rng.random(150) < 0.4]
    fast, ref = null_mixture_cut(values, null), null_mixture_cut_reference(values, null)
    assert fast[0] == ref[0]
    assert fast[1] == pytest.approx(ref[1], abs=1e-6)


def test_mixture_cut_without_a_finite_f1_is_none():
    # Every cut above the median has no value above it and E = 0: F1 is -inf at each, no cut (not the first).
    values, null = np.r_[np.zeros(6), np.ones(4)], np.zeros(2)
    assert null_mixture_cut(values, null) == null_mixture_cut_reference(values, null) == (None, 0.0)


@pytest.mark.parametrize("seed", range(4))
def test_mixture_cut_equals_its_reference_on_small_random_clouds(seed):
    rng = np.random.default_rng(100 + seed)
    for _ in range(150):
        n = int(rng.integers(1, 30))
        values = np.round(rng.gamma(2.0, 1.0, n), int(rng.integers(0, 3)))  # ties, often
        null = values[rng.random(n) < rng.random()]
        fast, ref = null_mixture_cut(values, null), null_mixture_cut_reference(values, null)
        assert fast[0] == ref[0] and fast[1] == pytest.approx(ref[1], abs=1e-6), (values, null)


def test_mixture_cut_in_chunks_and_in_place(monkeypatch):
    # The chunked figures keep the first maximum across chunks; overwrite_null sorts the caller's gather.
    rng = np.random.default_rng(9)
    values = np.round(np.r_[rng.gamma(2.0, 1.0, 400), rng.normal(6.0, 1.0, 40)], 1)
    null = values[:400][rng.random(400) < 0.5]
    whole = null_mixture_cut(values, null)
    monkeypatch.setattr(nullcut, "CHUNK", 7)
    gather = null.copy()
    assert null_mixture_cut(values, gather, overwrite_null=True) == whole == null_mixture_cut_reference(values, null)
    np.testing.assert_array_equal(gather, np.sort(null))
    kept = null.copy()
    null_mixture_cut(values, kept)
    np.testing.assert_array_equal(kept, null)  # not overwritten unless asked


def test_mixture_cut_finds_the_edge_mode():
    # 900 face points ~ N(0, 1) (every third one known: the null) and 100 edges ~ N(6, 1).
    rng = np.random.default_rng(5)
    faces, edges = rng.normal(0.0, 1.0, 900), rng.normal(6.0, 1.0, 100)
    values = np.r_[faces, edges]
    cut, e = null_mixture_cut(values, faces[::3])
    # E reads the largest excess over the null, sampling fluctuations of its 300 values included.
    assert 100 <= e <= 140
    assert 2.0 < cut < 4.5  # between the modes: F1 of the estimate near 1
    labelled = values > cut
    assert labelled[900:].mean() > 0.9 and labelled[:900].mean() < 0.02


def test_mixture_cut_on_one_mode_finds_few_edges():
    # Every value from the null's distribution: almost no excess over the null.
    rng = np.random.default_rng(6)
    values = rng.normal(0.0, 1.0, 2000)
    cut, e = null_mixture_cut(values, values[::4])
    assert e < 0.03 * values.size
    assert np.count_nonzero(values > cut) < 0.03 * values.size


def test_mixture_cut_without_a_null():
    assert null_mixture_cut(np.arange(10.0), np.zeros(0)) == (None, 0.0)
    assert null_mixture_cut(np.zeros(0), np.zeros(3)) == (None, 0.0)
    assert null_mixture_cut(np.ones(5), np.ones(2))[0] is None  # no value above the median


def test_the_null_is_the_slab_surfaces_interior():
    c = _declined_cube()
    params = parse_params({"declined_cut": "faces"})
    stats = cloud_stats(c.points, params)
    rows = knn(c.points, params.k_normals + 1)
    moved, _, null = declined_slabs(c.points, rows, params, stats)
    assert moved is None  # the clip runs
    info = slab_projected(c.points, rows, stats.noise, params.denoise * stats.noise)[1]
    np.testing.assert_array_equal(null, face_interior(info["fitted"], rows))
    # The surfaces as fitted: the points of no surface that joined one (info['face']) are not in the null.
    assert null.sum() < face_interior(info["face"], rows).sum()
    assert 0 < null.sum() < null.size
    assert declined_null(rows, parse_params({"declined_cut": "otsu"}), info) is None


def test_declined_cut_acts_only_where_the_clip_runs(shared_runs):
    # Noise-free (never denoised), filtered, slab-moved, paper and fixed-α clouds, and the clip without the
    # slabs' fit (declined_walls='off': no surfaces, no null): the same labels on and off.
    wall = noise_support.thin_noisy_wall()
    # The defaults' runs of the two cubes are shared_runs' (not the slab-moved wall's: see below).
    cases = [(noise_support.CUBE_4K, synthetic.cube(4000, seed=1).points, {}, None),
             (noise_support.FILTERED_CUBE_4K, synthetic.cube(4000, noise=0.01, seed=1).points, {}, "normal_filter"),
             (None, wall, {}, "slabs"),
             (None, _declined_cube().points, {"preset": "paper"}, None),
             (None, _declined_cube().points, {"alpha_mode": "fixed"}, "clip"),
             (None, synthetic.cube(4000, noise=0.03, seed=2).points, {"declined_walls": "off"}, "clip")]
    for name, points, extra, path in cases:
        # A first untiled detection of a cloud after an in-process tiled run of it (test_slabs' wall) can differ
        # on a few points of a slab-moved cloud (on main too, whatever the options): that run is not compared.
        if name is None:  # (the two shared cubes are never slab-moved)
            featdet.detect(points, extra)
        faces = {**extra, "declined_cut": "faces"}  # the default cut
        a = shared_runs.detect(name, points, faces) if name else featdet.detect(points, faces)
        b = featdet.detect(points, {**extra, "declined_cut": "otsu"})
        if path is not None:
            assert a.diagnostics["denoising"] == b.diagnostics["denoising"] == path
        np.testing.assert_array_equal(a.labels, b.labels)


# F1 and cut (spacings) measured 2026-12-25 (docs/method.md, fifteenth pass), untiled: Otsu's -> the faces'.
CURVED_PARTS = {"tm_tube": ((0.141, 0.260), (0.402, 0.465)), "abc_00000009_001": ((0.174, 0.472), (0.457, 0.685))}


@pytest.mark.parametrize("name", sorted(CURVED_PARTS))
def test_declined_cut_on_clipped_curved_parts(name):
    # Two curved cadset noisy parts the filter and the slabs decline: their unimodal δ⁰ puts Otsu's cut in
    # the faces' mode; the faces' null raises it, untiled and in tiles (slab cells of 7,500 core points:
    # each tile reads its part of a surface, so the tiled cut is within 3 % of the untiled one).
    points, truth = noise_support.cadset_noisy(name)
    (f_otsu, c_otsu), (f_faces, c_faces) = CURVED_PARTS[name]
    otsu = featdet.detect(points, {"declined_cut": "otsu"})
    faces = featdet.detect(points)
    tiled = featdet.detect(points, {"tile_points": 12_000}, map_tiles=map)
    assert otsu.diagnostics["denoising"] == faces.diagnostics["denoising"] == tiled.diagnostics["denoising"] == "clip"
    f1 = [score(d.labels != 0, truth)["f1"] for d in (otsu, faces, tiled)]
    cuts = [d.params.saliency_threshold_abs / d.params.spacing for d in (otsu, faces, tiled)]
    assert f1[0] == pytest.approx(f_otsu, abs=0.01) and cuts[0] == pytest.approx(c_otsu, abs=0.01)
    assert f1[1] == pytest.approx(f_faces, abs=0.01) and cuts[1] == pytest.approx(c_faces, abs=0.01)
    assert cuts[2] == pytest.approx(cuts[1], rel=0.03) and abs(f1[2] - f1[1]) < 0.04
    assert np.mean(tiled.labels == faces.labels) >= 0.98

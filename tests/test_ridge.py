"""The ridge test of noisy clouds (``ridge_band``, featdet/levers/ridge.py)."""

import math

import numpy as np
import pytest

import featdet
from featdet.params import PRESETS, parse_params
from featdet.levers.ridge import ridge_distance, ridge_distance_reference, thin_to_ridge


def noisy_crease(n, sigma, turn_deg=90.0, seed=0):
    """Two unit squares meeting along the y axis (normals turning by ``turn_deg``), sampled
    uniformly, with isotropic Gaussian noise of ``sigma`` spacings (spacing sqrt(area/n)).

    Returns points, each point's clean distance to the crease line in spacings, its y.
    """
    rng = np.random.default_rng(seed)
    phi = math.radians(180.0 - turn_deg)
    d = np.array([math.cos(phi), 0.0, math.sin(phi)])
    t, y = rng.random(n), rng.random(n)
    side = rng.random(n) < 0.5
    clean = np.where(side[:, None], t[:, None] * np.array([1.0, 0.0, 0.0]), t[:, None] * d)
    clean[:, 1] = y
    h = math.sqrt(2.0 / n)
    return clean + rng.normal(scale=sigma * h, size=clean.shape), t / h, y


def test_paper_preset_has_no_thinning():
    assert PRESETS["paper"]["ridge_band"] == 0.0
    assert parse_params({"preset": "paper"}).ridge_band == 0.0
    assert parse_params({}).ridge_band == 0.8


def test_ridge_distance_matches_reference():
    pts, t, _ = noisy_crease(600, 0.4, seed=3)
    rng = np.random.default_rng(1)
    normals = rng.normal(size=pts.shape)
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    sal = np.exp(-t / 2.0) + 0.05 * rng.random(t.size)  # a ridge on the crease
    rows = np.flatnonzero(sal > 0.5)
    radius = 3.0 * math.sqrt(2.0 / 600)
    got = ridge_distance(pts, normals, sal, rows, radius, 0.25)
    want = ridge_distance_reference(pts, normals, sal, rows, radius, 0.25)
    np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-12)


def test_ridge_distance_of_an_exact_ridge():
    # A clean plane z = 0 with saliency peaking on the line x = 0.3: each point's distance
    # to the ridge is its distance to that line, up to the round ball's bias (it holds less
    # of the ridge's far side: a few % short).
    g = np.arange(0.0, 1.0, 0.02)
    x, y = np.meshgrid(g, g)
    pts = np.column_stack([x.ravel(), y.ravel(), np.zeros(x.size)])
    normals = np.tile([0.0, 0.0, 1.0], (pts.shape[0], 1))
    sal = np.maximum(1.0 - np.abs(pts[:, 0] - 0.3) / 0.1, 0.0)
    rows = np.flatnonzero((sal > 0.5) & (pts[:, 1] > 0.2) & (pts[:, 1] < 0.8))
    got = ridge_distance(pts, normals, sal, rows, 0.2, 0.0)
    np.testing.assert_allclose(got, np.abs(pts[rows, 0] - 0.3), rtol=0.1, atol=1e-9)


def test_thin_to_ridge_keeps_only_features():
    pts, t, _ = noisy_crease(500, 0.3, seed=2)
    normals = np.tile([0.0, 0.0, 1.0], (pts.shape[0], 1))
    feature = np.zeros(pts.shape[0], dtype=bool)
    assert not thin_to_ridge(pts, normals, feature, np.ones(pts.shape[0]), 0.1, 0.2, 0.5).any()
    feature[::3] = True
    out = thin_to_ridge(pts, normals, feature, 1.0 / (1.0 + t), 0.05, 0.2, 0.1)
    assert not (out & ~feature).any()


def test_noisy_crease_band_is_thinned_and_recall_holds():
    pts, t, y = noisy_crease(30000, 0.4, seed=0)
    inner = (y > 0.05) & (y < 0.95)
    truth = inner & (t < 0.8)
    # The clipped projection: the normal filter would leave this crease noise-free
    # (σ̂ 0, the ridge band inert; test_denoise_filter.py covers that path).
    thin = featdet.detect(pts, {"denoise_mode": "clip"})
    wide = featdet.detect(pts, {"ridge_band": 0.0, "denoise_mode": "clip"})
    assert thin.params.noise_abs > 0  # the rule only acts on clouds read as noisy
    assert not (thin.feature & ~wide.feature).any()  # it only removes points
    beside = inner & (t > 1.6) & (t < 4.0)  # outside the labelled band, near the crease
    assert np.count_nonzero(thin.feature & beside) <= 0.5 * np.count_nonzero(wide.feature & beside)
    recall = lambda f: np.count_nonzero(f & truth) / np.count_nonzero(truth)  # noqa: E731
    assert recall(thin.feature) >= 0.9 * recall(wide.feature)
    f1 = lambda f: 2 * np.count_nonzero(f & truth) / (np.count_nonzero(f & inner) + truth.sum())  # noqa: E731
    assert f1(thin.feature) > f1(wide.feature) + 0.03


def test_clean_cloud_is_untouched():
    pts, _, _ = noisy_crease(8000, 0.0, seed=4)
    a = featdet.detect(pts)
    b = featdet.detect(pts, {"ridge_band": 0.0})
    assert a.params.noise_abs == 0
    np.testing.assert_array_equal(a.feature, b.feature)


@pytest.mark.parametrize("band", [-0.1, 10.5])
def test_ridge_band_range(band):
    with pytest.raises(featdet.ParameterError):
        parse_params({"ridge_band": band})

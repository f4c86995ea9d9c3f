"""No lone feature point (featdet.levers.creases.supported_features, ``feature_support``): a sharp
edge is a curve of feature points, so a feature point with fewer than ``feature_support`` other
features among its 16 nearest neighbours is dropped; a band along a line, its ends included, is
kept."""

from __future__ import annotations

import numpy as np
import pytest

import featdet
from featdet import synthetic
from featdet.levers.creases import SUPPORT_K, supported_features, supported_features_reference


def _grid(n: int = 40, seed: int = 0) -> np.ndarray:
    """A jittered unit grid on the plane z = 0 (no equal distances), n × n points."""
    u, v = np.meshgrid(np.arange(n, dtype=float), np.arange(n, dtype=float))
    pts = np.column_stack([u.ravel(), v.ravel(), np.zeros(n * n)])
    return pts + np.random.default_rng(seed).uniform(-0.2, 0.2, pts.shape) * [1, 1, 0]


@pytest.mark.parametrize("backend", ["numpy", "numba"])
def test_equals_the_reference_on_random_labels(monkeypatch, backend):
    monkeypatch.setattr(featdet._backend, "BACKEND", backend)
    pts = _grid(30, seed=1)
    rng = np.random.default_rng(2)
    for share in (0.05, 0.15, 0.4):
        feature = rng.random(len(pts)) < share
        for support in (1, 2, 4):
            got = supported_features(pts, feature, support)
            np.testing.assert_array_equal(got, supported_features_reference(pts, feature, support))
            assert not (got & ~feature).any()  # only removes


def test_a_lone_point_goes_and_a_line_with_its_ends_stays():
    pts = _grid(40)
    feature = np.zeros(len(pts), dtype=bool)
    line = np.flatnonzero((np.abs(pts[:, 1] - 20.0) < 0.5) & (pts[:, 0] > 5) & (pts[:, 0] < 30))
    feature[line] = True  # a band one point wide, 24 points long
    lone = int(np.argmin(np.linalg.norm(pts - [10.0, 5.0, 0.0], axis=1)))
    pair = [int(np.argmin(np.linalg.norm(pts - [30.0, 8.0 + d, 0.0], axis=1))) for d in (0.0, 1.0)]
    feature[[lone, *pair]] = True
    got = supported_features(pts, feature, 2)
    np.testing.assert_array_equal(got[line], True)  # every point of the line, both ends too
    assert not got[lone] and not got[pair].any()  # one other feature is not a curve
    assert (supported_features(pts, feature, 1)[pair]).all()  # ... but is one other
    np.testing.assert_array_equal(supported_features(pts, feature, 0), feature)  # 0 = off
    # a point counted is one of its SUPPORT_K nearest: a second line 3 spacings away is none of it
    assert SUPPORT_K == 16


def test_on_by_default_off_in_the_paper_preset_and_only_removes():
    assert featdet.parse_params({}).feature_support == 2
    assert featdet.parse_params({"preset": "paper"}).feature_support == 0
    with pytest.raises(featdet.errors.ParameterError):
        featdet.parse_params({"feature_support": 17})
    cube = synthetic.cube(6000, seed=15)
    det = featdet.detect(cube.points)
    off = featdet.detect(cube.points, {"feature_support": 0}).feature
    assert det.params.feature_support == 2
    assert not (det.feature & ~off).any()
    # the cube's edges are curves of features: (almost) nothing of them goes
    assert (off & ~det.feature).sum() <= 0.01 * off.sum()


def test_the_stage_acts_on_noise_free_clouds_only():
    import dataclasses

    from featdet.stages import CloudStats, creases
    pts = _grid(40)
    feature = np.zeros(len(pts), dtype=bool)
    feature[[100, 900]] = True  # two lone features on a plane
    resolved = featdet.parse_params({"crease_band": 0.0, "smooth_residual": 0.0}).resolve(1.0)
    resolved = dataclasses.replace(resolved, saliency_threshold_abs=0.1)
    delta = np.zeros(len(pts))
    clean = CloudStats(spacing=1.0, noise=0.0)
    got, _ = creases(pts, np.tile([0.0, 0.0, 1.0], (len(pts), 1)), delta, feature, resolved, clean)
    assert not got.any()
    noisy = dataclasses.replace(clean, noise=0.2)
    got, _ = creases(pts, np.tile([0.0, 0.0, 1.0], (len(pts), 1)), delta, feature, resolved, noisy)
    np.testing.assert_array_equal(got, feature)

"""No lone feature point (featdet.levers.creases.supported_features, ``feature_support``): a sharp
edge is a curve of feature points, so a feature point with fewer than ``feature_support`` other
features among its 32 nearest neighbours is dropped; a band along a line is kept."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

import featdet
from featdet import synthetic
from featdet.levers.creases import SUPPORT_K, supported_features, supported_features_reference
from featdet.stages import CloudStats, creases


def _grid(n: int = 40, seed: int = 0) -> np.ndarray:
    """A jittered unit grid on the plane z = 0 (no equal distances), n × n points."""
    u, v = np.meshgrid(np.arange(n, dtype=float), np.arange(n, dtype=float))
    pts = np.column_stack([u.ravel(), v.ravel(), np.zeros(n * n)])
    return pts + np.random.default_rng(seed).uniform(-0.2, 0.2, pts.shape) * [1, 1, 0]


def _near(pts, xy):
    return int(np.argmin(np.linalg.norm(pts[:, :2] - xy, axis=1)))


@pytest.mark.parametrize("backend", ["numpy", "numba"])
def test_equals_the_reference_on_random_labels(monkeypatch, backend):
    monkeypatch.setattr(featdet._backend, "BACKEND", backend)
    pts = _grid(30, seed=1)
    rng = np.random.default_rng(2)
    for share in (0.03, 0.1, 0.4):
        feature = rng.random(len(pts)) < share
        for support in (1, 3, 6):
            got = supported_features(pts, feature, support)
            np.testing.assert_array_equal(got, supported_features_reference(pts, feature, support))
            assert not (got & ~feature).any()  # only removes


def test_clumps_go_and_a_line_stays():
    pts = _grid(40)
    feature = np.zeros(len(pts), dtype=bool)
    line = np.flatnonzero((np.abs(pts[:, 1] - 20.0) < 0.5) & (pts[:, 0] > 5) & (pts[:, 0] < 30))
    feature[line] = True  # a band one point wide, 24 points long
    clumps = {size: [_near(pts, (8.0 + 8.0 * size, 6.0 + d)) for d in range(size)] for size in (1, 2, 3, 4)}
    for ids in clumps.values():
        feature[ids] = True
    got = supported_features(pts, feature, 3)
    np.testing.assert_array_equal(got[line], True)  # every point of the line, its ends too
    for size in (1, 2, 3):  # a point with at most two other features near it is on no curve
        assert not got[clumps[size]].any(), size
    assert got[clumps[4]].all()  # four in a row: each has three others within its 32 nearest
    np.testing.assert_array_equal(supported_features(pts, feature, 0), feature)  # 0 = off
    assert SUPPORT_K == 32


def test_on_by_default_off_in_the_paper_preset_and_only_removes():
    assert featdet.parse_params({}).feature_support == 3
    assert featdet.parse_params({"preset": "paper"}).feature_support == 0
    with pytest.raises(featdet.errors.ParameterError):
        featdet.parse_params({"feature_support": 33})
    cube = synthetic.cube(6000, seed=15)
    det = featdet.detect(cube.points)
    off = featdet.detect(cube.points, {"feature_support": 0}).feature
    assert det.params.feature_support == 3
    assert not (det.feature & ~off).any()
    # the cube's edges are curves of features: (almost) nothing of them goes
    assert (off & ~det.feature).sum() <= 0.01 * off.sum()


def test_the_stage_acts_on_noise_free_clouds_only():
    pts = _grid(40)
    normals = np.tile([0.0, 0.0, 1.0], (len(pts), 1))
    feature = np.zeros(len(pts), dtype=bool)
    feature[[100, 900]] = True  # two lone features on a plane
    resolved = featdet.parse_params({"crease_band": 0.0, "smooth_residual": 0.0}).resolve(1.0)
    resolved = dataclasses.replace(resolved, saliency_threshold_abs=0.1)
    clean = CloudStats(spacing=1.0, noise=0.0)
    got, _ = creases(pts, normals, np.zeros(len(pts)), feature, resolved, clean)
    assert not got.any()
    got, _ = creases(pts, normals, np.zeros(len(pts)), feature, resolved, dataclasses.replace(clean, noise=0.2))
    np.testing.assert_array_equal(got, feature)

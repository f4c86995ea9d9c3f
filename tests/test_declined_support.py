"""``declined_support``: ``feature_support``'s rule on the final labels of a noisy cloud the normal filter
declines and the clip denoises (docs/method.md, sixteenth pass). Off by default: it gains on cadset noisy's
tune clipped parts and loses on validate."""

from __future__ import annotations

import numpy as np
import pytest

import featdet
import noise_support
from featdet import synthetic
from featdet.errors import ParameterError
from featdet.levers.creases import SUPPORT_K, supported_features_reference
from featdet.neighbors import knn
from featdet.params import PRESETS, parse_params


def _declined_cube(n: int = 4000):
    """A cube at 2 % noise (isotropic): the filter's gate declines it, the slabs decline too, the clip runs."""
    return synthetic.cube(n, noise=0.02, seed=1)


def _support(points: np.ndarray, feature: np.ndarray) -> np.ndarray:
    """The number of other features among each point's SUPPORT_K nearest neighbours, shape (N,)."""
    rows = knn(points, SUPPORT_K + 1)
    return (feature[rows] & (rows != np.arange(points.shape[0])[:, None])).sum(axis=1)


def test_declined_support_option():
    assert PRESETS["default"]["declined_support"] is False and PRESETS["paper"]["declined_support"] is False
    assert parse_params({}).declined_support is False
    assert parse_params({"preset": "paper"}).declined_support is False
    assert parse_params({"declined_support": True}).declined_support is True
    with pytest.raises(ParameterError):
        parse_params({"declined_support": "sometimes"})


def test_the_clipped_clouds_lone_features_go():
    # Without the option the clipped cube keeps features with fewer than feature_support (3) fellow
    # features among their 32 neighbours (the rule's clean path never runs on a cloud that reads noisy);
    # with it, exactly feature_support's reference on the final labels at the input positions.
    c = _declined_cube()
    off = featdet.detect(c.points)
    on = featdet.detect(c.points, {"declined_support": True})
    assert off.diagnostics["denoising"] == on.diagnostics["denoising"] == "clip"
    support = parse_params({}).feature_support
    assert support == 3
    lone = off.feature & (_support(c.points, off.feature) < support)
    assert lone.any()  # before: unsupported features stay
    np.testing.assert_array_equal(on.feature, supported_features_reference(c.points, off.feature, support))
    assert not (on.feature & ~off.feature).any()  # it only removes
    assert on.feature.sum() == off.feature.sum() - lone.sum()
    np.testing.assert_array_equal(on.boundary, off.boundary)
    np.testing.assert_array_equal(on.saliency, off.saliency)
    assert on.params.alpha_used == off.params.alpha_used  # the share before the ridge band, as documented
    # feature_support=0 turns it off.
    zero = featdet.detect(c.points, {"declined_support": True, "feature_support": 0})
    np.testing.assert_array_equal(zero.labels, featdet.detect(c.points, {"feature_support": 0}).labels)


def test_declined_support_acts_only_where_the_filter_declined_and_the_clip_runs():
    # A noise-free cloud (the rule's own clean path), a noisy one the filter takes, a thin wall the slabs
    # move, the clip asked for (denoise_mode='clip': no filter declined) and the paper preset: unchanged.
    cases = [(synthetic.cube(4000, seed=1).points, {}, None),
             (synthetic.cube(4000, noise=0.01, seed=1).points, {}, "normal_filter"),
             (noise_support.thin_noisy_wall(), {}, "slabs"),
             (_declined_cube().points, {"denoise_mode": "clip"}, "clip"),
             (_declined_cube().points, {"preset": "paper"}, None),
             (_declined_cube().points, {"alpha_mode": "fixed"}, "clip"),  # no auto cut: feature_support's own gate
             # Tiled: the tiles' statistics say which path ran (featdet/tiling/run.py), not the untiled ones.
             (synthetic.two_planes(8000, seed=3, noise=0.003).points, {"tile_points": 2000}, "normal_filter"),
             (noise_support.thin_noisy_wall(), {"tile_points": 4000}, "slabs")]
    for points, extra, path in cases:
        a = featdet.detect(points, {**extra, "declined_support": True}, map_tiles=map)
        b = featdet.detect(points, {**extra, "declined_support": False}, map_tiles=map)
        if path is not None:
            assert a.diagnostics["denoising"] == b.diagnostics["denoising"] == path
        np.testing.assert_array_equal(a.labels, b.labels)


def test_declined_support_in_tiles():
    # featdet/tiling: the rule runs on the whole cloud's labels after the tiles (with ridge_and_face_lines),
    # so a tiled run's labels are its own labels without the option, less their unsupported features.
    c = _declined_cube(8000)
    off = featdet.detect(c.points, {"tile_points": 3000}, map_tiles=map)
    on = featdet.detect(c.points, {"tile_points": 3000, "declined_support": True}, map_tiles=map)
    assert off.diagnostics["denoising"] == on.diagnostics["denoising"] == "clip"
    want = supported_features_reference(c.points, off.feature, 3)
    assert (off.feature & ~want).any()
    np.testing.assert_array_equal(on.feature, want)

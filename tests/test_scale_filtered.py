"""scale_filtered: scale_noise's second scale on a cloud the normal filter made clean, grown by the
input's noise (docs/method.md, thirteenth pass)."""

import numpy as np
import pytest

import featdet
import noise_support
from featdet import synthetic
from featdet.params import PRESETS, parse_params
from featdet.stages import CloudStats, wide_scale_noise


def test_wide_scale_noise_reads_the_input_noise_on_a_filtered_cloud_only_with_the_option():
    on, off = parse_params({}), parse_params({"scale_filtered": False})
    noisy = CloudStats(spacing=1.0, noise=0.4)
    filtered = CloudStats(spacing=1.0, noise=0.0, filtered_from=0.4)
    clean = CloudStats(spacing=1.0, noise=0.0)
    assert wide_scale_noise(on, noisy) == wide_scale_noise(off, noisy) == 0.4
    assert wide_scale_noise(on, filtered) == 0.4 and wide_scale_noise(off, filtered) == 0.0
    assert wide_scale_noise(on, clean) == wide_scale_noise(off, clean) == 0.0
    slabs = CloudStats(spacing=1.0, noise=0.0, filtered_from=0.4, slabs=True)  # the declined walls' slabs
    assert wide_scale_noise(on, slabs) == 0.0
    assert PRESETS["default"]["scale_filtered"] is True and PRESETS["paper"]["scale_filtered"] is False


def test_the_filtered_cloud_gets_the_second_scale(mildly_noisy_cube, shared_runs):
    c, noisy = mildly_noisy_cube
    off = featdet.detect(noisy, {"scale_filtered": False})
    on = shared_runs.detect(noise_support.MILD_CUBE, noisy)
    assert on.diagnostics["denoising"] == off.diagnostics["denoising"] == "normal_filter"
    assert off.params.wide_radius_abs == 0.0  # read as noise-free after the filter: one scale
    noise = on.diagnostics["noise_spacings"] if "noise_spacings" in on.diagnostics else None
    ratio = on.params.wide_radius_abs / on.params.radius_abs
    assert 1.2 < ratio <= 4.0  # 1 + scale_noise x the input's σ̂ / h (σ̂ ≈ 0.3 h)
    if noise is not None:
        assert ratio == pytest.approx(min(1 + on.params.scale_noise * noise, 4.0), rel=0.05)
    # A veto of δ⁰: the cube's edges (90°, salient at both scales) stay found.
    truth = c.feature
    tp_on, tp_off = (np.count_nonzero(d.feature & truth) for d in (on, off))
    assert tp_on >= 0.97 * tp_off


def test_inert_on_clean_and_noisy_unfiltered_clouds(shared_runs):
    c = synthetic.cube(6000, seed=1)
    np.testing.assert_array_equal(featdet.detect(c.points, {"scale_filtered": False}).labels,
                                  shared_runs.detect(noise_support.CLEAN_CUBE, c.points).labels)
    # The clip's noisy path already has the second scale: unchanged.
    noisy = synthetic.cube(6000, seed=1, noise=0.01).points
    a = featdet.detect(noisy, {"scale_filtered": False, "denoise_mode": "clip"})
    b = featdet.detect(noisy, {"denoise_mode": "clip"})
    np.testing.assert_array_equal(a.labels, b.labels)


def test_tiled_second_scale_on_a_filtered_cloud(shared_runs):
    pts = synthetic.two_planes(8_000, seed=3, noise=0.003).points
    untiled = shared_runs.detect(noise_support.TWO_PLANES, pts)
    assert untiled.diagnostics["denoising"] == "normal_filter" and untiled.params.wide_radius_abs > 0
    tiled = shared_runs.detect(noise_support.TWO_PLANES, pts, {"tile_points": 2_000})
    assert tiled.params.wide_radius_abs == pytest.approx(untiled.params.wide_radius_abs, rel=1e-6)
    assert np.mean(tiled.labels == untiled.labels) >= 0.999

"""The accuracy levers: each on tiny hand-checkable inputs, plus end-to-end bars."""

from __future__ import annotations

import numpy as np
import pytest

import featdet
from featdet import synthetic
from featdet.levers.adaptive import (auto_alpha, completed_schedule, density_spacing, estimate_noise,
                              otsu_threshold)
from featdet.levers.denoise import clipped_projection
from featdet.detector import feature_schedule
from featdet.errors import ParameterError
from featdet.metrics import score
from featdet.neighbors import build_tree, knn, radius_neighbors
from featdet.params import PRESETS, parse_params
from featdet.saliency import weight_terms


# ------------------------------------------------------------------ auto alpha (Otsu)


def test_otsu_splits_a_bimodal_sample_between_its_modes():
    rng = np.random.default_rng(0)
    low = rng.normal(1.0, 0.1, 900)
    high = rng.normal(5.0, 0.3, 100)
    t = otsu_threshold(np.abs(np.r_[low, high]))
    assert 1.0 < t < 4.0
    assert (low > t).mean() < 0.01 and (high > t).all()


def test_auto_alpha_on_a_bimodal_saliency_finds_the_high_mode():
    # 90 % of the points near 0, 10 % near 1: alpha must be the share of the high mode.
    rng = np.random.default_rng(1)
    delta = np.r_[np.abs(rng.normal(0.0, 0.02, 9000)), rng.uniform(0.8, 1.2, 1000)]
    alpha, threshold = auto_alpha(delta, factor=1.25)
    assert alpha == pytest.approx(0.1, abs=0.002)
    assert 0.1 < threshold < 0.8


def test_auto_alpha_is_zero_on_a_constant_saliency_and_respects_the_floor():
    assert auto_alpha(np.zeros(100), 1.25) == (0.0, 0.0)
    delta = np.r_[np.zeros(90), np.full(10, 0.5)]
    alpha, threshold = auto_alpha(delta, 1.0, floor=0.6)
    assert alpha == 0.0 and threshold == 0.6


def test_completed_schedule_reaches_alpha_and_matches_the_paper_for_three_rounds():
    assert completed_schedule(1000, 0.08, 3) == feature_schedule(1000, 0.08, 3) == [40, 60, 80]
    assert completed_schedule(1000, 0.08, 1) == [80]
    assert completed_schedule(1000, 0.08, 2) == [40, 80]


def test_fixed_alpha_mode_is_kept():
    c = synthetic.cube(3000, seed=2)
    r = featdet.detect(c.points, {"alpha_mode": "fixed", "alpha": 0.1, "rounds": 1, "min_saliency": 0})
    assert r.feature.sum() == round(0.05 * 3000)  # the paper's schedule: alpha*M/2 in round 1
    assert r.params.alpha_used == 0.1


# ------------------------------------------------------------------ noise and denoising


def _noisy_plane(n=3000, sigma=0.0, seed=0):
    rng = np.random.default_rng(seed)
    xy = rng.random((n, 2))
    return np.c_[xy, rng.normal(0.0, sigma, n) if sigma else np.zeros(n)]


def test_noise_estimate_is_zero_on_a_plane_and_grows_with_noise():
    clean = _noisy_plane()
    idx = knn(clean, 17)
    assert estimate_noise(clean, idx) < 1e-12
    noisy = _noisy_plane(sigma=0.002)
    est = estimate_noise(noisy, knn(noisy, 17))
    assert 0.0008 < est < 0.003  # ~ sigma·sqrt((k-3)/k), with k = 8


def test_clipped_projection_flattens_noise_but_keeps_an_edge():
    # A noisy plane: the projection removes most of the height.
    noisy = _noisy_plane(sigma=0.002, seed=3)
    idx = knn(noisy, 17)
    sig = estimate_noise(noisy, idx)
    out = clipped_projection(noisy, idx, 3 * sig)
    assert np.std(out[:, 2]) < 0.6 * np.std(noisy[:, 2])
    # No point moves by more than the limit.
    assert np.linalg.norm(out - noisy, axis=1).max() <= 3 * sig + 1e-12
    # limit 0: nothing moves.
    assert np.array_equal(clipped_projection(noisy, idx, 0.0), noisy)


def test_clipped_projection_moves_edge_points_by_at_most_the_limit():
    c = synthetic.cube(4000, seed=1)
    idx = knn(c.points, 17)
    out = clipped_projection(c.points, idx, 1e-4)
    # An unclipped projection rounds the edges by ~the k-NN radius; the clip keeps them.
    assert np.linalg.norm(out - c.points, axis=1).max() <= 1e-4 + 1e-12


# ------------------------------------------------------------------ density spacing


def test_density_spacing_is_the_same_for_random_and_regular_sampling():
    g = np.linspace(0, 1, 60)
    grid = np.stack(np.meshgrid(g, g), -1).reshape(-1, 2)
    grid = np.c_[grid, np.zeros(len(grid))]
    rng = np.random.default_rng(0)
    rand = np.c_[rng.random((3600, 2)), np.zeros(3600)]
    h_grid = density_spacing(grid, knn(grid, 17))
    h_rand = density_spacing(rand, knn(rand, 17))
    step = 1 / 59
    assert h_grid == pytest.approx(step, rel=0.15)
    assert h_rand == pytest.approx(1 / 60, rel=0.15)  # sqrt(area / N)
    # whereas the mean nearest-neighbour distance differs by ~2x between the two
    from featdet.neighbors import mean_spacing
    assert mean_spacing(grid) / mean_spacing(rand) > 1.6


# ------------------------------------------------------------------ weight statistic


def test_mean_weight_peaks_on_the_crease_std_beside_it():
    # PCA normals on a sampled cube: on an edge they bisect the faces, so the angle
    # spread (the paper's std) is smaller there than two spacings away, while the
    # mean angle is largest on the edge.
    from featdet.neighbors import mean_spacing
    from featdet.normals import covariance_normals, orient_mst
    c = synthetic.cube(12000, seed=1)
    pts = c.points
    sp = mean_spacing(pts)
    idx = knn(pts, 17)
    nrm = orient_mst(pts, covariance_normals(pts, idx), idx)
    ip, ind = radius_neighbors(pts, 4 * sp)
    rho_std, _ = weight_terms(pts, nrm, ip, ind)
    rho_mean, _ = weight_terms(pts, nrm, ip, ind, "mean")
    srt = np.sort(np.abs(pts), axis=1)
    dist = (0.5 - srt[:, 1]) / sp  # distance to the nearest edge, in spacings
    on = dist < 0.5
    beside = (dist > 2.0) & (dist < 2.5)
    assert rho_mean[on].mean() > rho_mean[beside].mean() + 0.015
    assert rho_std[on].mean() < rho_std[beside].mean()
    with pytest.raises(ValueError, match="unknown weight statistic 'median'"):
        weight_terms(pts, nrm, ip, ind, "median")


# ------------------------------------------------------------------ parameters


def test_levers_are_validated_with_the_common_message():
    with pytest.raises(ParameterError, match="'denoise' parameter must be a number in \\[0, 20\\]"):
        parse_params({"denoise": -1})
    with pytest.raises(ParameterError, match="one of 'fixed', 'auto'"):
        parse_params({"alpha_mode": "guess"})
    with pytest.raises(ParameterError, match="auto_alpha_factor"):
        parse_params({"auto_alpha_factor": 0})
    with pytest.raises(ParameterError, match="one of 'std', 'mean'"):
        parse_params({"weight_statistic": "max"})
    with pytest.raises(ParameterError, match="one of 'nearest', 'density'"):
        parse_params({"spacing_mode": "x"})
    with pytest.raises(ParameterError, match="radius_noise"):
        parse_params({"radius_noise": -0.5})


def test_paper_preset_turns_every_lever_off():
    p = parse_params({"preset": "paper"})
    assert (p.alpha_mode, p.denoise, p.weight_statistic, p.radius_noise, p.spacing_mode) == (
        "fixed", 0.0, "std", 0.0, "nearest")
    assert (p.radius, p.weight, p.rounds, p.alpha, p.boundary_threshold, p.min_saliency) == (
        6.0, "bilateral", 3, 0.08, 0.45, 0.0)
    d = parse_params()
    for name in ("alpha_mode", "denoise", "spacing_mode", "radius", "weight", "rounds", "boundary_threshold"):
        assert getattr(d, name) == PRESETS["default"][name]


def test_every_new_field_has_a_description_and_an_example():
    from featdet.params import DetectParams
    for name in ("alpha_mode", "auto_alpha_factor", "denoise", "weight_statistic", "radius_noise",
                 "spacing_mode"):
        f = DetectParams.model_fields[name]
        assert f.description and f.examples


# ------------------------------------------------------------------ end to end


def test_clean_plane_gives_no_features_with_the_defaults():
    r = featdet.detect(_noisy_plane(4000))
    assert not r.feature.any() and r.params.alpha_used == 0.0


def test_cube_edges_found_with_the_defaults():
    c = synthetic.cube(8000, seed=1)
    r = featdet.detect(c.points)
    s = score(r.labels != 0, c.feature)
    assert s["f1"] >= 0.75, s
    paper = featdet.detect(c.points, {"preset": "paper"})
    assert s["f1"] > score(paper.labels != 0, c.feature)["f1"] + 0.3


def test_noisy_cube_edges_found_and_denoise_helps():
    c = synthetic.cube(8000, seed=1, noise=0.003)
    f_on = score(featdet.detect(c.points).labels != 0, c.feature)["f1"]
    f_off = score(featdet.detect(c.points, {"denoise": 0}).labels != 0, c.feature)["f1"]
    assert f_on >= 0.65 and f_on >= f_off - 0.02


def test_default_reports_what_it_chose():
    c = synthetic.cube(3000, seed=4)
    r = featdet.detect(c.points)
    p = r.params
    assert 0 < p.alpha_used < 0.3 and p.saliency_threshold_abs > 0
    assert p.noise_abs >= 0 and p.radius_abs == pytest.approx(p.radius * p.spacing)
    assert r.feature.sum() == round(p.alpha_used * 3000)
    assert not r.boundary.any()  # boundaries are opt-in by default


def test_radius_noise_grows_the_radius():
    c = synthetic.cube(3000, seed=4, noise=0.003)
    a = featdet.detect(c.points, {"radius_noise": 0.0})
    b = featdet.detect(c.points, {"radius_noise": 2.0})
    assert b.params.radius_abs == pytest.approx(a.params.radius_abs + 2.0 * a.params.noise_abs)


def test_radius_noise_grows_the_radius_at_most_twofold():
    # Noise of several spacings: r + radius_noise * noise would be far over 2 r.
    c = synthetic.cube(3000, seed=4, noise=0.05)
    a = featdet.detect(c.points, {"radius_noise": 0.0})
    b = featdet.detect(c.points, {"radius_noise": 50.0})
    assert a.params.radius_abs + 50.0 * a.params.noise_abs > 2 * a.params.radius_abs
    assert b.params.radius_abs == pytest.approx(2 * a.params.radius_abs)


# ------------------------------------------------------------------ second pass of levers:
# curvature-corrected noise, a second (wider) scale, a noise margin on the cut


def _sphere(n=6000, radius=1.0, sigma=0.0, seed=0):
    rng = np.random.default_rng(seed)
    v = rng.normal(size=(n, 3))
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    r = radius + (rng.normal(0.0, sigma, n) if sigma else 0.0)
    return v * np.atleast_1d(r)[:, None] if sigma else v * radius


def test_two_scale_noise_ignores_curvature_and_keeps_the_noise():
    from featdet.levers.adaptive import estimate_noise_two_scale
    # A noise-free, strongly curved surface: the plane residual is curvature, not noise.
    ball = _sphere(4000, radius=0.2)
    idx = knn(ball, 17)
    plane_est = estimate_noise(ball, idx)
    assert plane_est > 1e-4
    assert estimate_noise_two_scale(ball, idx) < 0.1 * plane_est
    # Pure noise on a plane: both estimates agree (within the spread of R16/R8).
    noisy = _noisy_plane(6000, sigma=0.002, seed=5)
    idx = knn(noisy, 17)
    a, b = estimate_noise(noisy, idx), estimate_noise_two_scale(noisy, idx)
    assert 0.8 * a < b <= a + 1e-12
    # Too few neighbours for the wide scale: falls back to the plane estimate.
    assert estimate_noise_two_scale(noisy, idx[:, :9]) == estimate_noise(noisy, idx[:, :9])


def test_noise_model_changes_only_the_estimate():
    c = synthetic.cube(3000, seed=4, noise=0.003)
    plane = featdet.detect(c.points, {"noise_model": "plane"})
    two = featdet.detect(c.points, {"noise_model": "two_scale"})
    # The input cloud's estimate (the diagnostics'; params.noise_abs is what the noise levers
    # read, the filtered cloud's when denoise_mode='normal_filter' ran).
    a, b = plane.diagnostics["noise_abs"], two.diagnostics["noise_abs"]
    assert a > 0 and b > 0
    assert b <= a


def test_wide_noise_keeps_growing_where_the_two_scale_estimate_saturates():
    from featdet.levers.adaptive import NOISE_WIDE_GAIN, estimate_noise_two_scale, estimate_noise_wide
    # Noise of sigma = 0.5, 1 and 2 spacings on a plane (h = 1/sqrt(n)): the 8/16 estimate
    # gives 0.52, 0.30, 0.17 of sigma (it hardly moves), the 16/32 one 0.82, 0.63, 0.40.
    n = 6000
    h = 1.0 / np.sqrt(n)
    last_two = last_wide = 0.0
    for level in (0.5, 1.0, 2.0):
        noisy = _noisy_plane(n, sigma=level * h, seed=5)
        idx = knn(noisy, 33)
        two = estimate_noise_two_scale(noisy, idx)
        wide = estimate_noise_wide(noisy, idx, density_spacing(noisy, idx))
        assert two < wide <= NOISE_WIDE_GAIN * two and wide < level * h
        if last_two:
            assert wide - last_wide > 2 * (two - last_two)  # grows more than twice as fast
        last_two, last_wide = two, wide
    # Little noise: both see it, the wide estimate a bit more (0.71 and 0.88 of sigma).
    low = _noisy_plane(n, sigma=0.1 * h, seed=5)
    idx = knn(low, 33)
    assert 0.6 * 0.1 * h < estimate_noise_two_scale(low, idx) <= estimate_noise_wide(
        low, idx, density_spacing(low, idx)) < 0.1 * h
    # Too few neighbours for the wide pair: the 8/16 estimate.
    assert estimate_noise_wide(low, idx[:, :17], h) == estimate_noise_two_scale(low, idx[:, :17])


def test_wide_noise_is_zero_below_the_gate():
    from featdet.levers.adaptive import NOISE_GATE, estimate_noise_wide
    ball = _sphere(4000, radius=0.2)  # noise-free and curved: the shape is not noise
    idx = knn(ball, 33)
    assert estimate_noise_wide(ball, idx, density_spacing(ball, idx)) == 0.0
    assert estimate_noise_wide(_noisy_plane(), knn(_noisy_plane(), 33), 0.02) == 0.0
    # The gate reads the 8/16 estimate against the spacing given.
    noisy = _noisy_plane(3000, sigma=0.001, seed=1)
    idx = knn(noisy, 33)
    assert estimate_noise_wide(noisy, idx, 0.01, small=0.99 * NOISE_GATE * 0.01) == 0.0
    assert estimate_noise_wide(noisy, idx, 0.01, small=NOISE_GATE * 0.01) > 0.0


def test_wide_noise_of_a_sample_is_the_full_estimate(monkeypatch):
    import featdet.stages as stages
    c = synthetic.cube(6000, seed=4, noise=0.004)
    full = featdet.detect(c.points).diagnostics["noise_abs"]  # the input's estimate
    monkeypatch.setattr(stages, "NOISE_SAMPLE", 1500)  # every 4th point
    sampled = featdet.detect(c.points).diagnostics["noise_abs"]
    assert full > 0 and sampled == pytest.approx(full, rel=0.05)


def test_wide_noise_model_in_the_detector():
    c = synthetic.cube(3000, seed=4, noise=0.003)
    two = featdet.detect(c.points, {"noise_model": "two_scale"})
    wide = featdet.detect(c.points, {"noise_model": "wide"})
    assert wide.diagnostics["noise_abs"] > two.diagnostics["noise_abs"] > 0  # the input's estimates
    assert featdet.detect(synthetic.cube(3000, seed=4).points).params.noise_abs == 0.0


def test_centroid_projection_wide_equals_the_omega0_projection_at_the_same_radius():
    from featdet.saliency import centroid_projection, centroid_projection_wide
    import featdet.saliency as sal
    c = synthetic.cube(2000, seed=3)
    nrm = featdet.detect(c.points, {"preset": "paper"}).normals
    r = 0.08
    ip, ind = radius_neighbors(c.points, r, sort=False)
    ref = centroid_projection(c.points, nrm, ip, ind)
    np.testing.assert_allclose(centroid_projection_wide(c.points, nrm, r, entries_per_row=40), ref,
                               rtol=1e-9, atol=1e-12)  # one pass
    old = sal.WIDE_CHUNK_ENTRIES, sal.WIDE_SINGLE_ENTRIES
    try:
        sal.WIDE_CHUNK_ENTRIES, sal.WIDE_SINGLE_ENTRIES = 5000, 0  # many chunks
        got = centroid_projection_wide(c.points, nrm, r, entries_per_row=40)
    finally:
        sal.WIDE_CHUNK_ENTRIES, sal.WIDE_SINGLE_ENTRIES = old
    np.testing.assert_allclose(got, ref, rtol=1e-9, atol=1e-12)


def test_multiscale_saliency_keeps_what_is_salient_at_both_scales():
    from featdet.saliency import multiscale_saliency
    # Crease-like: delta grows with r (same delta/r) -> kept; noise-like: delta does
    # not grow -> reduced to delta_wide * r/r2; one scale when r2 <= r.
    d = np.array([0.10, 0.10, 0.10])
    wide = np.array([0.20, 0.10, 0.40])
    out = multiscale_saliency(d, wide, 1.0, 2.0)
    np.testing.assert_allclose(out, [0.10, 0.05, 0.10])
    assert np.array_equal(multiscale_saliency(d, wide, 1.0, 1.0), d)


def test_scale_noise_is_inert_without_noise_and_thins_noise_features():
    clean = synthetic.cube(3000, seed=4)
    a = featdet.detect(clean.points, {"scale_noise": 0.0})
    b = featdet.detect(clean.points, {"scale_noise": 4.8})
    if b.params.noise_abs == 0:
        assert b.params.wide_radius_abs == 0.0 and np.array_equal(a.feature, b.feature)
    # A noisy plane has no edge: the single scale labels a share of the noise, the
    # second scale almost none (defaults otherwise: 1.4 % and 0.2 % of the points).
    # (The clipped projection: the normal filter would leave the plane noise-free.)
    plane = _noisy_plane(8000, sigma=0.004, seed=2)
    one = featdet.detect(plane, {"scale_noise": 0.0, "denoise_mode": "clip"})
    two = featdet.detect(plane, {"scale_noise": 4.8, "denoise_mode": "clip"})
    assert two.params.wide_radius_abs > two.params.radius_abs
    assert one.feature.mean() > 0.005 and two.feature.mean() < 0.5 * one.feature.mean()
    # The saliency reported is the multi-scale one: never above the base scale's.
    base = featdet.detect(plane, {"scale_noise": 0.0, "rounds": 1, "denoise_mode": "clip"})
    assert (two.saliency <= base.saliency + 1e-6).all()


def test_noise_margin_raises_the_auto_cut_by_margin_times_noise():
    c = synthetic.cube(3000, seed=4, noise=0.003)
    a = featdet.detect(c.points, {"noise_margin": 0.0})
    b = featdet.detect(c.points, {"noise_margin": 0.5})
    assert b.params.saliency_threshold_abs == pytest.approx(
        a.params.saliency_threshold_abs + 0.5 * a.params.noise_abs)
    assert b.feature.sum() <= a.feature.sum()
    alpha, t = auto_alpha(np.r_[np.zeros(90), np.ones(10)], 1.0, reference=np.r_[np.zeros(90), np.ones(10)],
                          margin=2.0)
    assert alpha == 0.0 and t > 2.0


def test_noisy_plane_gets_few_features_with_the_defaults():
    # With the plane-residual noise and one scale, Otsu split the noise: 12-19 % of a
    # noisy plane were features. The defaults now stay below 5 %.
    for sigma in (0.002, 0.004):
        r = featdet.detect(_noisy_plane(8000, sigma=sigma, seed=7))
        assert r.feature.mean() < 0.05, (sigma, r.feature.mean())


def test_new_levers_validate_and_the_paper_preset_turns_them_off():
    with pytest.raises(ParameterError, match="one of 'plane', 'two_scale'"):
        parse_params({"noise_model": "mad"})
    with pytest.raises(ParameterError, match="'scale_noise' parameter must be a number in \\[0, 50\\]"):
        parse_params({"scale_noise": -1})
    with pytest.raises(ParameterError, match="noise_margin"):
        parse_params({"noise_margin": 21})
    p = parse_params({"preset": "paper"})
    assert (p.noise_model, p.scale_noise, p.noise_margin) == ("plane", 0.0, 0.0)
    from featdet.params import DetectParams
    for name in ("noise_model", "scale_noise", "noise_margin"):
        f = DetectParams.model_fields[name]
        assert f.description and f.examples


def test_scale_ratio_is_capped():
    from featdet.detector import MAX_SCALE_RATIO
    c = synthetic.cube(2000, seed=4, noise=0.01)
    r = featdet.detect(c.points, {"scale_noise": 50.0, "denoise_mode": "clip"})  # σ̂ of the input
    assert r.params.noise_abs > 0
    assert r.params.wide_radius_abs == pytest.approx(MAX_SCALE_RATIO * r.params.radius_abs)

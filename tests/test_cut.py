"""cut_separation: Otsu's cut moved out of a curvature mode when δ has no edge mode."""

from __future__ import annotations

import numpy as np
import pytest

import featdet
from featdet import synthetic
from featdet.levers.adaptive import (_var_consumed, class_distance, otsu_threshold, separated_otsu,
                                     separated_otsu_reference, split_separation)


def test_separation_and_distance_by_hand():
    v = np.array([0.0, 0.0, 1.0, 1.0])
    assert split_separation(v, 0.5) == pytest.approx(1.0)
    assert class_distance(v, 0.5) == float("inf")
    assert split_separation(v, 2.0) == 0.0 and class_distance(v, 2.0) == 0.0
    v = np.array([0.0, 1.0, 2.0, 3.0])  # var 1.25; split at 1.5: gap 2, w 1/2 -> 0.8
    assert split_separation(v, 1.5) == pytest.approx(0.25 * 4 / 1.25)
    assert class_distance(v, 1.5) == pytest.approx(2 / 0.5)


def test_a_bimodal_sample_keeps_otsu_and_a_tail_moves_it():
    rng = np.random.default_rng(0)
    faces = np.abs(rng.normal(0.0, 0.02, 9000))
    edges = rng.normal(0.3, 0.03, 1000)
    bimodal = np.r_[faces, edges]
    assert separated_otsu(bimodal, 0.7) == otsu_threshold(bimodal)
    # A curvature mode (log-normal) with a few edges far above: plain Otsu cuts the
    # curvature tail, the rule finds the edges.
    curved = np.r_[rng.lognormal(np.log(0.06), 0.5, 9800), rng.normal(0.2, 0.02, 200)]
    plain, moved = otsu_threshold(curved), separated_otsu(curved, 0.7)
    assert (curved > plain).mean() > 0.15  # 2 % edges, ~20 % labelled
    assert moved > plain and abs((curved > moved).mean() - 0.02) < 0.005
    assert separated_otsu(curved, 0.0) == plain  # 0 = off


def _samples():
    """Samples for the lean Otsu against its reference: modes, tails, ties and duplicates."""
    rng = np.random.default_rng(7)
    faces, edges = np.abs(rng.normal(0.0, 0.02, 9000)), rng.normal(0.3, 0.03, 1000)
    curved = np.r_[rng.lognormal(np.log(0.06), 0.5, 9800), rng.normal(0.2, 0.02, 200)]
    yield "bimodal", np.r_[faces, edges]
    yield "curved", curved  # resplits the tail
    yield "lognormal", rng.lognormal(0.0, 1.0, 20_001)
    yield "exponential", rng.exponential(1.0, 50_000)
    yield "rounded", np.round(curved, 2)  # many duplicates, ties at the bin centres
    yield "integers", rng.integers(0, 4, 10_000).astype(float)  # few values: ties at every cut
    yield "mostly zero", np.r_[np.zeros(9_000), rng.exponential(1.0, 1_000)]
    yield "two values", np.r_[np.zeros(50), np.ones(50)]
    yield "constant", np.full(1000, 0.25)
    yield "zeros", np.zeros(100)
    yield "single", np.array([0.5])
    yield "pair", np.array([0.1, 0.2])
    yield "empty", np.zeros(0)
    yield "large", np.r_[rng.lognormal(np.log(0.05), 0.6, 700_000), np.round(rng.normal(0.4, 0.05, 13_000), 3)]


@pytest.mark.parametrize("min_separation", [0.0, 0.5, 0.7, 0.95])
@pytest.mark.parametrize("max_resplits", [1, 2, 4])
def test_lean_otsu_equals_its_reference(min_separation, max_resplits):
    for name, values in _samples():
        ref = separated_otsu_reference(values, min_separation, max_resplits)
        before = values.copy()
        assert separated_otsu(values, min_separation, max_resplits) == ref, name
        assert np.array_equal(values, before), name  # left as given
        assert separated_otsu(np.repeat(values, 2)[::2], min_separation, max_resplits) == ref, name  # strided
        assert separated_otsu(values.astype(np.float32), min_separation, max_resplits) == \
            separated_otsu_reference(values.astype(np.float32), min_separation, max_resplits), name


def test_the_resplits_are_taken_on_the_samples():
    # The lean loop's every branch is compared above: an immediate valley, a resplit, the floor.
    moved = [separated_otsu_reference(v, 0.7) != otsu_threshold(v) for _, v in _samples() if v.size]
    assert any(moved) and not all(moved)


@pytest.mark.parametrize("n", [1, 2, 7, 8, 9, 127, 128, 129, 1000, 4097, 65_537, 1_000_003])
def test_var_in_place_is_numpy_var(n):
    rng = np.random.default_rng(n)
    for x in (rng.lognormal(0.0, 1.0, n), np.round(rng.normal(5.0, 2.0, n), 1), np.full(n, 0.1)):
        assert _var_consumed(x.copy()) == x.var()


@pytest.mark.parametrize("radius,height", [(0.03, 3.0), (0.2, 6.0)])
def test_a_cylinder_with_few_edges_is_not_over_labelled(radius, height):
    # Thin: the side's curvature makes a mode of δ that plain Otsu splits (40 % labelled
    # against 0.7 % edge points). Stout: the rims are a small, clearly separate class,
    # which the rule must leave alone.
    c = synthetic.cylinder(20000, seed=0, radius=radius, height=height)
    det = featdet.detect(c.points)
    share = float(np.count_nonzero(det.labels)) / c.points.shape[0]
    assert share < 2 * c.feature.mean()
    assert featdet.score(det.labels != 0, c.feature)["f1"] > 0.6
    plain = featdet.detect(c.points, {"cut_separation": 0.0})
    if radius < 0.1:
        # What the rule fixes (smooth_residual and crease_faces off: each drops the smooth side
        # by itself too).
        alone = featdet.detect(c.points, {"cut_separation": 0.0, "smooth_residual": 0.0, "crease_faces": False})
        assert np.count_nonzero(alone.labels) / c.points.shape[0] > 0.3
        assert np.count_nonzero(plain.labels) / c.points.shape[0] < 2 * c.feature.mean()
    else:
        assert np.array_equal(plain.labels, det.labels)


def test_paper_preset_has_plain_otsu_off():
    assert featdet.parse_params({"preset": "paper"}).cut_separation == 0.0


def test_the_rule_is_off_on_a_noisy_cloud():
    # Noise alone makes δ unimodal: the edge-mode test would read it as curvature.
    c = synthetic.cube(6000, seed=0, noise=0.004)
    det = featdet.detect(c.points)
    # Read as noisy (the input's estimate; the normal filter then leaves it clean, and a
    # filtered cloud keeps the rule off too: CloudStats.filtered_from).
    assert det.diagnostics["noise_abs"] > 0
    plain = featdet.detect(c.points, {"cut_separation": 0.0})
    assert np.array_equal(det.labels, plain.labels)
    clip = {"denoise_mode": "clip"}
    assert featdet.detect(c.points, clip).params.noise_abs > 0
    assert np.array_equal(featdet.detect(c.points, clip).labels,
                          featdet.detect(c.points, {**clip, "cut_separation": 0.0}).labels)

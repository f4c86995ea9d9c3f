"""End-to-end behaviour of featdet.detect on shapes with analytic ground truth."""

import numpy as np
import pytest

import featdet
from featdet import synthetic
from featdet.detector import feature_schedule
from featdet.errors import CloudFormatError, CloudTooSmallError, ParameterError
from featdet.metrics import score

N = 12000


@pytest.fixture(scope="module")
def cube():
    return synthetic.cube(N, seed=1)


@pytest.fixture(scope="module")
def cube_result(cube):
    return featdet.detect(cube.points)


def test_schedule_takes_half_then_quarters():
    assert feature_schedule(1000, 0.08, 3) == [40, 60, 80]
    assert feature_schedule(1000, 0.08, 1) == [40]
    assert feature_schedule(1000, 0.08, 5)[-1] == 80


def test_paper_preset_takes_exactly_alpha_m_features():
    c = synthetic.cube(3000, seed=2)
    r = featdet.detect(c.points, {"preset": "paper", "boundary_threshold": 1.0})
    assert r.feature.sum() == round(0.08 * 3000)


def test_plane_has_no_features_and_no_inner_boundary():
    c = synthetic.plane(N, seed=3)
    r = featdet.detect(c.points)
    assert not r.feature.any()
    # The square's own rim is a real border; nothing farther in than r_b is boundary.
    rb = 2 * r.params.radius_abs
    inner = (np.abs(c.points[:, :2]) < 0.5 - rb).all(axis=1)
    assert not r.boundary[inner].any()


def test_cube_edges_and_corners_are_found(cube, cube_result):
    # Bar: covariance analysis, the classical baseline, reaches F1 ≈ 0.4 on CAD edges
    # (PCEDNet's tables); a clean cube is the easiest CAD shape there is.
    s = score(cube_result.labels != 0, cube.feature)
    assert s["f1"] >= 0.7, s
    # The corners' points within the defaults' band (crease_band) of an edge: crease_corners gives a
    # corner the band width of its edges, so the rest of the 0.03-box around a vertex (up to 1.4
    # spacings from both edges) is no longer a blob of features.
    corners = (np.abs(np.abs(cube.points) - 0.5) < 0.03).all(axis=1)
    edge = 0.5 - np.sort(np.abs(cube.points), axis=1)[:, 1]
    on_band = corners & (edge <= cube_result.params.crease_band * cube_result.params.spacing)
    assert on_band.sum() >= 10
    assert (cube_result.labels[on_band] != 0).mean() > 0.8


def test_small_noise_leaves_the_cube_result_close(cube, cube_result):
    noisy = synthetic.cube(N, seed=1, noise=0.003)
    r = featdet.detect(noisy.points)
    clean_f1 = score(cube_result.labels != 0, cube.feature)["f1"]
    noisy_f1 = score(r.labels != 0, noisy.feature)["f1"]
    assert noisy_f1 >= clean_f1 - 0.15


def test_boundaries_are_off_by_default_and_found_when_asked():
    # No labelled set counts rims as edges, so the defaults leave them out (docs/method.md);
    # boundary_threshold at the paper's 0.45 turns the tensor stage on.
    d = synthetic.disk(N, seed=4)
    assert featdet.detect(d.points).params.boundary_threshold == 1.0
    assert not featdet.detect(d.points).boundary.any()
    assert featdet.detect(d.points, {"preset": "paper"}).boundary.any()


def test_open_disk_rim_is_boundary():
    d = synthetic.disk(N, seed=4)
    r = featdet.detect(d.points, {"boundary_threshold": 0.45})
    radius = np.linalg.norm(d.points[:, :2], axis=1)
    rim = radius > 0.5 - 0.5 * d.spacing
    # B ≈ 0.5 on a straight rim and fluctuates with random sampling, so at the paper's
    # 0.45 about 2/3 of the outermost points pass; the band found is the rim band.
    assert r.boundary[rim].mean() > 0.6
    assert score(r.boundary, d.boundary)["f1"] > 0.55
    assert not r.boundary[radius < 0.5 - r.params.boundary_radius_abs].any()
    assert not r.feature.any()  # a flat disk has no features


def test_outputs_are_complete_and_consistent(cube, cube_result):
    r = cube_result
    n = len(cube.points)
    assert r.labels.dtype == np.uint8 and r.labels.shape == (n,)
    assert set(np.unique(r.labels)) <= {0, 1, 2}
    assert r.saliency.dtype == np.float32 and r.boundary_score.dtype == np.float32
    assert np.allclose(np.linalg.norm(r.normals, axis=1), 1)
    assert r.normals_estimated
    assert r.counts["points"] == n
    assert {"order", "spacing", "neighbours", "normals", "weights", "round_1", "boundary"} <= set(r.timings)


def test_detect_is_deterministic(cube):
    a = featdet.detect(cube.points[:4000])
    b = featdet.detect(cube.points[:4000])
    assert np.array_equal(a.labels, b.labels) and np.array_equal(a.saliency, b.saliency)


def test_splitting_implementations_give_the_same_detection():
    c = synthetic.cube(1500, seed=5)
    fast = featdet.detect(c.points, {"splitting": "sweep"})
    slow = featdet.detect(c.points, {"splitting": "naive"})
    assert (fast.labels != slow.labels).mean() < 0.005


def test_input_normals(cube):
    r = featdet.detect(cube.points[:3000], {"normals": "input"}, normals=cube.normals[:3000])
    assert not r.normals_estimated
    with pytest.raises(ParameterError, match="no normals"):
        featdet.detect(cube.points[:3000], {"normals": "input"})


def test_progress_reports_advance_to_one(cube):
    seen = []
    featdet.detect(cube.points[:3000], progress=lambda stage, f: seen.append((stage, f)))
    fractions = [f for _, f in seen]
    assert fractions == sorted(fractions) and fractions[-1] == 1.0


@pytest.mark.parametrize(
    "points, error, fragment",
    [
        (np.zeros((5, 3)), CloudTooSmallError, "at least 10"),
        (np.zeros((20, 2)), CloudFormatError, "shape (N, 3)"),
        (np.r_[np.random.default_rng(0).random((20, 3)), [[np.nan, 0, 0]]], CloudFormatError, "NaN"),
        (np.ones((50, 3)), CloudFormatError, "degenerate"),
        (np.r_[np.random.default_rng(0).random((20, 3)), [[0, 0, 1e300]]], CloudFormatError, "beyond"),
    ],
)
def test_bad_clouds_are_refused_clearly(points, error, fragment):
    with pytest.raises(error, match=fragment.replace("(", r"\(").replace(")", r"\)")):
        featdet.detect(points)


def test_collinear_cloud_does_not_crash():
    pts = np.c_[np.linspace(0, 1, 200), np.zeros(200), np.zeros(200)]
    r = featdet.detect(pts)
    assert r.labels.shape == (200,)


def test_statistics_passed_in_give_the_same_detection(cube, cube_result):
    import dataclasses

    from featdet.detector import cloud_stats
    from featdet.params import parse_params

    params = parse_params(None)
    stats = cloud_stats(cube.points, params)
    assert stats.spacing == cube_result.params.spacing and stats.noise == cube_result.params.noise_abs
    again = featdet.detect(cube.points, params, stats)
    assert np.array_equal(again.feature, cube_result.feature)
    assert np.array_equal(again.saliency, cube_result.saliency)
    # The auto cut passed in is used as given: the detection's own cut gives its labels,
    # a higher one fewer features.
    cut = cube_result.params.saliency_threshold_abs
    same = featdet.detect(cube.points, params, dataclasses.replace(stats, cut=cut))
    assert np.array_equal(same.feature, cube_result.feature)
    higher = featdet.detect(cube.points, params, dataclasses.replace(stats, cut=2 * cut))
    assert higher.params.saliency_threshold_abs == 2 * cut
    assert 0 < higher.feature.sum() < cube_result.feature.sum()


def test_statistics_of_a_whole_cloud_serve_a_part(cube):
    from featdet.detector import cloud_stats

    stats = cloud_stats(cube.points)
    part = cube.points[cube.points[:, 0] < 0.5]
    result = featdet.detect(part, None, stats)
    assert result.params.spacing == stats.spacing
    assert result.feature.shape == (part.shape[0],) and result.feature.any()

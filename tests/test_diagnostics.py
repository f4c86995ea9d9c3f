"""The diagnostics block of every result: figures and plain-words warnings."""

from __future__ import annotations

import numpy as np

import featdet
from featdet import synthetic
from featdet.diagnostics import MAX_PLAUSIBLE_SHARE, diagnose, spacing_variation
from featdet.levers.denoise import SEPARABLE_SCATTER


def _warnings(**kw):
    base = dict(n_points=1000, labelled=80, spacing=1.0, noise=0.0, variation=1.2, wall_share=0.0)
    return diagnose(**{**base, **kw})["warnings"]


def test_a_plausible_result_has_no_warning():
    d = diagnose(n_points=1000, labelled=80, spacing=2.0, noise=0.2, variation=1.2, wall_share=0.1)
    assert d == {"noise_spacings": 0.1, "noise_abs": 0.2, "spacing": 2.0, "spacing_variation": 1.2,
                 "thin_wall_share": 0.1, "labelled_share": 0.08, "denoising": None,
                 "filtered_noise_spacings": None, "normal_scatter": None, "tangential_noise_spacings": None,
                 "warnings": []}


def test_each_implausible_figure_gets_its_warning():
    (w,) = _warnings(labelled=0)
    assert w.startswith("No point was labelled")
    (w,) = _warnings(labelled=int(1000 * (MAX_PLAUSIBLE_SHARE + 0.05)))
    assert "35 % of the points are labelled" in w and "over-labelled" in w
    (w,) = _warnings(noise=0.7)
    assert "noise (0.70 spacings)" in w
    (w,) = _warnings(variation=3.0)
    assert "varies 3.0x" in w
    assert len(_warnings(labelled=0, noise=0.7, variation=3.0)) == 3
    (w,) = _warnings(denoising="clip", filter_declined=True)
    assert w.startswith("The normal filter declined")


def test_noise_not_estimated_is_null_not_zero():
    d = diagnose(n_points=10, labelled=1, spacing=1.0, noise=None, variation=None, wall_share=None)
    assert d["noise_spacings"] is None and d["noise_abs"] is None and d["warnings"] == []


def test_spacing_variation_of_even_and_graded_samplings():
    rng = np.random.default_rng(0)
    assert spacing_variation(np.ones(100)) == 1.0
    assert spacing_variation(None) is None
    assert spacing_variation(rng.uniform(1.0, 4.0, 1000)) > 2.0


def test_detect_reports_diagnostics():
    cube = synthetic.cube(4000, seed=0)
    d = featdet.detect(cube.points).diagnostics
    assert d["noise_spacings"] == 0.0 and d["warnings"] == []
    assert 0.05 < d["labelled_share"] < 0.3 and 1.0 <= d["spacing_variation"] < 2.0
    # A clean plane has no edge: nothing is labelled, and the user is told.
    flat = featdet.detect(synthetic.plane(3000, seed=0).points).diagnostics
    assert flat["labelled_share"] == 0.0 and flat["warnings"][0].startswith("No point was labelled")
    # Noise of about a spacing is reported as such.
    noisy = synthetic.plane(3000, seed=0, noise=0.02)
    d = featdet.detect(noisy.points).diagnostics
    assert d["noise_spacings"] > 0.5 and any("close to the point spacing" in w for w in d["warnings"])
    # The paper's method estimates no noise: the block says so instead of reporting 0.
    paper = featdet.detect(cube.points, {"preset": "paper"}).diagnostics
    assert paper["noise_spacings"] is None and paper["thin_wall_share"] is None
    assert paper["denoising"] is None and d["denoising"] is not None  # the noisy plane was denoised
    assert featdet.detect(cube.points).diagnostics["denoising"] is None  # clean: nothing to denoise


def test_diagnostics_say_whether_the_normal_filter_ran():
    c = synthetic.two_planes(4000, seed=3, noise=0.003)  # σ ≈ 0.35 spacings: the filter takes it
    d = featdet.detect(c.points).diagnostics
    assert d["denoising"] == "normal_filter" and d["filtered_noise_spacings"] is not None
    assert d["filtered_noise_spacings"] < d["noise_spacings"]
    assert 0 < d["normal_scatter"] <= SEPARABLE_SCATTER  # the gate's value, which let it run
    assert not any("declined" in w for w in d["warnings"])
    # Asked to clip: clipped, no filter, no warning about a declined filter.
    d = featdet.detect(c.points, {"denoise_mode": "clip"}).diagnostics
    assert d["denoising"] == "clip" and d["filtered_noise_spacings"] is None and d["normal_scatter"] is None
    assert not any("declined" in w for w in d["warnings"])
    # Normals too noisy for the filter's gate (noise ~1 spacing): it declines, and says so.
    d = featdet.detect(synthetic.cube(4000, seed=5, noise=0.02).points).diagnostics  # as test_denoise_filter
    assert d["denoising"] == "clip" and any(w.startswith("The normal filter declined") for w in d["warnings"])
    assert d["normal_scatter"] > SEPARABLE_SCATTER


def test_cli_prints_the_warnings_on_stderr(tmp_path, capsys):
    from featdet.cli import main
    from featdet.io import write_cloud_ply

    path = tmp_path / "plane.ply"
    write_cloud_ply(path, synthetic.plane(3000, seed=0).to_cloud())
    assert main(["detect", str(path)]) == 0
    err = capsys.readouterr().err
    assert "featdet: warning: No point was labelled." in err

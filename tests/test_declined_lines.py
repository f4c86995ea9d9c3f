"""``declined_lines``: on a noisy cloud the normal filter declines and the whole-region slabs decline
too (the clipped projection denoises it), ``face_edges``' rule with the face-pair lines of the slabs'
surfaces (docs/method.md, fourteenth pass)."""

from __future__ import annotations

import numpy as np
import pytest

import featdet
import noise_support
from featdet import synthetic
from featdet.errors import ParameterError
from featdet.levers.facelines import face_pair_distances
from featdet.levers.slabs import slab_projected
from featdet.metrics import score
from featdet.neighbors import knn
from featdet.params import PRESETS, parse_params
from featdet.stages import cloud_stats, declined_slabs


def _declined_cube():
    """A 4,000-point cube at 2 % noise (isotropic): its normals scatter past the filter's gate, its
    slab sides hold no 25 % of the points, so the clip denoises it."""
    return synthetic.cube(4000, noise=0.02, seed=1)


def test_declined_lines_option():
    assert PRESETS["default"]["declined_lines"] is True and PRESETS["paper"]["declined_lines"] is False
    assert parse_params({}).declined_lines is True
    assert parse_params({"preset": "paper"}).declined_lines is False
    assert parse_params({"declined_lines": False}).declined_lines is False
    with pytest.raises(ParameterError):
        parse_params({"declined_lines": "sometimes"})


def test_the_clipped_cloud_gets_the_slab_surfaces_lines():
    c = _declined_cube()
    params = parse_params({})
    stats = cloud_stats(c.points, params)
    rows = knn(c.points, params.k_normals + 1)
    moved, lines, null = declined_slabs(c.points, rows, params, stats)
    assert null is not None and null.dtype == bool  # declined_cut='faces' (tests/test_declined_cut.py)
    assert moved is None  # the slabs decline: the clip runs
    # The lines are the slab surfaces' face-pair distances, as face_lines computes them on a moved cloud.
    _, info = slab_projected(c.points, rows, stats.noise, params.denoise * stats.noise)
    want = face_pair_distances(c.points, info["face"], rows, info["centroids"], info["frames"], info["coefs"])
    np.testing.assert_array_equal(lines.distance, want)
    assert lines.noise == info["noise"] and 0 < lines.tangential <= lines.noise
    # Without the option: no lines where the clip runs.
    assert declined_slabs(c.points, rows, parse_params({"declined_lines": False}), stats)[1] is None


def test_declined_lines_label_the_cubes_missed_edges(shared_runs):
    c = _declined_cube()
    on = shared_runs.detect(noise_support.DECLINED_CUBE_4K, c.points)
    off = featdet.detect(c.points, {"declined_lines": False})
    assert on.diagnostics["denoising"] == off.diagnostics["denoising"] == "clip"
    # Isotropic noise: the tangential rule applies, and the in-plane noise is reported.
    assert on.diagnostics["tangential_noise_spacings"] > 0
    assert off.diagnostics["tangential_noise_spacings"] is None
    f_on, f_off = (score(d.labels != 0, c.feature) for d in (on, off))
    # The lines add edge points the cut missed (recall), and F1 rises (measured: 0.441 -> 0.535).
    assert f_on["recall"] > f_off["recall"] + 0.1 and f_on["f1"] > f_off["f1"] + 0.05
    added = (on.labels != 0) & (off.labels == 0)
    assert added.sum() > 50
    # The added points lie near the cube's edges (the truth band), most of them on it.
    assert np.mean(c.feature[added]) > 0.5
    # The saliency is the clip's: the option only adds labels. The ridge band runs first (it thins
    # the cut's band alone), so the lines can only add points to what it kept.
    np.testing.assert_array_equal(on.saliency, off.saliency)
    assert not (off.feature & ~on.feature).any()


def test_alpha_used_is_the_share_before_the_ridge_band_on_every_path(monkeypatch, shared_runs):
    # alpha_used: the α aimed at, as the label rules before the ridge band leave it (the lines'
    # labels included, the band's thinning not), whichever order the two run in: the clip with the
    # lines (band, then lines) and the filtered cloud (lines, then band). Read against runs whose
    # band keeps every feature (the same path: the band decides no denoising).
    from featdet import stages
    real_band = stages.thinned_band
    cases = [(noise_support.DECLINED_CUBE_4K, _declined_cube().points, "clip"),
             (noise_support.FILTERED_CUBE_4K, synthetic.cube(4000, noise=0.01, seed=1).points, "normal_filter")]
    for name, points, path in cases:
        banded = shared_runs.detect(name, points)  # before the band is patched out
        monkeypatch.setattr(stages, "thinned_band", lambda points, normals, feature, *args: feature)
        plain = featdet.detect(points)  # no band: the labels are the share itself
        monkeypatch.setattr(stages, "thinned_band", real_band)
        assert banded.diagnostics["denoising"] == plain.diagnostics["denoising"] == path
        assert banded.params.alpha_used == plain.params.alpha_used
        assert plain.params.alpha_used == np.count_nonzero(plain.feature) / plain.feature.size
        assert banded.params.alpha_used >= np.count_nonzero(banded.feature) / banded.feature.size  # thinned


def test_the_clip_path_finds_the_lines_rule_once(monkeypatch):
    """On the clip path (the band, then the lines) face_edges' rule is found once and applied twice: to
    the labels before the band (for alpha_used) and to the banded labels, which it leaves as
    featdet.stages.face_edge_labels of them would."""
    from featdet import stages

    rules, applied, banded = [], [], []
    real_rule, real_band, real_applied = stages.face_edge_rule, stages.thinned_band, stages.applied_face_edges
    monkeypatch.setattr(stages, "face_edge_rule", lambda *a: rules.append(a) or real_rule(*a))
    monkeypatch.setattr(stages, "thinned_band", lambda *a: banded.append(real_band(*a)) or banded[-1])
    monkeypatch.setattr(stages, "applied_face_edges",
                        lambda f, rule, r: applied.append((rule, real_applied(f, rule, r))) or applied[-1][1])
    det = featdet.detect(_declined_cube().points)
    assert det.diagnostics["denoising"] == "clip" and len(rules) == 1 and len(applied) == 2
    assert applied[0][0] is applied[1][0] and applied[0][0][1].any()  # one rule, its union applied
    lines, resolved = rules[0]
    monkeypatch.undo()
    fresh, _ = stages.face_edge_labels(banded[0], lines, resolved)
    np.testing.assert_array_equal(applied[1][1][0], fresh)
    assert applied[0][1][1].alpha_used == det.params.alpha_used  # the share before the band


def test_no_surface_no_lines_untiled_and_tiled():
    # A noisy blob: the filter declines, and the slabs' fit finds no surface at all. Neither run
    # builds lines from zero faces (no in-plane noise reported), untiled as in tiles.
    pts = np.random.default_rng(0).normal(0.0, 1.0, (2000, 3))
    params = parse_params({})
    stats = cloud_stats(pts, params)
    rows = knn(pts, params.k_normals + 1)
    assert stats.noise > 0 and slab_projected(pts, rows, stats.noise, params.denoise * stats.noise)[1]["faces"] == 0
    assert declined_slabs(pts, rows, params, stats) == (None, None, None)
    untiled = featdet.detect(pts)
    tiled = featdet.detect(pts, {"tile_points": 1000}, map_tiles=map)
    for d in (untiled, tiled):
        assert d.diagnostics["denoising"] == "clip" and d.diagnostics["tangential_noise_spacings"] is None


def test_declined_lines_act_only_where_the_clip_runs_after_the_slabs(shared_runs):
    # A noise-free cloud (never denoised), a noisy one the filter takes, and the clip without the slabs'
    # fit (declined_walls='off') or without face_edges: identical labels with the option on and off.
    # A thin noisy wall the slabs move (its lines are the moved cloud's, declined_walls') too.
    wall = noise_support.thin_noisy_wall()
    # The defaults' runs of the cubes are shared_runs' (the slab-moved wall's is not shared:
    # tests/test_declined_cut.py's note on it).
    cases = [(noise_support.CUBE_4K, synthetic.cube(4000, seed=1).points, {}, None),
             (noise_support.FILTERED_CUBE_4K, synthetic.cube(4000, noise=0.01, seed=1).points, {}, "normal_filter"),
             (None, wall, {}, "slabs"),
             (None, _declined_cube().points, {"declined_walls": "off"}, "clip"),
             (None, _declined_cube().points, {"face_edges": "off"}, "clip"),
             (None, _declined_cube().points, {"preset": "paper"}, None)]
    for name, points, extra, path in cases:
        on = {**extra, "declined_lines": True}
        a = shared_runs.detect(name, points, on) if name else featdet.detect(points, on)
        b = featdet.detect(points, {**extra, "declined_lines": False})
        if path is not None:
            assert a.diagnostics["denoising"] == b.diagnostics["denoising"] == path
        np.testing.assert_array_equal(a.labels, b.labels)


def test_declined_lines_in_tiles():
    # featdet/tiling: the slab tiles' face-pair distances (their cores) where the gate declines, then the
    # detection tiles clip; the labels as the untiled run's but near the tiles' cuts of the surfaces.
    c = synthetic.cube(8000, noise=0.02, seed=1)
    untiled = featdet.detect(c.points)
    tiled = featdet.detect(c.points, {"tile_points": 3000}, map_tiles=map)
    tiled_off = featdet.detect(c.points, {"tile_points": 3000, "declined_lines": False}, map_tiles=map)
    assert untiled.diagnostics["denoising"] == tiled.diagnostics["denoising"] == "clip"
    assert tiled.feature.sum() > tiled_off.feature.sum()  # the lines added points in tiles too
    assert not (tiled_off.feature & ~tiled.feature).any()  # the ridge band first: the lines only add
    assert np.mean(tiled.labels == untiled.labels) >= 0.97
    f1 = [score(d.labels != 0, c.feature)["f1"] for d in (untiled, tiled, tiled_off)]
    assert abs(f1[1] - f1[0]) < 0.03 and f1[1] > f1[2]
    assert tiled.diagnostics["tangential_noise_spacings"] == pytest.approx(
        untiled.diagnostics["tangential_noise_spacings"], rel=0.05)


# F1 measured 2026-12-25 (docs/method.md, fourteenth pass): declined_lines off → on, untiled.
CLIPPED_PARTS = {"prusa_fan-shroud": (0.412, 0.531), "prusa_z-axis-top": (0.392, 0.495)}


@pytest.mark.parametrize("name", sorted(CLIPPED_PARTS))
def test_declined_lines_on_clipped_cadset_parts(name):
    # Two cadset noisy parts the filter and the slabs decline: the lines add their missed edges, untiled
    # and in tiles (slab cells of 7,500 core points: each tile fits its part of a surface), with the
    # F1 the untiled run's within 0.03 and far above the clip's alone.
    points, truth = noise_support.cadset_noisy(name)
    off = featdet.detect(points, {"declined_lines": False})
    untiled = featdet.detect(points)
    tiled = featdet.detect(points, {"tile_points": 12_000}, map_tiles=map)
    assert off.diagnostics["denoising"] == untiled.diagnostics["denoising"] == tiled.diagnostics["denoising"] == "clip"
    f_off, f_on, f_tiled = (score(d.labels != 0, truth) for d in (off, untiled, tiled))
    # The relations, not the figures (CLIPPED_PARTS: as measured).
    assert f_on["f1"] > f_off["f1"] + 0.05 and f_on["recall"] > f_off["recall"] + 0.1
    assert abs(f_tiled["f1"] - f_on["f1"]) < 0.03 and f_tiled["f1"] > f_off["f1"] + 0.05
    np.testing.assert_array_equal(untiled.saliency, off.saliency)  # only labels are added

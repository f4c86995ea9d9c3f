"""Tiled detection (``tile_points``) gives the labels of the untiled run."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

import featdet
import noise_support
from featdet.errors import ParameterError
from featdet.mesh import fandisk, shared_mesh_path
from featdet.params import parse_params
from featdet.stages import CloudStats, cloud_stats
from featdet.tiling import TileTask, first_halo, kd_cells, run_tile, tile_of

SHARED_DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"


def _same(a, b, labels=True, signs=True):
    """The same detection; ``labels`` False: all but the labels (and the share labelled), which
    :func:`_agree` bounds; ``signs`` False: the normals' lines, not their orientation."""
    if labels:
        assert np.array_equal(a.labels, b.labels), f"{int((a.labels != b.labels).sum())} labels differ"
        assert a.params.alpha_used == b.params.alpha_used
    assert a.params.saliency_threshold_abs == b.params.saliency_threshold_abs
    np.testing.assert_allclose(a.saliency, b.saliency, rtol=1e-6, atol=1e-12)
    np.testing.assert_allclose(a.boundary_score, b.boundary_score, rtol=1e-5, atol=1e-7)
    # Normals: the same lines; the signs of all tiles reconciled into one orientation.
    dots = np.einsum("ij,ij->i", a.normals, b.normals)
    np.testing.assert_allclose(np.abs(dots), 1.0, atol=1e-9)
    agree = float((dots > 0).mean())
    assert not signs or agree > 0.99 or agree < 0.01, agree


def _agree(untiled, tiled, share, signs=True):
    """crease_faces in tiles: each tile grows and fits the faces of its core and halo (a face that
    spans tiles is fitted to each tile's part), so a few labels differ from the untiled run's; all
    else is the same. Returns the share of labels that agree (at least ``share``)."""
    _same(untiled, tiled, labels=False, signs=signs)
    agree = float((untiled.labels == tiled.labels).mean())
    assert agree >= share, agree
    return agree


@pytest.fixture(scope="module")
def big():
    return fandisk(200_000, seed=0).points


def test_tiled_labels_equal_untiled_on_200k(big):
    # Without crease_faces (whose faces each tile fits to its part) every label is the untiled run's.
    params = {"crease_faces": False}
    untiled = featdet.detect(big, params)
    tiled = featdet.detect(big, {"tile_points": 50_000, **params}, map_tiles=map)
    assert tiled.timings["tiles"] > 0  # the tiled path ran
    assert untiled.feature.sum() > 1000
    _same(untiled, tiled)


@pytest.mark.slow
def test_tiled_crease_faces_agree_with_untiled_on_200k(big):
    # crease_faces' codes come from the tiles' faces (of their core and halo): AGREE_200K measured.
    params = {"crease_faces": True}
    untiled = featdet.detect(big, params)
    assert untiled.labels.tolist() != featdet.detect(big, {"crease_faces": False}).labels.tolist()  # it acts here
    _agree(untiled, featdet.detect(big, {"tile_points": 50_000, **params}, map_tiles=map), AGREE_200K)


#: Shares of labels of the tiled run (crease_faces in the tiles) equal to the untiled run's, measured
#: 2026-12-25 (numba; docs/method.md, *crease_faces in tiles*), with a margin: Fandisk 200K in 50K tiles
#: 0.99996; Fandisk 30K in 8K tiles 0.99983, 24K in 8K 0.99933, 20K in 5K 0.99985; cadset clean clouds of
#: 30K in 10K tiles 0.9845-1 over 22 clouds (the three tested: 0.99513, 0.99340, 0.99667).
AGREE_200K = 0.999
AGREE_30K = 0.998
AGREE_CADSET = 0.99


def test_tiled_crease_faces_agree_with_untiled_small(runs):
    pts = fandisk(30_000, seed=2).points
    params = {"crease_faces": True}
    untiled = runs.detect("fandisk 30K seed 2", pts, params)
    assert untiled.labels.tolist() != runs.detect("fandisk 30K seed 2", pts, {"crease_faces": False}).labels.tolist()
    _agree(untiled, featdet.detect(pts, {"tile_points": 8_000, **params}, map_tiles=map), AGREE_30K)


def test_crease_faces_of_one_part_are_the_untiled_labels(runs):
    # The tiled run with one kd cell (its core the whole cloud, no halo): the tile's codes, reduced by
    # the job's rule, are the untiled run's labels bit for bit (one code path for the rule).
    from featdet.tiling import detect_tiled

    pts = fandisk(30_000, seed=2).points
    assert len(kd_cells(pts, 30_000)) == 1
    untiled = runs.detect("fandisk 30K seed 2", pts, {})
    assert untiled.labels.tolist() != runs.detect("fandisk 30K seed 2", pts, {"crease_faces": False}).labels.tolist()
    _same(untiled, detect_tiled(pts, parse_params({"tile_points": 30_000}), map_tiles=map))


CADSET_CLEAN = SHARED_DATA / "cadset" / "clean"


@pytest.mark.parametrize("name", ["abc_00007974_005", "prusa_Einsy-doors", "abc_00000001_000"])
def test_tiled_crease_faces_agree_with_untiled_on_cadset(name):
    path = CADSET_CLEAN / f"{name}.ply"
    if not path.exists():
        pytest.skip(f"{path} absent (the shared cadset data)")
    from featdet.io import read_cloud

    pts = read_cloud(path).points
    untiled = featdet.detect(pts, {})
    # (signs: the tiles' MSTs reconcile into one orientation on Fandisk, not on every CAD part in
    # 10K tiles; no label reads a sign, with or without crease_faces.)
    _agree(untiled, featdet.detect(pts, {"tile_points": 10_000}, map_tiles=map), AGREE_CADSET, signs=False)


def test_the_tiled_job_grows_no_face(monkeypatch):
    # The job's own process applies the rule to the tiles' codes: no whole-cloud face, no 17-NN row.
    from featdet import stages
    from featdet.levers import face_creases
    from featdet.tiling import tile

    pts = fandisk(30_000, seed=2).points
    seen = []
    real = stages.face_line_features
    monkeypatch.setattr(stages, "face_line_features", lambda *a, **k: seen.append(k["code"]) or real(*a, **k))
    tiled = featdet.detect(pts, {"tile_points": 8_000}, map_tiles=map)
    assert len(seen) == 1 and seen[0].dtype == np.uint8 and seen[0].shape == (pts.shape[0],)
    assert (seen[0] & face_creases.CODE_EDGE).any() and (seen[0] & face_creases.CODE_SMOOTH).any()
    grown = []
    monkeypatch.setattr(face_creases, "noise_free_faces", lambda *a, **k: grown.append(a[0].shape[0]))
    monkeypatch.setattr(tile, "face_line_codes", lambda *a, **k: np.zeros(k["query"].size, np.uint8))
    featdet.detect(pts, {"tile_points": 8_000}, map_tiles=map)
    assert grown == []  # the tiles' codes stood in (all 0 here): nothing else grew faces
    assert tiled.feature.sum() > 0


def test_a_tile_certifies_the_rows_its_faces_read():
    # A halo wide enough for the balls and the normals but not for the core's 32-NN rows and their
    # points' 17-NN rows: the faces ask for a wider one (no truncated row is read).
    pts = fandisk(20_000, seed=5).points
    ids, lo, hi = kd_cells(pts, 5_000)[0]
    for faces in (False, True):
        params = parse_params({"tile_points": 5_000, "crease_faces": faces})
        stats = cloud_stats(pts, params)
        tile = tile_of(pts, ids, lo, hi, 4.0 * stats.spacing)
        res = run_tile(TileTask(0, pts[tile.ids], None, tile.core, lo, hi, tile.halo, params, stats))
        if not faces:
            assert res.delta0 is not None and res.face_code is None  # the rest is certified at 4 spacings
        else:
            assert res.delta0 is None and res.needed_halo > tile.halo
            assert first_halo(params, stats) >= 9.0 * stats.spacing
            tile = tile_of(pts, ids, lo, hi, res.needed_halo)
            res = run_tile(TileTask(0, pts[tile.ids], None, tile.core, lo, hi, tile.halo, params, stats))
            assert res.face_code is not None and res.face_code.shape == (int(tile.core.sum()),)


def test_tiled_noisy_cloud_with_every_noise_lever(shared_runs):
    # Denoising moves points, the radius grows with the noise, the second scale is wide:
    # the halo must cover all of them. The normals here scatter past the normal filter's
    # gate (sin 15 degrees), over the whole cloud as over the tiles: both clip.
    # (declined_lines off: the clip alone, exactly the untiled run's; with it, below.)
    # (The cloud and the four runs of tests/test_tiling_stats.py's diagnostics test: shared_runs.)
    pts = fandisk(60_000, seed=1, noise=0.003).points
    params = {"tile_points": 15_000, "declined_lines": False}
    tiled = shared_runs.detect("fandisk 60K seed 1 noise 0.003", pts, params)
    untiled = shared_runs.detect("fandisk 60K seed 1 noise 0.003", pts, {"declined_lines": False})
    assert tiled.params.noise_abs > 0 and tiled.params.wide_radius_abs > 0
    assert "filter" in tiled.timings and "filtered_stats" not in tiled.timings  # the gate declined
    assert "filtered_stats" not in untiled.timings
    assert tiled.diagnostics == untiled.diagnostics and tiled.diagnostics["denoising"] == "clip"  # and say so
    # ...and the ridge band, which reads the whole cloud's points after the tiles, thinned it.
    assert featdet.detect(pts, {"ridge_band": 0.0, "denoise_mode": "clip"}).feature.sum() > untiled.feature.sum()
    _same(untiled, tiled)
    clipped = featdet.detect(pts, {"denoise_mode": "clip", **params}, map_tiles=map)
    assert clipped.labels.tolist() == tiled.labels.tolist()
    # declined_lines (the default): the slab tiles' face-pair lines label after the ridge band, tiled as untiled
    # but where a surface spans slab tiles (each tile fits its part).
    lines_tiled = shared_runs.detect("fandisk 60K seed 1 noise 0.003", pts, {"tile_points": 15_000})
    lines_untiled = shared_runs.detect("fandisk 60K seed 1 noise 0.003", pts)
    assert lines_tiled.feature.sum() > tiled.feature.sum() and lines_untiled.feature.sum() > untiled.feature.sum()
    assert np.mean(lines_tiled.labels == lines_untiled.labels) > 0.98
    _same(lines_untiled, lines_tiled, labels=False)


@pytest.fixture(scope="module")
def filtered_cloud(shared_runs):
    # Noisy enough for the noise levers, not so noisy that the normal filter's gate declines.
    from featdet import synthetic

    pts = synthetic.two_planes(8_000, seed=3, noise=0.003).points
    untiled = shared_runs.detect(noise_support.TWO_PLANES, pts, FILTER_ONLY)
    assert "filtered_stats" in untiled.timings  # the untiled run filtered
    return pts, untiled


# The filter's tiles are exact; the face projection after it is per tile (tested on its own).
FILTER_ONLY = {"denoise_faces": "off"}


def test_tiled_normal_filter_gives_the_untiled_labels(filtered_cloud):
    # featdet.tiling.filter: the whole cloud's sigma_s, sigma_r and gate from the tiles,
    # each tile filtering its core with a halo over the filter's kNN closure, then the
    # filtered cloud's statistics and its tiles' detection: the untiled run's labels.
    pts, untiled = filtered_cloud
    tiled = featdet.detect(pts, {"tile_points": 2_000, **FILTER_ONLY}, map_tiles=map)
    assert {"filter", "filtered_stats", "tiles"} <= set(tiled.timings)
    assert tiled.params.denoise_mode == untiled.params.denoise_mode == "normal_filter"
    assert tiled.diagnostics == untiled.diagnostics  # the filtered cloud's statistics (noise: the input's)
    _same(untiled, tiled)


def test_tiled_normal_filter_with_a_height_reach(filtered_cloud):
    # filter_reach='noise': the tiles' position update reads the untiled run's limit (denoise x
    # the input's noise), so the labels are still the untiled run's.
    pts, _ = filtered_cloud
    params = {"filter_reach": "noise", **FILTER_ONLY}
    untiled = featdet.detect(pts, params)
    tiled = featdet.detect(pts, {**params, "tile_points": 2_000}, map_tiles=map)
    _same(untiled, tiled)


def test_tiled_face_projection_fits_each_tiles_faces(filtered_cloud, shared_runs):
    # denoise_faces: each tile grows and fits the faces of its core and halo (the whole
    # cloud's faces would need its kNN rows in one process), so a face spanning tiles is
    # fitted to each tile's part: the labels agree but for a few points at the cut.
    pts, off = filtered_cloud
    untiled = shared_runs.detect(noise_support.TWO_PLANES, pts)
    assert untiled.params.denoise_faces == "planes"
    assert not np.array_equal(untiled.normals, off.normals)  # the faces moved the points
    tiled = shared_runs.detect(noise_support.TWO_PLANES, pts, {"tile_points": 2_000})
    tiled_off = featdet.detect(pts, {"tile_points": 2_000, "denoise_faces": "off"}, map_tiles=map)
    _same(off, tiled_off)  # without the faces the tiles are exact
    assert np.mean(tiled.labels == untiled.labels) >= 0.999
    assert np.mean(tiled.labels == off.labels) < np.mean(tiled.labels == untiled.labels)  # the faces ran


def test_given_statistics_clip_tiled_or_not(filtered_cloud):
    # Given statistics are used as given (a part of a cloud, with the whole's): the part
    # clips, since the filter's scales and the filtered cloud's statistics would be its own.
    pts, _ = filtered_cloud
    stats = cloud_stats(pts, parse_params({}))
    a = featdet.detect(pts, {}, stats)
    b = featdet.detect(pts, {"tile_points": 2_000}, stats, map_tiles=map)
    assert "filter" not in b.timings and "filtered_stats" not in a.timings
    assert a.params.denoise_mode == b.params.denoise_mode == "clip"
    _same(a, b)


@pytest.mark.slow  # seven spawned pools (statistics, filter, filtered statistics, tiles): ~50 s loaded
def test_tiled_normal_filter_on_the_process_pool(filtered_cloud):
    from featdet.tiling import process_map

    pts, untiled = filtered_cloud
    tiled = featdet.detect(pts, {"tile_points": 3_000, **FILTER_ONLY}, map_tiles=process_map(2))
    assert "filtered_stats" in tiled.timings
    _same(untiled, tiled)


def test_a_filter_tile_certifies_its_hops():
    # A filtered position reads the rows HOPS steps out: a halo narrower than that reach
    # asks for a wider one; the scales' pass (one hop) fits in a narrower halo.
    from featdet.tiling.filter import HOPS, FilterTask, closure, run_filter_tile

    pts = fandisk(20_000, seed=5, noise=0.001).points
    params = parse_params({"tile_points": 5_000})
    spacing = cloud_stats(pts, params).spacing
    ids, lo, hi = kd_cells(pts, 5_000)[0]
    tile = tile_of(pts, ids, lo, hi, 6.0 * spacing)
    one = run_filter_tile(FilterTask(0, pts[tile.ids], tile.core, lo, hi, tile.halo, params, None,
                                     np.flatnonzero(tile.core)[::7]))
    assert one.needed_halo is None and one.kth.size == ids.size and one.differences.size > 0
    full = run_filter_tile(FilterTask(0, pts[tile.ids], tile.core, lo, hi, tile.halo, params, (spacing, 0.1)))
    assert full.points is None and full.needed_halo > tile.halo
    rows = np.array([[0, 1], [1, 2], [2, 3], [3, 4], [4, 4]])
    start = np.array([True, False, False, False, False])
    assert closure(rows, start, 2).tolist() == [True, True, True, False, False]
    assert closure(rows, start, HOPS).all()


def test_tiled_boundaries_and_fixed_alpha():
    pts = fandisk(40_000, seed=2).points
    params = {"boundary_threshold": 0.45, "alpha_mode": "fixed"}
    untiled = featdet.detect(pts, params)
    tiled = featdet.detect(pts, {**params, "tile_points": 8_000}, map_tiles=map)
    assert untiled.boundary.any() or untiled.boundary_score.max() > 0
    _same(untiled, tiled)


def test_tiled_input_normals_allow_the_bilateral_weight():
    c = fandisk(30_000, seed=3)
    untiled_est = featdet.detect(c.points)
    normals = untiled_est.normals  # oriented once, over the whole cloud
    # (crease_faces off: every label exact; its tiles' faces are tested above.)
    params = {"normals": "input", "weight": "bilateral", "crease_faces": False}
    untiled = featdet.detect(c.points, params, normals=normals)
    tiled = featdet.detect(c.points, {**params, "tile_points": 6_000}, normals=normals, map_tiles=map)
    np.testing.assert_allclose(tiled.normals, untiled.normals, atol=1e-12)
    _same(untiled, tiled)


def test_far_outliers_and_a_given_cut():
    rng = np.random.default_rng(4)
    pts = fandisk(20_000, seed=4).points
    pts = np.vstack([pts, pts.mean(axis=0) + rng.normal(scale=2.0, size=(20, 3))])
    off = {"crease_faces": False}  # every label exact (crease_faces' tiles: above)
    untiled = featdet.detect(pts, off)
    tiled = featdet.detect(pts, {"tile_points": 5_000, **off}, map_tiles=map)
    _same(untiled, tiled)
    _agree(featdet.detect(pts), featdet.detect(pts, {"tile_points": 5_000}, map_tiles=map), AGREE_30K)
    # A cut passed in is used as given, tiled or not.
    stats = cloud_stats(pts, parse_params({}))
    cut = 2.0 * untiled.params.saliency_threshold_abs
    given = CloudStats(stats.spacing, stats.noise, cut)
    a = featdet.detect(pts, off, given)
    b = featdet.detect(pts, {"tile_points": 5_000, **off}, given, map_tiles=map)
    assert b.params.saliency_threshold_abs == cut
    assert 0 < b.feature.sum() < untiled.feature.sum()
    _same(a, b)


def test_a_narrow_halo_is_widened_not_wrong():
    pts = fandisk(20_000, seed=5).points
    params = parse_params({"tile_points": 5_000})
    stats = cloud_stats(pts, params)
    ids, lo, hi = kd_cells(pts, 5_000)[0]
    tile = tile_of(pts, ids, lo, hi, 0.5 * stats.spacing)
    res = run_tile(TileTask(0, pts[tile.ids], None, tile.core, lo, hi, tile.halo, params, stats))
    assert res.delta0 is None and res.needed_halo > tile.halo
    assert first_halo(params, stats) > tile.halo


def test_kd_cells_partition_the_cloud():
    pts = fandisk(10_000, seed=6).points
    cells = kd_cells(pts, 1_500)
    ids = np.concatenate([c[0] for c in cells])
    assert np.array_equal(np.sort(ids), np.arange(10_000))
    assert max(c[0].size for c in cells) <= 1_500
    for cid, lo, hi in cells:  # each cell's points lie in its box
        assert np.all(pts[cid] >= lo) and np.all(pts[cid] <= hi)


@pytest.mark.parametrize(
    "params, word",
    [
        ({"tile_points": 500}, "at least"),
        ({"tile_points": 50_000, "rounds": 3}, "rounds=1"),
        ({"tile_points": 50_000, "weight": "bilateral"}, "weight='none'"),
        ({"tile_points": 50_000, "preset": "paper"}, "tile_points"),
    ],
)
def test_tiling_refuses_what_it_cannot_reproduce(params, word):
    with pytest.raises(ParameterError, match="tile_points") as exc:
        parse_params(params)
    assert word in str(exc.value)


def test_small_cloud_is_not_tiled():
    pts = fandisk(5_000, seed=7).points
    r = featdet.detect(pts, {"tile_points": 5_000})
    assert "tiles" not in r.timings


def test_process_pool_in_a_real_script(tmp_path):
    # The default map function: a spawned process pool (the script needs the main guard,
    # as any multiprocessing code with spawn).
    shared_mesh_path("fandisk.obj")  # the script samples it: skipped here when absent
    script = tmp_path / "run.py"
    script.write_text(textwrap.dedent(
        """
        import numpy as np, featdet
        from featdet.mesh import fandisk
        if __name__ == "__main__":
            pts = fandisk(24_000, seed=8).points
            a = featdet.detect(pts)
            b = featdet.detect(pts, {"tile_points": 8_000})
            assert "tiles" in b.timings
            print(int((a.labels != b.labels).sum()), int(a.feature.sum()))
        """
    ))
    env = {**os.environ, "PYTHONPATH": str(Path(featdet.__file__).parents[1])}
    out = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, timeout=600, env=env)
    assert out.returncode == 0, out.stderr[-2000:]
    differ, features = map(int, out.stdout.split())
    # crease_faces' codes from the tiles' faces (through the pool): the measured agreement.
    assert differ <= (1 - AGREE_30K) * 24_000 and features > 100


def test_tiled_ridge_test_reads_the_balls_tile_by_tile(filtered_cloud, monkeypatch):
    # The ridge test of a noisy tiled run asks the balls around its features tile by tile
    # (TiledTree: no grid or KD-tree of the whole cloud) and keeps the untiled run's labels,
    # exactly. Clipped, not filtered: the filtered cloud's noise is 0, where the test is
    # inert (as untiled); no face projection either way (it follows the filter).
    from featdet import _backend
    from featdet.tiling.geometry import TiledTree

    pts, _ = filtered_cloud
    params = {"denoise_mode": "clip", **FILTER_ONLY}
    untiled = featdet.detect(pts, params)
    assert untiled.params.noise_abs > 0
    assert featdet.detect(pts, {**params, "ridge_band": 0.0}).feature.sum() > untiled.feature.sum()  # it thins
    calls = []
    if _backend.use_numba():
        from featdet.kernels import neighbors as kernels

        spied, name = kernels, "radius_parts"
    else:
        spied, name = TiledTree, "ball_parts"
    real = getattr(spied, name)
    monkeypatch.setattr(spied, name, lambda *a, **k: calls.append(1) or real(*a, **k))
    tiled = featdet.detect(pts, {"tile_points": 2_000, **params}, map_tiles=map)
    assert calls  # the balls came tile by tile
    _same(untiled, tiled)


def test_dask_tiles_reserve_memory_where_it_fits():
    # featdet.tiling.maps._placement: which workers a tile task may run on, and its resources.
    from featdet.tiling.maps import _placement

    info = {"a": {"resources": {"MEMORY": 3e9}}, "b": {"resources": {"MEMORY": 2e9}}}
    workers = sorted(info)
    # Declared MEMORY: a tile reserves its need; the job's own worker ("a", holding 2 GB for
    # the job) takes tiles too when the rest of its MEMORY holds one.
    assert _placement(info, workers, 1e9, ("a",), {"a": 2e9}) == (["a", "b"], {"MEMORY": 1e9})
    assert _placement(info, workers, 1.5e9, ("a",), {"a": 2e9}) == (["b"], {"MEMORY": 1.5e9})
    from featdet.errors import FeatdetError, TileMemoryError

    with pytest.raises(TileMemoryError, match="tile_points") as err:
        _placement(info, workers, 2.5e9, ("a",), {"a": 2e9})
    assert isinstance(err.value, FeatdetError) and isinstance(err.value, MemoryError)  # the job's message
    # No reservation (no estimate, or no MEMORY declared): the other workers, unreserved.
    assert _placement(info, workers, None, ("a",), {}) == (["b"], None)
    bare = {"a": {"resources": {}}, "b": {}}
    assert _placement(bare, workers, 1e9, ("a",), {}) == (["b"], None)
    assert _placement(bare, ["a"], 1e9, ("a",), {}) == (["a"], None)  # a one-worker cluster


@pytest.mark.parametrize("params", [{}, {"preset": "paper", "rounds": 1}, {"min_saliency": 0.5},
                                    {"alpha_mode": "fixed", "alpha": 0.3}])
@pytest.mark.parametrize("cut", [None, 0.4])
def test_the_lean_one_round_selection_is_one_round_selection(params, cut):
    # detect_tiled's selection over the whole cloud (featdet.tiling.run.lean_one_round):
    # the labels, saliency and resolved parameters of stages.one_round_selection, with
    # ties (a coarse grid of values) and a NaN.
    import dataclasses

    from featdet.params import parse_params
    from featdet.stages import CloudStats, one_round_selection
    from featdet.tiling.run import lean_one_round

    rng = np.random.default_rng(1)
    delta0 = np.round(rng.random(20_000) ** 3, 3)
    resolved = parse_params(params).resolve(0.01)
    stats = CloudStats(spacing=0.01, noise=0.0, cut=cut)
    for values in (delta0, np.where(np.arange(delta0.size) == 7, np.nan, delta0)):
        want = one_round_selection(values, values, resolved, stats)
        got = lean_one_round(values, resolved, stats)
        np.testing.assert_array_equal(got[0], want[0])
        np.testing.assert_array_equal(got[1], want[1])
        assert dataclasses.asdict(got[2]) == dataclasses.asdict(want[2]) or got[2] == want[2]
        assert 0 < got[0].sum() < values.size


@pytest.mark.parametrize("mode", ["union", "tangential"])
def test_tiled_face_edges_read_each_tiles_faces(filtered_cloud, mode, shared_runs):
    # face_edges in tiles: each filter tile measures its core's distances to its own faces' lines
    # and its share of the two noise figures (σ_n's heights gathered, σ_t's short pairs summed):
    # the labels agree with the untiled run's as the face projection's do, the figures nearly.
    pts, _ = filtered_cloud
    # (The default face_edges, tangential: test_tiled_face_projection_fits_each_tiles_faces's runs.)
    untiled = shared_runs.detect(noise_support.TWO_PLANES, pts, {"face_edges": mode})
    tiled = shared_runs.detect(noise_support.TWO_PLANES, pts, {"face_edges": mode, "tile_points": 2_000})
    tiled_off = shared_runs.detect(noise_support.TWO_PLANES, pts, {"face_edges": "off", "tile_points": 2_000})
    assert tiled.feature.sum() > tiled_off.feature.sum()  # the lines added points (the gate passed)
    assert np.mean(tiled.labels == untiled.labels) >= 0.999
    t_tiled, t_untiled = (d.diagnostics["tangential_noise_spacings"] for d in (tiled, untiled))
    assert t_tiled == pytest.approx(t_untiled, rel=0.02)
    assert tiled_off.diagnostics["tangential_noise_spacings"] is None


# The declined cadset noisy parts whose walls the slabs take (docs/method.md, twelfth and thirteenth
# passes), with the F1 measured 2026-12-25 with the slabs' strips, lines and outline points (untiled;
# tiled at tile_points 10,000 then: 4 slab cells of 7,500, the cells tile_points 12,000 gives since
# SLAB_TILE_PER_POINT 550: docs/method.md's thirteenth-pass table; the clip's, which they leave alone);
# with slab_labels (sixteenth pass, tile_points 12,000) 0.491 / 0.506 and 0.420 / 0.403.
SLAB_PARTS = {"prusa_Einsy-base": (0.491, 0.506, 0.203), "tm_1002_tray_bottom": (0.420, 0.403, 0.052)}


@pytest.mark.parametrize("name", sorted(SLAB_PARTS))
def test_tiled_slabs_on_declined_cadset_parts(name):
    # declined_walls='slabs' in tiles (featdet/tiling/slabs.py): σ_f from the tiles' gathered
    # residuals, the wall share summed, the moved cloud's σ̂ from its tiled statistics; a region
    # spanning tiles is fitted per tile part, so the labels differ at the cuts (measured: 0.869 and
    # 0.972 of them agree) while the F1 stays the untiled run's (within 0.021) and far above the clip's.
    from featdet.metrics import score

    points, truth = noise_support.cadset_noisy(name)
    untiled = featdet.detect(points)
    # tile_points 12,000: detection cells of 7,500 (30K halved twice) and slab cells of 7,500 (the
    # library's cap 8,700 = 18,000 / (1.375 x 1.5), two significant digits): at 10,000 the slab
    # cells (cap 7,200) would halve once more, to 3,750, where the tile parts' fits lose F1.
    tiled = featdet.detect(points, {"tile_points": 12_000}, map_tiles=map)
    clipped = featdet.detect(points, {"tile_points": 12_000, "declined_walls": "off"}, map_tiles=map)
    assert untiled.diagnostics["denoising"] == tiled.diagnostics["denoising"] == "slabs"
    assert clipped.diagnostics["denoising"] == "clip"
    f1 = [score(d.labels != 0, truth)["f1"] for d in (untiled, tiled, clipped)]
    # The relations, not the figures (SLAB_PARTS: as measured), so that the detection's later
    # changes on the clean path move the figures without failing this test.
    assert abs(f1[1] - f1[0]) < 0.03 and f1[1] > f1[2] + 0.1
    # Agreeing 0.869 / 0.972 before slab_labels, 0.845 / 0.986 with it (its band widens the cuts' differences).
    assert np.mean(tiled.labels == untiled.labels) > 0.83

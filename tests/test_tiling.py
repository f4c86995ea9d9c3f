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
from featdet.errors import ParameterError
from featdet.mesh import fandisk
from featdet.params import parse_params
from featdet.stages import CloudStats, cloud_stats
from featdet.tiling import TileTask, first_halo, kd_cells, run_tile, tile_of


def _same(a, b):
    assert np.array_equal(a.labels, b.labels), f"{int((a.labels != b.labels).sum())} labels differ"
    assert a.params.saliency_threshold_abs == b.params.saliency_threshold_abs
    assert a.params.alpha_used == b.params.alpha_used
    np.testing.assert_allclose(a.saliency, b.saliency, rtol=1e-6, atol=1e-12)
    np.testing.assert_allclose(a.boundary_score, b.boundary_score, rtol=1e-5, atol=1e-7)
    # Normals: the same lines; the signs of all tiles reconciled into one orientation.
    dots = np.einsum("ij,ij->i", a.normals, b.normals)
    np.testing.assert_allclose(np.abs(dots), 1.0, atol=1e-9)
    agree = float((dots > 0).mean())
    assert agree > 0.99 or agree < 0.01, agree


@pytest.fixture(scope="module")
def big():
    return fandisk(200_000, seed=0).points


def test_tiled_labels_equal_untiled_on_200k(big):
    untiled = featdet.detect(big)
    tiled = featdet.detect(big, {"tile_points": 50_000}, map_tiles=map)
    assert tiled.timings["tiles"] > 0  # the tiled path ran
    assert untiled.feature.sum() > 1000
    _same(untiled, tiled)


def test_tiled_noisy_cloud_with_every_noise_lever():
    # Denoising moves points, the radius grows with the noise, the second scale is wide:
    # the halo must cover all of them.
    pts = fandisk(60_000, seed=1, noise=0.003).points
    params = {"tile_points": 15_000}
    tiled = featdet.detect(pts, params, map_tiles=map)
    # Tiles denoise with the clipped projection (the normal filter is whole-cloud only).
    untiled = featdet.detect(pts, {"denoise_mode": "clip"})
    assert tiled.params.noise_abs > 0 and tiled.params.wide_radius_abs > 0
    assert tiled.params.denoise_mode == "clip"
    # ...and the ridge band, which reads the whole cloud's points after the tiles, thinned it.
    assert featdet.detect(pts, {"ridge_band": 0.0, "denoise_mode": "clip"}).feature.sum() > untiled.feature.sum()
    _same(untiled, tiled)
    assert featdet.detect(pts, {"denoise_mode": "clip", **params}, map_tiles=map).labels.tolist() == tiled.labels.tolist()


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
    params = {"normals": "input", "weight": "bilateral"}
    untiled = featdet.detect(c.points, params, normals=normals)
    tiled = featdet.detect(c.points, {**params, "tile_points": 6_000}, normals=normals, map_tiles=map)
    np.testing.assert_allclose(tiled.normals, untiled.normals, atol=1e-12)
    _same(untiled, tiled)


def test_far_outliers_and_a_given_cut():
    rng = np.random.default_rng(4)
    pts = fandisk(20_000, seed=4).points
    pts = np.vstack([pts, pts.mean(axis=0) + rng.normal(scale=2.0, size=(20, 3))])
    untiled = featdet.detect(pts)
    tiled = featdet.detect(pts, {"tile_points": 5_000}, map_tiles=map)
    _same(untiled, tiled)
    # A cut passed in is used as given, tiled or not.
    stats = cloud_stats(pts, parse_params({}))
    cut = 2.0 * untiled.params.saliency_threshold_abs
    given = CloudStats(stats.spacing, stats.noise, cut)
    a = featdet.detect(pts, {}, given)
    b = featdet.detect(pts, {"tile_points": 5_000}, given, map_tiles=map)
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
    assert differ == 0 and features > 100

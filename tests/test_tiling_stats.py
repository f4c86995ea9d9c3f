"""The global statistics of a tiled cloud, reduced from its tiles (featdet.tiling.stats),
the diagnostics of a tiled run, and stopping a run between tiles and between rounds."""

from __future__ import annotations

import numpy as np
import pytest

import featdet
from featdet.mesh import fandisk
from featdet.params import parse_params
from featdet.stages import cloud_stats
from featdet.tiling.stats import StatsTask, run_stats_tile, tiled_cloud_stats, wide_sample
from featdet.tiling import kd_cells, tile_of


class Stop(Exception):
    pass


@pytest.fixture(scope="module")
def noisy():
    return fandisk(60_000, seed=1, noise=0.003).points


@pytest.mark.parametrize("params", [{}, {"noise_model": "two_scale"}, {"noise_model": "plane"},
                                    {"walls": "off"}, {"denoise": 0, "radius_noise": 0, "scale_noise": 0,
                                                       "noise_margin": 0}])
def test_reduced_statistics_are_the_untiled_ones(noisy, params):
    p = parse_params({**params, "tile_points": 15_000})
    whole = cloud_stats(noisy, p)
    tiled = tiled_cloud_stats(noisy, p, kd_cells(noisy, p.tile_points), map)
    assert tiled == whole  # bit for bit: medians and percentiles of the same values
    assert (whole.noise > 0) == (params.get("denoise", 1) != 0)


def test_nearest_spacing_is_reduced_to_an_ulp(noisy):
    p = parse_params({"spacing_mode": "nearest", "tile_points": 15_000})
    whole = cloud_stats(noisy, p)
    tiled = tiled_cloud_stats(noisy, p, kd_cells(noisy, p.tile_points), map)
    assert tiled.spacing == pytest.approx(whole.spacing, rel=1e-12)
    assert tiled.noise == pytest.approx(whole.noise, rel=1e-9)
    assert tiled.spacing_variation == whole.spacing_variation


def test_a_narrow_statistics_halo_asks_for_a_wider_one(noisy):
    p = parse_params({"tile_points": 15_000})
    ids, lo, hi = kd_cells(noisy, 15_000)[0]
    tile = tile_of(noisy, ids, lo, hi, 1e-6)
    res = run_stats_tile(StatsTask(0, noisy[tile.ids], tile.core, lo, hi, tile.halo, p))
    assert res.values is None and res.needed_halo > tile.halo


def test_the_wide_sample_is_the_untiled_runs(noisy):
    from featdet.neighbors import spatial_order

    ids = wide_sample(noisy)
    assert ids.size == 50_000 and np.unique(ids).size == ids.size
    assert np.array_equal(ids, spatial_order(noisy)[np.linspace(0, noisy.shape[0] - 1, 50_000).round().astype(int)])


def test_tiled_diagnostics_are_the_untiled_ones(noisy, shared_runs):
    # The clip alone is tile-exact; declined_lines' slab surfaces are fitted per tile part (the
    # documented difference), so with them the labels and the lines' noise agree closely, not exactly.
    # (The runs of tests/test_tiling.py's noisy-cloud test, on its cloud: shared_runs.)
    cloud = "fandisk 60K seed 1 noise 0.003"
    untiled = shared_runs.detect(cloud, noisy, {"declined_lines": False})
    tiled = shared_runs.detect(cloud, noisy, {"tile_points": 15_000, "declined_lines": False})
    assert untiled.diagnostics["denoising"] == "clip"
    assert np.array_equal(untiled.labels, tiled.labels)
    assert tiled.diagnostics == untiled.diagnostics
    assert tiled.diagnostics["noise_abs"] > 0 and tiled.diagnostics["labelled_share"] > 0
    lined = shared_runs.detect(cloud, noisy)
    lined_tiled = shared_runs.detect(cloud, noisy, {"tile_points": 15_000})
    assert (lined.labels == lined_tiled.labels).mean() > 0.98
    per_tile = {"labelled_share", "tangential_noise_spacings"}
    assert {k: v for k, v in lined_tiled.diagnostics.items() if k not in per_tile} == \
        {k: v for k, v in lined.diagnostics.items() if k not in per_tile}
    assert lined_tiled.diagnostics["labelled_share"] == pytest.approx(lined.diagnostics["labelled_share"], abs=0.005)
    assert lined_tiled.diagnostics["tangential_noise_spacings"] == pytest.approx(
        lined.diagnostics["tangential_noise_spacings"], rel=0.05)


def _stopper(after: str, count: int):
    seen: list[str] = []

    def progress(stage: str, fraction: float) -> None:
        seen.append(stage)
        if seen.count(after) >= count:
            raise Stop(stage)

    return progress, seen


def test_a_tiled_run_stops_between_tiles():
    pts = fandisk(40_000, seed=2).points
    ran: list[int] = []

    def counting_map(fn, tasks):
        for task in tasks:
            ran.append(task.index)
            yield fn(task)

    for stage in ("statistics", "tiles"):
        ran.clear()
        progress, seen = _stopper(stage, 2)
        with pytest.raises(Stop):
            featdet.detect(pts, {"tile_points": 5_000}, progress=progress, map_tiles=counting_map)
        n_tiles = len(kd_cells(pts, 5_000))
        assert n_tiles >= 8
        # Stopped at the second tile of that pass: no further tile was started.
        assert seen.count(stage) == 2
        assert len(ran) == (2 if stage == "statistics" else 2 * n_tiles + 2), (stage, len(ran))


def test_the_rounds_report_each_round_so_a_run_stops_between_them():
    pts = fandisk(20_000, seed=3).points
    progress, seen = _stopper("round_1", 1)
    with pytest.raises(Stop):
        featdet.detect(pts, {"rounds": 3}, progress=progress)
    assert seen[-1] == "round_1" and "round_2" not in seen and "boundary" not in seen

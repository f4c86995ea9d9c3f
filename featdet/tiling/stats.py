"""The global statistics of a tiled cloud (:class:`~featdet.stages.CloudStats`), reduced from its tiles.

:func:`featdet.stages.spacing_and_noise` reads the k-NN rows of every point of the cloud;
on a huge cloud those rows alone exceed a worker's memory (17 × 8 bytes a point: 2.7 GB
at 20M points). Here every statistic is written as a function of *per-point values*
that a point's own k-NN row gives, each computed by the tile that owns the point (its
core, with a halo wide enough for the row: certified as in :mod:`featdet.tiling`), and
the caller reduces them with the function the untiled run applies:

=====================  ==========================================  =====================
statistic              per core point                              reduction
=====================  ==========================================  =====================
density spacing h      d₁₆·√(π/16) (``local_spacings``)            median
spacing variation      the same values                             q90 / q10
nearest spacing r̄      distance to the nearest other point         mean (see below)
degenerate cloud       nearest other point at a distance > 0       any
σ̂ ``two_scale``        σ_i² (8/16-NN, thin walls: own face)        √median
σ̂ ``plane``            8-NN plane residual                         median
σ̂ ``wide``             σ_i² of 16/32 NN, of the sampled points     √median, clipped
=====================  ==========================================  =====================

Medians and percentiles depend on the multiset of values only, so the reduced values
are *the* untiled values, bit for bit (up to ties in a k-NN query). Two passes: the
spacing first (pass 1), then σ̂ (pass 2), because the thin walls (``walls='split'``)
that σ̂ reads are found with the spacing; past the noise gate, ``'wide'``'s sample (pass 3). ``noise_model='wide'`` samples
``NOISE_SAMPLE`` points evenly in the *spatial order* of the whole cloud
(:func:`featdet.neighbors.spatial_order`): the caller computes that order (an O(N)
sort of the points, no neighbours) and hands each tile the ids of its sampled points,
so every tile picks exactly the untiled run's sample and the untiled estimate needs no
change. The mean r̄ (``spacing_mode='nearest'``) is summed in another order than the
untiled run's (an ulp, not a label, on any cloud tried).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..levers.adaptive import (DENSITY_K, NOISE_GATE, NOISE_K, NOISE_K_WIDE, NOISE_K_WIDEST, NOISE_SAMPLE,
                       NOISE_WIDE_GAIN, local_spacings, neighbour_distances, plane_residual_pair, plane_residuals,
                       two_scale_variances)
from ..diagnostics import spacing_variation
from ..levers.sheets import SHEET_K
from ..errors import CloudFormatError
from ..neighbors import knn, spatial_order
from ..params import DetectParams
from .geometry import certified_tiles, knn_halo_needed
from .maps import release_memory
from ..stages import (CloudStats, Progress, _curvature_corrected, _knn_width, _needs_knn, _needs_noise,
                     spatially_ordered, thin_walls)
from ..cloud import PointCloud

#: Points of the sample that sizes the first halo of pass 1 (before the spacing is known).
HALO_SAMPLE = 200_000


@dataclass(frozen=True)
class StatsTask:
    """A statistics tile: its points (core + halo, ascending cloud ids), what to compute.

    ``spacing`` None: pass 1 (spacing); else pass 2 (noise) with that spacing, or, with
    ``sample`` (indices into ``points`` of the ``wide`` model's sampled core points), pass 3.
    """

    index: int
    points: np.ndarray
    core: np.ndarray
    lo: np.ndarray
    hi: np.ndarray
    halo: float
    params: DetectParams
    spacing: float | None = None
    sample: np.ndarray | None = None


@dataclass
class StatsResult:
    """Per core point values (in the order of the tile's core ids), or the halo needed."""

    index: int
    values: dict | None = None
    flags: dict | None = None
    needed_halo: float | None = None


def run_stats_tile(task: StatsTask) -> StatsResult:
    """One tile's per-point statistics (module level: picklable for process pools and Dask)."""
    params = task.params
    cloud = PointCloud.from_arrays(task.points, None)
    points, perm, _, tree = spatially_ordered(cloud, None)
    core = task.core[perm]
    values: dict[str, np.ndarray] = {}
    flags: dict[str, bool] = {}
    if task.spacing is not None and task.sample is not None:  # the wide noise's sample only
        return _wide_tile(task, points, perm, tree)
    rows = knn(points, _knn_width(params) if _needs_knn(params) else 2, tree)
    needed = knn_halo_needed(points, core, rows[core], task.lo, task.hi, task.halo)
    if needed is not None:
        return StatsResult(task.index, needed_halo=needed)
    # Values in the tile's order of core ids (ascending): order = rows of the core, by id.
    back = np.argsort(perm[core], kind="stable")
    if task.spacing is None:
        d1 = neighbour_distances(points, rows, 1)
        flags["spaced1"] = bool((d1[core] > 0).any())
        flags["spaced0"] = bool((neighbour_distances(points, rows, 0)[core] > 0).any())
        if params.spacing_mode != "density":
            values["nearest"] = d1[core][back]
        if _needs_knn(params):
            values["local"] = local_spacings(points, rows)[core][back]
        return StatsResult(task.index, values, flags)
    # The residual pair as the untiled run shares it (stages.spacing_and_noise): the same values.
    pair = None
    if (params.walls == "split" and _curvature_corrected(params) and SHEET_K == NOISE_K_WIDE
            and rows.shape[1] >= NOISE_K_WIDE):
        pair = plane_residual_pair(points, rows, NOISE_K, NOISE_K_WIDE)
    walls = thin_walls(points, rows, params, task.spacing, None if pair is None else pair[1])
    if _curvature_corrected(params):
        face = None if walls is None else (walls.wall, walls.spread)
        if rows.shape[1] >= NOISE_K_WIDE:
            values["noise"] = two_scale_variances(points, rows, NOISE_K, NOISE_K_WIDE, face, pair)[core][back]
        else:
            values["noise_plane"] = plane_residuals(points, rows, NOISE_K)[core][back]
    elif rows.shape[1] >= 4:
        values["noise_plane"] = plane_residuals(points, rows, NOISE_K)[core][back]
    return StatsResult(task.index, values, flags)


def _wide_tile(task: StatsTask, points, perm, tree) -> StatsResult:
    """σ_i² of the 16/32-NN pair for the tile's sampled core points (``noise_model='wide'``)."""
    inverse = np.empty_like(perm)
    inverse[perm] = np.arange(perm.size)
    sampled = inverse[task.sample]
    if not sampled.size:
        return StatsResult(task.index, {"wide": np.zeros(0)}, {})
    wide_rows = knn(points, NOISE_K_WIDEST + 1, tree, rows=sampled)
    needed = knn_halo_needed(points, sampled, wide_rows, task.lo, task.hi, task.halo)
    if needed is not None:
        return StatsResult(task.index, needed_halo=needed)
    return StatsResult(task.index, {"wide": two_scale_variances(points, wide_rows, NOISE_K_WIDE, NOISE_K_WIDEST)}, {})


def wide_sample(points: np.ndarray) -> np.ndarray:
    """Cloud ids of the points ``noise_model='wide'`` samples: every n/NOISE_SAMPLE-th
    point of the spatial order, as :func:`featdet.stages._wide_noise` takes them."""
    n = points.shape[0]
    if n <= NOISE_SAMPLE:
        return np.arange(n)
    perm = spatial_order(points)
    return perm[np.linspace(0, n - 1, NOISE_SAMPLE).round().astype(np.int64)]


def sampled_spacing(points: np.ndarray) -> float:
    """A rough density spacing from an input-order sample (it only sizes the first halo)."""
    n = points.shape[0]
    step = max(1, n // HALO_SAMPLE)
    sample = points[::step]
    rows = knn(sample, min(DENSITY_K + 1, sample.shape[0]), None)
    h = float(np.median(local_spacings(sample, rows))) / np.sqrt(step)
    if not h > 0:
        h = float(np.ptp(points, axis=0).max()) / np.sqrt(n)
    return h


def _pass(points, cells, halo, params, map_tiles, spacing, sample, progress, share):
    """Run one statistics pass over the cells; per core point values in cloud order."""
    n = points.shape[0]
    out: dict[str, np.ndarray] = {}
    flags: dict[str, bool] = {}
    wide: list[np.ndarray] = []
    done = 0

    def make_task(i, tile, mine):
        return StatsTask(i, points[tile.ids], tile.core, tile.lo, tile.hi, tile.halo, params, spacing, mine)

    for ids, res in certified_tiles(points, cells, halo, run_stats_tile, make_task, map_tiles, sample,
                                    "statistics tiles"):
        for name, v in res.values.items():
            if name == "wide":
                wide.append(v)
                continue
            if name not in out:
                out[name] = np.empty(n, dtype=v.dtype)
            out[name][ids] = v
        for name, f in res.flags.items():
            flags[name] = flags.get(name, False) or f
        del res
        release_memory()  # the result's arrays, copied: freed for good
        done += 1
        if progress is not None:
            progress("statistics", share[0] + (share[1] - share[0]) * done / len(cells))
    if sample is not None:
        out["wide"] = np.concatenate(wide) if wide else np.zeros(0)
    return out, flags


def tiled_cloud_stats(points: np.ndarray, params: DetectParams, cells, map_tiles,
                      progress: Progress | None = None, share=(0.0, 0.3), order_of: np.ndarray | None = None
                      ) -> CloudStats:
    """:func:`featdet.stages.cloud_stats` of ``points``, computed in the tiles ``cells``
    (:func:`featdet.tiling.geometry.kd_cells`) through ``map_tiles`` and reduced here.

    ``order_of``: the points whose spatial order the ``wide`` noise samples (default
    ``points``; the filtered cloud of ``denoise_mode='normal_filter'`` keeps the input's order).

    Raises
    ------
    CloudFormatError
        The cloud is degenerate (as :func:`featdet.stages.spacing_and_noise`).
    """
    k = _knn_width(params) if _needs_knn(params) else 2
    h0 = sampled_spacing(points)
    halo = float(3.0 * np.sqrt(k / np.pi) * h0)
    noise_needed = _needs_noise(params)
    mid = share[0] + (share[1] - share[0]) * (0.5 if noise_needed else 1.0)
    values, flags = _pass(points, cells, halo, params, map_tiles, None, None, progress, (share[0], mid))
    if params.spacing_mode == "density":
        spaced = flags["spaced1"] or flags["spaced0"]
    else:
        spaced = float(values["nearest"].mean()) > 0
    if not spaced:
        raise CloudFormatError("degenerate cloud: all points coincide with a neighbour (mean spacing is 0)")
    if np.ptp(points, axis=0).max() <= 0:
        raise CloudFormatError("degenerate cloud: all points are equal")
    local = values.get("local")
    variation = spacing_variation(local) if local is not None else None
    spacing = float(np.median(local)) if params.spacing_mode == "density" else float(values["nearest"].mean())
    del values, local
    noise = 0.0
    if noise_needed:
        halo = float(3.0 * np.sqrt(k / np.pi) * spacing)
        values, _ = _pass(points, cells, halo, params, map_tiles, spacing, None, progress, (mid, share[1]))
        if "noise" in values:
            noise = float(np.sqrt(np.median(values["noise"])))
        elif "noise_plane" in values:
            noise = float(np.median(values["noise_plane"]))
        del values
        if params.noise_model == "wide" and noise >= NOISE_GATE * spacing:
            # Past the gate only (a noisy cloud), as the untiled run: the whole cloud's
            # spatial order (O(N) memory for a moment) picks the sample, a pass over the
            # tiles gives its residuals.
            sample = wide_sample(points if order_of is None else order_of)
            halo = float(3.0 * np.sqrt((NOISE_K_WIDEST + 1) / np.pi) * spacing)
            values, _ = _pass(points, cells, halo, params, map_tiles, spacing, sample, progress, (share[1],) * 2)
            noise = _wide(noise, spacing, values["wide"], points.shape[0])
        elif params.noise_model == "wide":
            noise = 0.0
    return CloudStats(spacing=spacing, noise=noise, spacing_variation=variation)


def _wide(small: float, spacing: float, sig2: np.ndarray, n: int) -> float:
    """:func:`featdet.levers.adaptive.estimate_noise_wide` from the sampled points' σ_i²."""
    if not small >= NOISE_GATE * spacing:
        return 0.0
    if min(NOISE_K_WIDEST + 1, n) <= NOISE_K_WIDEST or sig2.size == 0:
        return float(small)
    wide = float(np.sqrt(np.median(sig2)))
    return float(np.clip(wide, small, NOISE_WIDE_GAIN * small))

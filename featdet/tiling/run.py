"""Tiled detection of large clouds (``tile_points``): the labels of the untiled run.

A cloud of more than ``tile_points`` points is cut by kd median splits (longest axis
first) into tiles of at most ``tile_points`` *core* points. Each tile is detected on
its core plus a *halo*: every point of the cloud within ``H`` of the core's box, with
``H`` covering the largest neighbourhood a core point depends on. The steps that are
not local are done once, over the whole cloud, by the caller's process:

1. the global statistics (:class:`~featdet.stages.CloudStats`: spacing, noise), reduced
   from per-point values each tile computes for its core points
   (:mod:`featdet.tiling.stats`: the untiled values exactly), then passed to every tile;
2. the cut: each tile returns δ⁰ (and the base-scale δ the auto cut reads) of its core
   points; the selection (:func:`featdet.stages.selection`, one round) then runs on the
   concatenated arrays, so the auto cut (Otsu's threshold of all points) and α are
   those of the untiled run, exactly.

A tile is *certified* when its halo is wide enough for every core point (see
:func:`_certify`): the points a core point's results depend on are in the tile, with
the same k nearest neighbours as in the whole cloud. A tile that is not gets rerun
with a wider halo. Memory: a tile's run is bounded by the tile (core + halo); the
caller keeps the cloud, O(N) per-point statistics and result arrays, and the tiles in
flight (the map functions are lazy), never a k-NN row of the whole cloud.

Normals. δ = |(c − p)·n| does not depend on a normal's sign, nor does the boundary
score (no normals), so with ``weight='none'`` (the default) no label depends on the
orientation. Each tile orients its normals by its own MST and the tiles' signs are
then reconciled on their halo overlap (a tile is flipped when its halo normals point
against the owning tiles' ones), so the output normals are consistent across tiles;
they may differ in sign from an untiled run's (a different MST). The bilateral,
'normal' and 'position' weights read the angles between neighbouring normals, so
:class:`~featdet.params.DetectParams` refuses ``tile_points`` with them unless the
normals are the input's (``normals='input'``); later rounds (``rounds`` > 1) rank the
whole cloud between splits and are refused too.

Tiles run through a *map function* ``map_tiles(fn, tasks) -> results`` (in task
order): :func:`process_map` (a local process pool, the default; ``spawn``ed, so a
script calling it needs the ``if __name__ == "__main__":`` guard), the builtin ``map``
(in process, one tile at a time: what the service's workers use) or an executor's
adapter such as :func:`dask_map` (``client.scatter`` + ``client.map`` + ``client.gather``);
``fn`` and the tasks are picklable.
"""

from __future__ import annotations

import dataclasses
import logging
import time
from dataclasses import dataclass
from typing import Any, Callable, Iterable

import numpy as np

from ..cloud import PointCloud
from ..params import DetectParams, ResolvedParams
from ..result import Detection
from .geometry import (Tile, _core_distance, _kth_distance, _outside_distance, _widened,  # noqa: F401
                            kd_cells, tile_of)
from .maps import dask_map, process_map  # noqa: F401 (the map functions, re-exported)
from ..stages import (MAX_NOISE_RADIUS_RATIO, MAX_SCALE_RATIO, CloudStats, Progress, Stages, auto_cut,
                     boundary_points,
                     checked_cloud, creases, denoised, diagnostics_of, first_saliency, given_or_computed_stats,
                     neighbourhoods, normals_of, one_round_selection, spatially_ordered, thinned_band, weights, _knn_width,
                     _needs_knn)

log = logging.getLogger(__name__)

#: ``map_tiles(fn, tasks) -> results``: ``fn`` applied to every task (an iterable, possibly
#: lazy), results in task order (any iterable).
MapTiles = Callable[[Callable[[Any], Any], Iterable[Any]], Iterable[Any]]

#: Widenings of a tile's halo before giving up (each at least doubles it).
MAX_ATTEMPTS = 4
#: Share of a tiled run's progress at which the statistics pass ends (when computed).
STATS_SHARE = 0.3


@dataclass(frozen=True)
class TileTask:
    """What a tile's run needs (picklable: arrays, parameters, statistics)."""

    index: int
    points: np.ndarray
    normals: np.ndarray | None
    core: np.ndarray
    lo: np.ndarray
    hi: np.ndarray
    halo: float
    params: DetectParams
    stats: CloudStats


@dataclass
class TileResult:
    """A tile's per-core-point results (in the order of its core points' ids).

    ``needed_halo`` is set (and the arrays are None) when the halo was too narrow.
    """

    index: int
    delta0: np.ndarray | None = None
    base_delta: np.ndarray | None = None
    normals: np.ndarray | None = None
    halo_normals: np.ndarray | None = None
    boundary_score: np.ndarray | None = None
    boundary: np.ndarray | None = None
    resolved: ResolvedParams | None = None
    needed_halo: float | None = None
    walls: int = 0  # core points on a thin wall (walls='split'), for the diagnostics
    timings: dict[str, float] = dataclasses.field(default_factory=dict)


# ----------------------------------------------------------------------------- tiles (featdet.tiling.geometry)


def reach_lengths(params: DetectParams, stats: CloudStats) -> tuple[float, float, float]:
    """(R, L, r_b): the widest ball of the working points, the most a point is moved by
    denoising, and the boundary radius (0 when boundaries are off), as lengths.

    Mirrors the lengths :func:`featdet.stages.neighbourhoods`, :func:`~featdet.stages.first_saliency`,
    :func:`~featdet.stages.denoised` and :func:`~featdet.stages.boundary_points` use; it only
    sizes the first halo (a tile certifies itself with the lengths its run used).
    """
    resolved = params.resolve(stats.spacing)
    r = min(resolved.radius_abs + params.radius_noise * stats.noise, MAX_NOISE_RADIUS_RATIO * resolved.radius_abs)
    if params.scale_noise > 0 and stats.noise > 0:
        r *= min(1.0 + params.scale_noise * stats.noise / resolved.spacing, MAX_SCALE_RATIO)
    move = params.denoise * stats.noise if params.denoise > 0 else 0.0
    unit = resolved.spacing if params.length_unit == "spacing" else 1.0
    rb = 0.0
    if params.boundary_threshold < 1.0:
        rb = params.boundary_radius * unit if params.boundary_radius > 0 else 2.0 * resolved.radius_abs
    return float(r), float(move), float(rb)


def first_halo(params: DetectParams, stats: CloudStats) -> float:
    """A halo that certifies the tiles of an evenly sampled surface (reruns cover the rest).

    R + 2L for the balls, plus twice a generous k-th neighbour distance (the ball's points
    need their own k nearest neighbours, and so do the neighbours of the normals' PCA).
    """
    r, move, rb = reach_lengths(params, stats)
    k = _knn_width(params) if _needs_knn(params) else 0
    # The k-th neighbour of an even surface sample lies at ~sqrt(k/pi) spacings; 1.6x
    # covers the sparser spots of a random sample.
    knn_reach = 1.6 * np.sqrt(max(k, 1) / np.pi) * stats.spacing if k else 0.0
    return float(max(max(r, knn_reach) + 2.0 * move + knn_reach, rb) * 1.05)


# ----------------------------------------------------------------------------- one tile


def run_tile(task: TileTask) -> TileResult:
    """Detect one tile up to δ⁰ and the boundary score; certify its halo.

    Runs the stages of :func:`featdet.detect` (without the selection, done over the
    whole cloud) on the tile's points with the whole cloud's statistics. Module-level,
    so process pools and cluster executors can pickle it.
    """
    params, stats = task.params, task.stats
    stages = Stages(None)
    cloud = PointCloud.from_arrays(task.points, task.normals)
    points, perm, given, tree = spatially_ordered(cloud, task.normals)
    # The kNN rows and the thin walls (walls='split') of the tile's points: both local.
    _, knn_all, walls = given_or_computed_stats(points, params, tree, stats)
    resolved = params.resolve(stats.spacing)
    stages.done("spacing")
    needed = _certify_knn(points, knn_all, task, perm, params, stats)
    if needed is not None:
        return TileResult(task.index, needed_halo=needed, timings=stages.timings)
    work, work_tree, knn_idx = denoised(points, knn_all, params, stats, tree)
    knn_orig = knn_all
    resolved, indptr, indices = neighbourhoods(work, resolved, params, stats, work_tree, walls)
    n_walls = 0 if walls is None else int(np.count_nonzero(walls.wall[task.core[perm]]))  # core points
    del walls  # memory: read by nothing after the balls
    stages.done("neighbours")
    used_normals = normals_of(work, knn_idx, params, given, stages)
    weight = weights(work, used_normals, indptr, indices, resolved)
    stages.done("weights")
    delta0, base_delta, resolved = first_saliency(work, used_normals, weight, indptr, indices, resolved,
                                                  params, stats, stages, work_tree)
    del indptr, indices
    score, boundary, resolved = boundary_points(points, resolved, tree)
    stages.done("boundary")
    needed = _certify_reach(points, work, knn_orig, knn_idx, task, perm, params, stats, resolved)
    if needed is not None:
        return TileResult(task.index, needed_halo=needed, timings=stages.timings)
    inverse = np.empty_like(perm)
    inverse[perm] = np.arange(perm.size)
    core = task.core
    back = inverse  # tile-sorted -> tile order (ascending cloud ids)
    return TileResult(
        index=task.index,
        delta0=delta0[back][core],
        base_delta=base_delta[back][core],
        normals=used_normals[back][core],
        halo_normals=used_normals[back][~core],
        boundary_score=score[back][core],
        boundary=boundary[back][core],
        resolved=resolved,
        walls=n_walls,
        timings=stages.timings,
    )


def _certify_knn(points, knn_all, task: TileTask, perm, params, stats) -> float | None:
    """Core points' k nearest neighbours are the whole cloud's (else: the halo needed).

    A point's kNN found in the tile are the cloud's when its k-th distance is below its
    distance to the outside of the tile (every closer cloud point is in the tile).
    Checked here for the core (cheap, before the work); :func:`_certify_reach` checks
    every point a core point depends on.
    """
    if knn_all is None:
        return None
    core = task.core[perm]
    dk = _kth_distance(points, knn_all)[core]
    out = _outside_distance(points[core], task.lo, task.hi, task.halo)
    if bool(np.all(dk < out)):
        return None
    dist = _core_distance(points[core], task.lo, task.hi)
    return _widened(task.halo, float(np.max(dist + dk)))


def _certify_reach(points, work, knn_orig, knn_idx, task: TileTask, perm, params, stats,
                   resolved: ResolvedParams) -> float | None:
    """Whether the halo held everything the core's δ⁰, normals and boundary scores read.

    A core point p reads the working points within R of its own (R: the widest ball,
    Ω⁰ or the second scale) and its normal's k nearest working points, at distance
    d_w(p); a working point is its input point moved by at most L (denoising), so these
    are input points within reach = max(R, d_w(p)) + 2L of p. (A point further away
    cannot enter the ball, whatever its kNN, since it moves by at most L.) The tile
    holds them iff reach ≤ H; their positions are the cloud's iff each one's k nearest
    input neighbours are (its k-th distance below its distance to the outside of the
    tile). The boundary score reads the input points within r_b ≤ H.
    """
    move = params.denoise * stats.noise if (params.denoise > 0 and stats.noise > 0) else 0.0
    ball = max(resolved.radius_abs, resolved.wide_radius_abs)
    core = task.core[perm]
    dw = _kth_distance(work, knn_idx)[core] if knn_idx is not None else np.zeros(int(core.sum()))
    reach = max(ball, float(dw.max(initial=0.0))) + 2.0 * move
    need = max(reach, resolved.boundary_radius_abs if resolved.boundary_threshold < 1.0 else 0.0)
    halo = task.halo * (1.0 - 1e-9)
    if need > halo:
        return _widened(task.halo, need + _knn_excess(points, knn_orig))
    if knn_orig is None or move == 0.0:
        return None  # the working points are the input points (or need no kNN)
    near = _core_distance(points, task.lo, task.hi) <= reach * (1.0 + 1e-9)
    dk = np.linalg.norm(points[knn_orig[near, -1]] - points[near], axis=1)
    out = _outside_distance(points[near], task.lo, task.hi, task.halo)
    if bool(np.all(dk < out)):
        return None
    dist = _core_distance(points[near], task.lo, task.hi)
    return _widened(task.halo, float(np.max(dist + dk)))


def _knn_excess(points, knn_orig) -> float:
    return float(np.max(_kth_distance(points, knn_orig), initial=0.0)) if knn_orig is not None else 0.0


# ----------------------------------------------------------------------------- the whole cloud


def detect_tiled(
    cloud: PointCloud | np.ndarray,
    params: DetectParams,
    stats: CloudStats | None = None,
    *,
    normals: np.ndarray | None = None,
    progress: Progress | None = None,
    map_tiles: MapTiles | None = None,
) -> Detection:
    """:func:`featdet.detect` of a cloud in tiles of ``params.tile_points`` core points.

    Parameters
    ----------
    cloud : PointCloud or ndarray, shape (N, 3)
    params : DetectParams
        With ``tile_points`` > 0 (``rounds`` = 1; weights that ignore normal signs or
        input normals: checked by the model).
    stats : CloudStats, optional
        The whole cloud's; computed here (once) when omitted. A ``cut`` is used as given.
    normals : ndarray, shape (N, 3), optional
        Input normals (``normals='input'``).
    progress : callable(stage, fraction), optional
    map_tiles : callable(fn, tasks) -> results, optional
        How tiles run (:func:`process_map` by default).

    Returns
    -------
    Detection
        As :func:`featdet.detect` returns, in input order; ``timings`` has ``spacing``
        (the statistics), ``tiles`` (all tiles' runs, wall) and ``selection`` (the
        tiles' own stage times are logged at INFO).
    """
    if params.denoise_mode == "normal_filter":
        # The filter's iterations reach ~20 neighbours away and the filtered cloud's own
        # statistics are a whole-cloud figure: tiles denoise with the clipped projection,
        # whose reach their halos certify (docs/method.md, "sixth pass").
        params = params.model_copy(update={"denoise_mode": "clip"})
    cloud = checked_cloud(cloud, normals)
    points = cloud.points
    given = cloud.normals if normals is None else np.asarray(normals, dtype=np.float64)
    if params.normals != "input":
        given = None
    n = points.shape[0]
    timings: dict[str, float] = {}
    t = time.perf_counter()
    cells = kd_cells(points, params.tile_points)
    run = map_tiles or process_map()
    if stats is None:  # reduced from the tiles' own statistics (featdet.tiling.stats)
        from .stats import tiled_cloud_stats

        stats = tiled_cloud_stats(points, params, cells, run, progress, share=(0.0, STATS_SHARE))
    timings["spacing"] = time.perf_counter() - t
    if progress is not None:
        progress("spacing", STATS_SHARE)
    halo = first_halo(params, stats)
    tiles: dict[int, Tile] = {}
    todo = {i: halo for i in range(len(cells))}
    tile_stats = dataclasses.replace(stats, cut=None)  # the cut is made here, over all points
    # Filled as the tiles' results arrive (a result is dropped once copied: the parent
    # holds O(N) arrays once, not per tile as well).
    delta0, base_delta = np.empty(n), np.empty(n)
    used = np.empty((n, 3))
    score, boundary = np.empty(n, dtype=np.float32), np.empty(n, dtype=bool)
    halo_normals: dict[int, np.ndarray] = {}
    resolved = None
    wall_points = 0
    tile_time: dict[str, float] = {}  # the tiles' stages, summed over tiles (logged)
    done = 0

    def tasks_for(todo: dict[int, float], attempt: int):
        # One tile's points at a time: a lazy map function holds only the tiles in flight.
        for i, h in todo.items():
            ids, lo, hi = cells[i]
            tile = tile_of(points, ids, lo, hi, h if attempt < MAX_ATTEMPTS else np.inf)
            tiles[i] = tile
            yield TileTask(i, points[tile.ids], None if given is None else given[tile.ids], tile.core,
                           lo, hi, tile.halo, params, tile_stats)

    t = time.perf_counter()
    reruns = 0
    for attempt in range(MAX_ATTEMPTS + 1):
        if not todo:
            break
        wider: dict[int, float] = {}
        for res in run(run_tile, tasks_for(todo, attempt)):
            if res.needed_halo is not None:
                wider[res.index] = res.needed_halo
                reruns += 1
                continue
            tile = tiles[res.index]
            ids = tile.ids[tile.core]
            delta0[ids], base_delta[ids], used[ids] = res.delta0, res.base_delta, res.normals
            score[ids], boundary[ids] = res.boundary_score, res.boundary
            halo_normals[res.index] = res.halo_normals
            wall_points += res.walls
            resolved = res.resolved if resolved is None else resolved
            if res.resolved != resolved:
                raise RuntimeError("tiles resolved different parameters")  # same stats: cannot happen
            for stage, sec in res.timings.items():
                tile_time[stage] = tile_time.get(stage, 0.0) + sec
            done += 1
            if progress is not None:
                progress("tiles", STATS_SHARE + (0.95 - STATS_SHARE) * done / len(cells))
        todo = wider
    if todo:  # an infinite halo (the whole cloud) always certifies
        raise RuntimeError(f"tiles {sorted(todo)} could not be certified")
    timings["tiles"] = time.perf_counter() - t
    log.info("%d points in %d tiles: %d with halos (first halo %.3g = %.1f spacings), %d reruns",
             n, len(cells), sum(tl.ids.size for tl in tiles.values()), halo, halo / stats.spacing, reruns)
    t = time.perf_counter()
    if params.normals == "estimate":
        _reconcile_signs(used, tiles, halo_normals)
    # Memory: the selection's sort needs O(N) temporaries; the tile index, the halos and
    # the base-scale δ⁰ (once the auto cut is read off it: the same cut, and the same α,
    # as the selection's own auto_cut) are not needed any more.
    del tiles, halo_normals, cells
    cut_stats = stats
    if resolved.alpha_mode == "auto" and stats.cut is None:
        cut_stats = dataclasses.replace(stats, cut=auto_cut(delta0, base_delta, resolved, stats)[1])
    del base_delta
    feature, saliency, resolved = one_round_selection(delta0, delta0, resolved, cut_stats)
    feature, resolved = creases(points, used, delta0, feature, resolved, stats)  # the whole cloud's points
    del delta0
    # The ridge test reads the input points around each feature: one pass over the whole cloud.
    feature = thinned_band(cloud.points, used, feature, saliency, resolved, stats)
    timings["selection"] = time.perf_counter() - t
    log.info("tile stages (s, summed over tiles): %s", {k: round(v, 3) for k, v in tile_time.items()})
    if progress is not None:
        progress("selection", 1.0)
    return Detection(
        feature=feature,
        boundary=boundary,
        saliency=saliency.astype(np.float32),
        boundary_score=score,
        normals=used,
        normals_estimated=params.normals == "estimate",
        params=resolved,
        timings=timings,
        diagnostics=diagnostics_of(n, feature, boundary, params, resolved, stats,
                                   wall_points / n if params.walls == "split" else None),
    )


def _reconcile_signs(normals: np.ndarray, tiles: dict[int, Tile], halo_normals: dict[int, np.ndarray]) -> None:
    """Flip whole tiles so that their normals agree with their neighbours' on the halos.

    A tile's halo points are core points of other tiles; the sum of the dot products of
    the two estimates tells whether the tiles' MSTs chose opposite signs. Tiles are
    fixed in breadth-first order from tile 0 (in place, on the core normals).
    """
    owner = np.empty(normals.shape[0], dtype=np.int64)
    for i, tile in tiles.items():
        owner[tile.ids[tile.core]] = i
    agree: dict[tuple[int, int], float] = {}
    for i, tile in tiles.items():
        halo_ids = tile.ids[~tile.core]
        if halo_ids.size == 0:
            continue
        dots = np.einsum("ij,ij->i", halo_normals[i], normals[halo_ids])
        sums = np.bincount(owner[halo_ids], weights=dots, minlength=len(tiles))
        for j in np.flatnonzero(sums):
            key = (min(i, int(j)), max(i, int(j)))
            agree[key] = agree.get(key, 0.0) + float(sums[j])
    sign = {0: 1.0}
    queue = [0]
    while queue:
        i = queue.pop(0)
        for (a, b), s in agree.items():
            if i not in (a, b):
                continue
            j = b if a == i else a
            if j not in sign:
                sign[j] = sign[i] * (1.0 if s >= 0 else -1.0)
                queue.append(j)
    for i, tile in tiles.items():
        if sign.get(i, 1.0) < 0:
            normals[tile.ids[tile.core]] *= -1.0

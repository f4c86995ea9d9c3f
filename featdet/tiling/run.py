"""Tiled detection of large clouds (``tile_points``): the labels of the untiled run.

A cloud of more than ``tile_points`` points is cut by kd median splits (longest axis
first) into tiles of at most ``tile_points`` *core* points. Each tile is detected on
its core plus a *halo*: every point of the cloud within ``H`` of the core's box, with
``H`` covering the largest neighbourhood a core point depends on. The steps that are
not local are done once, over the whole cloud, by the caller's process:

1. the global statistics (:class:`~featdet.stages.CloudStats`: spacing, noise), reduced
   from per-point values each tile computes for its core points
   (:mod:`featdet.tiling.stats`: the untiled values exactly), then passed to every tile;
   on a noisy cloud, ``denoise_mode='normal_filter'``'s filter of the whole cloud
   (:mod:`featdet.tiling.filter`: its scales reduced from the tiles, each tile filtering
   its core) and the filtered cloud's statistics; the tiles then detect the filtered
   points (the boundary score reads the input ones); ``face_edges``' lines come from the
   filter's tiles (their faces) and are applied after the crease test, as untiled;
2. the cut: each tile returns δ⁰ (and the base-scale δ the auto cut reads) of its core
   points; the selection (:func:`featdet.stages.selection`, one round) then runs on the
   concatenated arrays, so the auto cut (Otsu's threshold of all points) and α are
   those of the untiled run, exactly;
3. ``crease_faces`` on a noise-free cloud: each tile also grows and fits the faces of its
   core and halo and returns a code a core point (:func:`featdet.tiling.tile.tile_face_codes`: the row's edge,
   within the band of it, smooth), and the cut's rule is applied to them here
   (:func:`featdet.levers.face_creases.face_line_rule`); a face spanning tiles is fitted to
   each tile's part, so a few labels near the faces' lines differ from the untiled run's
   (docs/method.md, *crease_faces in tiles*); every other label is the untiled one.

A tile is *certified* when its halo is wide enough for every core point (see
:mod:`featdet.tiling.tile`): the points a core point's results depend on are in the tile, with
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
from typing import Any, Callable, Iterable

import numpy as np

from ..cloud import PointCloud
from ..levers.adaptive import completed_schedule, feature_schedule, top_ranked
from ..levers.creases import CREASE_K
from ..params import DetectParams, ResolvedParams
from ..result import Detection
from .geometry import TiledTree, certified_tiles, kd_cells
from .maps import dask_map, process_map, release_memory  # noqa: F401 (the map functions, re-exported)
from ..stages import (CloudStats, Progress, Stages, auto_cut, checked_cloud, creases, diagnostics_of, local_frame,
                      ridge_and_face_lines, slab_labels)
from .tile import TileTask, faces_in_tiles, first_halo, reach_lengths, run_tile
log = logging.getLogger(__name__)

#: ``map_tiles(fn, tasks) -> results``: ``fn`` applied to every task (an iterable, possibly
#: lazy), results in task order (any iterable).
MapTiles = Callable[[Callable[[Any], Any], Iterable[Any]], Iterable[Any]]

#: Share of a tiled run's progress at which the statistics pass ends (when computed).
STATS_SHARE = 0.3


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
        As :func:`featdet.detect` returns, in input order; ``timings`` (each stage's wall time
        since the previous one ended, as :func:`featdet.detect`'s) has ``origin``, ``spacing``
        (the statistics), with the filter ``filter`` (``slabs``, ``filtered_stats``), ``tiles``
        (all tiles' runs) and ``selection`` (the tiles' own stage times are logged at INFO).
    """
    if stats is not None and params.denoise_mode == "normal_filter":
        params = params.model_copy(update={"denoise_mode": "clip"})  # given statistics: as featdet.detect
    cloud = checked_cloud(cloud, normals)
    # Times the stages as the untiled run does; no progress: the tiled run reports its own shares (its
    # statistics and tiles' passes), not featdet.stages.STAGE_END's.
    clock = Stages(None)
    # The stages, here and in the tiles, read small coordinates (featdet.stages.local_frame): one
    # translated copy of the points for the run (the caller holds the input; service.memory counts it).
    cloud = clock("origin", local_frame, cloud)[0]
    points = inputs = cloud.points
    given = cloud.normals if normals is None else np.asarray(normals, dtype=np.float64)
    if params.normals != "input":
        given = None
    n = points.shape[0]
    moved = 0.0
    lines = None  # face_edges: the filter tiles' face lines
    null = None  # declined_cut='faces': the slab tiles' face points, where the filter declined and the tiles clip
    cells = kd_cells(points, params.tile_points)
    run = map_tiles or process_map()
    if stats is None:  # reduced from the tiles' own statistics (featdet.tiling.stats)
        from .stats import tiled_cloud_stats

        stats = tiled_cloud_stats(points, params, cells, run, progress, share=(0.0, STATS_SHARE))
        clock.done("spacing")
        if params.denoise_mode == "normal_filter" and params.denoise > 0 and stats.noise > 0:
            points, cells, stats, moved, lines, null = _filtered(points, params, cells, run, stats, clock, progress)
    else:
        clock.done("spacing")  # the cells
    if progress is not None:
        progress("spacing", STATS_SHARE)
    filtered = points is not inputs
    halo = first_halo(params.model_copy(update={"denoise": 0.0}) if filtered else params, stats)
    if filtered:  # the boundary's reach: its input points are within r_b + 2·moved of the filtered core
        halo = max(halo, 1.05 * (reach_lengths(params, stats)[2] + 2.0 * moved))
    halo_ids: dict[int, np.ndarray] = {}  # per tile, its halo points (ids): the signs' reconciliation
    tile_stats = dataclasses.replace(stats, cut=None)  # the cut is made here, over all points
    # Filled as the tiles' results arrive (a result is dropped once copied: the parent
    # holds O(N) arrays once, not per tile as well).
    delta0 = np.empty(n)
    base_delta = delta0  # a separate array only once a tile returns its own (the wide scale ran)
    used = np.empty((n, 3))
    score, boundary = np.empty(n, dtype=np.float32), np.empty(n, dtype=bool)
    halo_normals: dict[int, np.ndarray] = {}  # float32: only the signs of their sums are read
    # crease_faces: the tiles' codes of their core points (1 byte a point: the cut's rule reads them).
    face_code = np.zeros(n, dtype=np.uint8) if faces_in_tiles(params, stats) else None
    resolved = None
    wall_points = 0
    loose_rows = 0  # crease_faces_narrow's long loose rows past their tile (logged)
    tile_time: dict[str, float] = {}  # the tiles' stages, summed over tiles (logged)
    done = 0

    def make_task(i, tile, _sample):
        halo_ids[i] = tile.ids[~tile.core]  # a rerun's wider halo replaces the earlier one
        return TileTask(i, points[tile.ids], None if given is None else given[tile.ids], tile.core,
                        tile.lo, tile.hi, tile.halo, params, tile_stats, inputs[tile.ids] if filtered else None,
                        moved if filtered else 0.0)

    reruns: list[int] = []
    for ids, res in certified_tiles(points, cells, halo, run_tile, make_task, run, what="tiles", reruns=reruns):
        # ids: the tile's core points (ascending), the results' order
        delta0[ids], used[ids] = res.delta0, res.normals
        if res.base_delta is not None:
            if base_delta is delta0:  # the earlier tiles' base δ⁰ was their δ⁰
                base_delta = delta0.copy()
            base_delta[ids] = res.base_delta
        elif base_delta is not delta0:
            base_delta[ids] = res.delta0
        score[ids], boundary[ids] = res.boundary_score, res.boundary
        halo_normals[res.index] = res.halo_normals.astype(np.float32, copy=False)
        if face_code is not None:
            face_code[ids] = res.face_code
            loose_rows += res.face_loose_rows
        wall_points += res.walls
        resolved = res.resolved if resolved is None else resolved
        if res.resolved != resolved:
            raise RuntimeError("tiles resolved different parameters")  # same stats: cannot happen
        for stage, sec in res.timings.items():
            tile_time[stage] = tile_time.get(stage, 0.0) + sec
        del res
        release_memory()  # the result's arrays, copied: freed for good
        done += 1
        if progress is not None:
            progress("tiles", STATS_SHARE + (0.95 - STATS_SHARE) * done / len(cells))
    clock.done("tiles")
    log.info("%d points in %d tiles: %d with halos (first halo %.3g = %.1f spacings), %d reruns",
             n, len(cells), n + sum(h.size for h in halo_ids.values()), halo, halo / stats.spacing, len(reruns))
    if loose_rows:
        log.info("crease_faces_narrow: %d loose points' rows among the loose points reach past their tile "
                 "(longer than the faces' reach: the tile's loose points decide)", loose_rows)
    if params.normals == "estimate":
        _reconcile_signs(used, cells, halo_ids, halo_normals)
    # Memory: the selection's sort needs O(N) temporaries; the tile index, the halos and
    # the base-scale δ⁰ (once the auto cut is read off it: the same cut, and the same α,
    # as the selection's own auto_cut) are not needed any more.
    boxes = [(np.zeros(0, np.int32), lo, hi) for _, lo, hi in cells]  # the cells' boxes (TiledTree)
    del halo_ids, halo_normals, cells
    release_memory()
    cut_stats = stats
    if resolved.alpha_mode == "auto" and stats.cut is None:
        cut_stats = dataclasses.replace(stats, cut=auto_cut(delta0, base_delta, resolved, stats, null)[1])
    del base_delta, null
    feature, saliency, resolved = lean_one_round(delta0, resolved, cut_stats)
    release_memory()
    # The crease test reads the k-NN of the points near the cut, the ridge test the balls
    # around each feature (of the filtered points when the filter ran, as the untiled run):
    # both asked tile by tile (one tile's grid or KD-tree at a time, not the whole cloud's).
    tree = TiledTree(points, boxes, 3.0 * np.sqrt(CREASE_K / np.pi) * stats.spacing)
    # crease_faces: the tiles' codes, the cut's rule applied here (no face grown in this process).
    feature, resolved = creases(points, used, delta0, feature, resolved, stats, tree, face_code)
    del delta0, face_code
    feature, resolved = ridge_and_face_lines(points, used, feature, saliency, lines, resolved, stats, tree)
    if stats.slabs and lines is not None and lines.walls is not None:  # slab_labels (as untiled), whole cloud
        clock.done("selection")  # its stage's own time (the selection's clock adds up the rest)
        feature = slab_labels(inputs, points, feature, lines, resolved, params, stats, tree)
        clock.done("slab_labels")
    del lines
    del tree
    saliency = saliency.astype(np.float32)
    release_memory()
    clock.done("selection")
    log.info("tile stages (s, summed over tiles): %s", {k: round(v, 3) for k, v in tile_time.items()})
    if progress is not None:
        progress("selection", 1.0)
    return Detection(
        feature=feature,
        boundary=boundary,
        saliency=saliency,
        boundary_score=score,
        normals=used,
        normals_estimated=params.normals == "estimate",
        params=resolved,
        timings=clock.timings,
        diagnostics=diagnostics_of(n, feature, boundary, params, resolved, stats,
                                   wall_points / n if params.walls == "split" else None),
    )


def _filtered(points: np.ndarray, params: DetectParams, cells, run: MapTiles, stats: CloudStats, clock: Stages,
              progress: Progress | None):
    """The whole cloud's normal filter in tiles (:mod:`featdet.tiling.filter`) and the filtered
    cloud's statistics (:func:`featdet.stages.filtered_stats`, reduced from tiles), as the
    untiled run's: (points, cells, stats, moved, lines, null), the input's when the gate declines (the
    tiles then clip) unless ``declined_walls='slabs'`` moves the points onto their surfaces
    (:mod:`featdet.tiling.slabs`; its moved cloud is then the filtered one). ``moved``: the
    largest displacement of a point by the filter; ``lines``: ``face_edges``'
    :class:`~featdet.stages.FaceLines` from the filter's tiles (None without); ``null``: where the
    tiles clip, ``declined_cut='faces'``'s face points from the slab tiles (None otherwise), as
    :func:`featdet.stages.declined_null`."""
    from ..stages import face_limits, filter_reach
    from .filter import tiled_normal_filter
    from .stats import tiled_cloud_stats

    work, info, lines = tiled_normal_filter(points, params, cells, run, stats.spacing, progress, STATS_SHARE,
                                            filter_reach(params, stats), face_limits(params, stats))
    clock.done("filter")
    log.info("tiled normal filter: sigma_s %.4g, sigma_r %.4g, %d reruns%s", info["sigma_s"], info["sigma_r"],
             info["reruns"], "" if work is not None else " (gate: the tiles clip)")
    declined = (points, cells, dataclasses.replace(stats, normal_scatter=info["sigma_r"]), 0.0, None, None)
    slabs = False
    if work is None and params.declined_walls == "slabs":  # as stages.declined_slabs (featdet.tiling.slabs)
        from .slabs import slab_cell_points, tiled_slabs

        # Smaller cells than the detection's: a slab tile costs more a point (on every backend the same).
        cell = slab_cell_points(params.tile_points, points.shape[0])
        slab_cells = kd_cells(points, cell)  # cell ≤ 0.73 × tile_points: never the detection's cells
        work, slab_info = tiled_slabs(points, params, slab_cells, run, stats.spacing, stats.noise, progress,
                                      STATS_SHARE)
        clock.done("slabs")
        log.info("tiled slabs: %d tiles of at most %d core points, sigma_f %.4g, wall share %.3f, %d reruns",
                 len(slab_cells), cell, slab_info["noise"], slab_info["wall_share"], slab_info["reruns"])
        del slab_cells
        slabs = work is not None
        lines = slab_info.get("lines")  # face_edges: the slab surfaces' lines (the filter's are None: declined)
        declined = (*declined[:5], slab_info.get("null"))  # the cut's face points, where the tiles clip
        if params.declined_lines and lines is not None:  # the clip, with the slab surfaces' lines (as untiled)
            declined = (points, cells, dataclasses.replace(declined[2], tangential_noise=lines.tangential), 0.0,
                        lines, declined[5])
    if work is None:
        return declined
    step = 1 << 20
    moved = max((float(np.sqrt(((work[s : s + step] - points[s : s + step]) ** 2).sum(axis=1).max()))
                 for s in range(0, points.shape[0], step)), default=0.0)
    work_cells = kd_cells(work, params.tile_points)  # the boxes of the filtered points (the tiles' detection)
    # The untiled filtered cloud is in the input's spatial order: the wide noise samples that order.
    new = tiled_cloud_stats(work, params, work_cells, run, progress, (STATS_SHARE, STATS_SHARE), order_of=points)
    clock.done("filtered_stats")
    if slabs and new.noise > 0:  # a moved cloud that still reads noisy is mis-denoised: clip (as untiled)
        if declined[4] is not None:  # declined_lines' lines label the clipped cloud; its walls are none
            declined = (*declined[:4], declined[4]._replace(walls=None), declined[5])
        return declined
    new = dataclasses.replace(new, filtered_from=float(stats.noise), normal_scatter=info["sigma_r"], slabs=slabs,
                              tangential_noise=None if lines is None else lines.tangential)
    return work, work_cells, new, moved, lines, None


def _reconcile_signs(normals: np.ndarray, cells, halo_ids: dict[int, np.ndarray],
                     halo_normals: dict[int, np.ndarray]) -> None:
    """Flip whole tiles so that their normals agree with their neighbours' on the halos.

    A tile's halo points (``halo_ids``) are core points of other tiles (``cells``); the
    sum of the dot products of the two estimates tells whether the tiles' MSTs chose
    opposite signs. Tiles are fixed in breadth-first order from tile 0 (in place, on
    the core normals).
    """
    owner = np.empty(normals.shape[0], dtype=np.int32)
    for i, (ids, _, _) in enumerate(cells):
        owner[ids] = i
    tiles = dict(enumerate(cells))
    agree: dict[tuple[int, int], float] = {}
    for i, halo in halo_ids.items():
        if halo.size == 0:
            continue
        dots = np.einsum("ij,ij->i", halo_normals[i], normals[halo], dtype=np.float64)
        sums = np.bincount(owner[halo], weights=dots, minlength=len(tiles))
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
    for i, (ids, _, _) in tiles.items():
        if sign.get(i, 1.0) < 0:
            normals[ids] *= -1.0


def lean_one_round(delta0: np.ndarray, resolved: ResolvedParams, stats: CloudStats):
    """:func:`featdet.stages.one_round_selection` of ``delta0`` (its ``base_delta`` the same
    array), in less memory: the same rule (the cut or α, the top ``take`` by descending δ⁰,
    ties by index, :func:`featdet.levers.adaptive.top_ranked`; the floor), without the
    copies of δ⁰ and the int64 candidate ids the rounds' code keeps (~0.4 GB at 20M points).
    Returns (feature, saliency, resolved), the saliency being ``delta0`` itself.
    ``tests/test_tiling.py`` holds it equal to ``one_round_selection``.
    """
    if resolved.rounds != 1:
        raise ValueError("lean_one_round needs rounds=1")
    n = int(delta0.size)
    if resolved.alpha_mode == "auto":
        alpha, threshold = auto_cut(delta0, delta0, resolved, stats)
        target = completed_schedule(n, alpha, 1)[-1]
        resolved = dataclasses.replace(resolved, alpha_used=alpha, saliency_threshold_abs=threshold)
    else:
        target = feature_schedule(n, resolved.alpha, 1)[-1]
        resolved = dataclasses.replace(resolved, alpha_used=resolved.alpha)
    feature = np.zeros(n, dtype=bool)
    if target <= 0 or n == 0:
        return feature, delta0, resolved
    ids = np.arange(n, dtype=np.int32 if n < 2**31 else np.int64)
    chosen = top_ranked(ids, delta0, min(int(target), n))
    del ids
    if resolved.min_saliency_abs > 0:
        chosen = chosen[delta0[chosen] > resolved.min_saliency_abs]
    feature[chosen] = True
    return feature, delta0, resolved


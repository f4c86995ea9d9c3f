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
   core and halo and returns a code a core point (:func:`tile_face_codes`: the row's edge,
   within the band of it, smooth), and the cut's rule is applied to them here
   (:func:`featdet.levers.face_creases.face_line_rule`); a face spanning tiles is fitted to
   each tile's part, so a few labels near the faces' lines differ from the untiled run's
   (docs/method.md, *crease_faces in tiles*); every other label is the untiled one.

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
from ..levers.adaptive import completed_schedule, feature_schedule, top_ranked
from ..levers.creases import CREASE_K
from ..levers.face_creases import FACE_K, FACE_ROW_K, face_line_codes
from ..params import DetectParams, ResolvedParams
from ..result import Detection
from .geometry import (Tile, TiledTree, _core_distance, _kth_distance, _outside_distance, _widened,  # noqa: F401
                            certified_tiles, kd_cells, knn_halo_needed, tile_of)
from .maps import dask_map, process_map, release_memory  # noqa: F401 (the map functions, re-exported)
from ..neighbors import build_tree, knn, take_rows
from ..stages import (MAX_NOISE_RADIUS_RATIO, MAX_SCALE_RATIO, CloudStats, Progress, Stages, auto_cut,
                     boundary_points,
                     checked_cloud, creases, denoised, diagnostics_of, face_edge_labels, first_saliency,
                     given_or_computed_stats,
                     neighbourhoods, normals_of, spatially_ordered, thinned_band, weights, _knn_width,
                     _needs_knn)

log = logging.getLogger(__name__)

#: ``map_tiles(fn, tasks) -> results``: ``fn`` applied to every task (an iterable, possibly
#: lazy), results in task order (any iterable).
MapTiles = Callable[[Callable[[Any], Any], Iterable[Any]], Iterable[Any]]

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
    #: ``denoise_mode='normal_filter'`` when the filter ran: ``points`` are the filtered
    #: cloud's (detected as given, not denoised again) and these the input's, for the
    #: boundary score; ``moved``: the most a filtered point moved (the boundary's reach).
    input_points: np.ndarray | None = None
    moved: float = 0.0


@dataclass
class TileResult:
    """A tile's per-core-point results (in the order of its core points' ids).

    ``needed_halo`` is set (and the arrays are None) when the halo was too narrow.
    """

    index: int
    delta0: np.ndarray | None = None
    #: None when it is δ⁰ itself (no wide scale: ``scale_noise`` off or no noise)
    base_delta: np.ndarray | None = None
    normals: np.ndarray | None = None
    halo_normals: np.ndarray | None = None
    boundary_score: np.ndarray | None = None
    boundary: np.ndarray | None = None
    resolved: ResolvedParams | None = None
    needed_halo: float | None = None
    walls: int = 0  # core points on a thin wall (walls='split'), for the diagnostics
    #: ``crease_faces``: the core points' codes (:func:`featdet.levers.face_creases.face_line_codes`,
    #: uint8) from the faces of the tile's core and halo; None when the faces do not run.
    face_code: np.ndarray | None = None
    #: ``crease_faces_narrow``: loose points the core reads whose rows among the loose points are
    #: longer than :func:`face_reach` and reach past the tile (not certified; logged).
    face_loose_rows: int = 0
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
    need their own k nearest neighbours, and so do the neighbours of the normals' PCA);
    with the faces in the tiles (:func:`faces_in_tiles`), a core point's 32-NN row and its
    points' rows (:func:`tile_face_codes`).
    """
    r, move, rb = reach_lengths(params, stats)
    k = _knn_width(params) if _needs_knn(params) else 0
    # The k-th neighbour of an even surface sample lies at ~sqrt(k/pi) spacings; 1.6x
    # covers the sparser spots of a random sample.
    knn_reach = 1.6 * np.sqrt(max(k, 1) / np.pi) * stats.spacing if k else 0.0
    # The faces: a core point's 32-NN row, then its points' rows (17-NN, or among the loose points).
    faces = (1.6 * np.sqrt(FACE_K / np.pi) * stats.spacing + face_reach(stats.spacing)
             if faces_in_tiles(params, stats) else 0.0)
    return float(max(max(r, knn_reach) + 2.0 * move + knn_reach, rb, faces) * 1.05)


def faces_in_tiles(params: DetectParams, stats: CloudStats) -> bool:
    """Whether the tiles compute ``crease_faces``' codes: what :func:`featdet.stages.creases` runs
    the faces on, but the cut (known after the tiles; without one the codes are not read)."""
    return bool(params.crease_faces and params.crease_band > 0 and stats.noise == 0 and stats.filtered_from == 0)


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
    filtered = task.input_points is not None
    if filtered:  # the whole cloud's normal filter ran (featdet.tiling.filter): its points, as they are
        work, work_tree = points, tree
        knn_idx = None if knn_all is None else knn_all[:, : params.k_normals + 1]
        points = take_rows(np.asarray(task.input_points, dtype=np.float64), perm)  # the boundary's
        tree = None if tree is None else build_tree(points)
    else:  # a tile never filters on its own (the filter's scales are the whole cloud's): it clips
        work, work_tree, knn_idx, *_ = denoised(points, knn_all, _clipping(params), stats, tree)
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
    needed = _certify_reach(work if filtered else points, work, knn_orig, knn_idx, task, perm, params, stats,
                            resolved)
    if needed is not None:
        return TileResult(task.index, needed_halo=needed, timings=stages.timings)
    del knn_all, knn_orig, knn_idx  # memory: the faces' rows next
    inverse = np.empty_like(perm)
    inverse[perm] = np.arange(perm.size)
    core = task.core
    back = inverse  # tile-sorted -> tile order (ascending cloud ids)
    face_code = None
    if faces_in_tiles(params, stats):
        face_code, needed, loose_far = tile_face_codes(work, used_normals, work_tree, task.core[perm], task,
                                                       resolved)
        if needed is not None:
            return TileResult(task.index, needed_halo=needed, timings=stages.timings)
        stages.done("faces")
        face_code = face_code[inverse[np.flatnonzero(core)]]  # tile order -> the core's (ascending ids)
    return TileResult(
        index=task.index,
        delta0=delta0[back][core],
        base_delta=None if base_delta is delta0 else base_delta[back][core],  # None: δ⁰ itself
        normals=used_normals[back][core],
        halo_normals=used_normals[back][~core].astype(np.float32),  # only the signs of their sums are read
        boundary_score=score[back][core],
        boundary=boundary[back][core],
        resolved=resolved,
        walls=n_walls,
        face_code=face_code,
        face_loose_rows=loose_far if face_code is not None else 0,
        timings=stages.timings,
    )


class _Uncertified(Exception):
    """A row the faces read is not the whole cloud's: the halo needed."""

    def __init__(self, needed: float):
        super().__init__(needed)
        self.needed = needed


def tile_face_codes(points: np.ndarray, normals: np.ndarray, tree, core: np.ndarray, task: TileTask,
                    resolved: ResolvedParams) -> tuple[np.ndarray | None, float | None, int]:
    """``crease_faces``' codes of a tile's points (:func:`featdet.levers.face_creases.face_line_codes`),
    from the faces grown and fitted over its core and halo, asked of its ``core`` points (a mask):
    (codes of every tile point, 0 off the core; None; the loose rows counted below) or (None, the
    halo needed, 0).

    Certified as the other tile quantities (:func:`featdet.tiling.geometry.knn_halo_needed`): the
    core points' 32-NN rows, and the 17-NN rows of every point of those rows (the growth and the joins
    that decide their faces read them), are the whole cloud's; with ``crease_faces_narrow``, so are the
    rows among the loose points of those points when within :func:`face_reach` (the others counted).
    A face that spans tiles is fitted to the tile's part
    of it (docs/method.md, *crease_faces in tiles*).
    """
    rows = knn(points, FACE_K, tree)
    # knn_halo_needed reads a row's last column only (memory: no copy of the core's rows).
    needed = knn_halo_needed(points, core, rows[core, -1:], task.lo, task.hi, task.halo)
    if needed is not None:
        return None, needed, 0
    read = core.copy()  # the core and its rows' points (in chunks: a row is 128 bytes)
    ids = np.flatnonzero(core)
    for s in range(0, ids.size, 1 << 16):
        read[rows[ids[s : s + (1 << 16)]].ravel()] = True
    del ids
    needed = knn_halo_needed(points, read, rows[read, FACE_ROW_K - 1 : FACE_ROW_K], task.lo, task.hi, task.halo)
    if needed is not None:
        return None, needed, 0
    # crease_faces_narrow grows faces over the loose points' rows among the loose points: those of
    # the points read are certified when they are short (within the reach the first halo allows the
    # rows above); a sparse loose point's row may span the cloud, which no tile short of it certifies:
    # those that reach past the tile are counted (TileResult.face_loose_rows, logged by the job).
    reach = face_reach(resolved.spacing)
    loose_far = [0]

    def certify(loose, loose_rows):
        mine = loose[read[loose]]
        last = loose_rows[read[loose], -1]
        dk = np.linalg.norm(points[last] - points[mine], axis=1)
        short = dk <= reach
        got = knn_halo_needed(points, mine[short], last[short, None], task.lo, task.hi, task.halo)
        if got is not None:
            raise _Uncertified(got)
        far = ~short
        loose_far[0] = int(np.count_nonzero(dk[far] >= _outside_distance(points[mine[far]], task.lo, task.hi,
                                                                            task.halo)))

    unit = resolved.spacing if resolved.length_unit == "spacing" else 1.0
    code = np.zeros(points.shape[0], dtype=np.uint8)
    try:
        code[core] = face_line_codes(points, normals, rows, resolved.crease_band * unit, resolved.spacing,
                                     query=np.flatnonzero(core), smooth=resolved.crease_faces_smooth,
                                     narrow=resolved.crease_faces_narrow, certify=certify)
    except _Uncertified as e:
        return None, e.needed, 0
    return code, None, loose_far[0]


def face_reach(spacing: float) -> float:
    """A 32-NN row and a 17-NN row end to end, generous for a random surface sample (1.6 x the k-th
    neighbour distance of an even one, ~sqrt(k/pi) spacings; 8.8 spacings): the longest row among the
    loose points :func:`tile_face_codes` certifies; :func:`first_halo` adds a 32-NN row to it (a core
    point's row, then its points' rows)."""
    return float(1.6 * (np.sqrt(FACE_K / np.pi) + np.sqrt(FACE_ROW_K / np.pi)) * spacing)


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
    return knn_halo_needed(points, core, knn_all[core], task.lo, task.hi, task.halo)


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
    if task.input_points is not None:
        move = 0.0  # the points are the filtered cloud's, not moved again
    ball = max(resolved.radius_abs, resolved.wide_radius_abs)
    core = task.core[perm]
    dw = _kth_distance(work, knn_idx)[core] if knn_idx is not None else np.zeros(int(core.sum()))
    reach = max(ball, float(dw.max(initial=0.0))) + 2.0 * move
    # The boundary score reads the input points within r_b of a core point's input position:
    # their filtered ones are within r_b + 2·moved of the core's (the box holds the filtered).
    need = max(reach, resolved.boundary_radius_abs + 2.0 * task.moved if resolved.boundary_threshold < 1.0
               else 0.0)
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


def _clipping(params: DetectParams) -> DetectParams:
    return params.model_copy(update={"denoise_mode": "clip"}) if params.denoise_mode == "normal_filter" else params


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
    if stats is not None and params.denoise_mode == "normal_filter":
        params = params.model_copy(update={"denoise_mode": "clip"})  # given statistics: as featdet.detect
    cloud = checked_cloud(cloud, normals)
    points = inputs = cloud.points
    given = cloud.normals if normals is None else np.asarray(normals, dtype=np.float64)
    if params.normals != "input":
        given = None
    n = points.shape[0]
    timings: dict[str, float] = {}
    moved = 0.0
    lines = None  # face_edges: the filter tiles' face lines
    t = time.perf_counter()
    cells = kd_cells(points, params.tile_points)
    run = map_tiles or process_map()
    if stats is None:  # reduced from the tiles' own statistics (featdet.tiling.stats)
        from .stats import tiled_cloud_stats

        stats = tiled_cloud_stats(points, params, cells, run, progress, share=(0.0, STATS_SHARE))
        timings["spacing"] = time.perf_counter() - t
        if params.denoise_mode == "normal_filter" and params.denoise > 0 and stats.noise > 0:
            points, cells, stats, moved, lines = _filtered(points, params, cells, run, stats, timings, progress)
    timings.setdefault("spacing", time.perf_counter() - t)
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

    t = time.perf_counter()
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
    timings["tiles"] = time.perf_counter() - t
    log.info("%d points in %d tiles: %d with halos (first halo %.3g = %.1f spacings), %d reruns",
             n, len(cells), n + sum(h.size for h in halo_ids.values()), halo, halo / stats.spacing, len(reruns))
    if loose_rows:
        log.info("crease_faces_narrow: %d loose points' rows among the loose points reach past their tile "
                 "(longer than the faces' reach: the tile's loose points decide)", loose_rows)
    t = time.perf_counter()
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
        cut_stats = dataclasses.replace(stats, cut=auto_cut(delta0, base_delta, resolved, stats)[1])
    del base_delta
    feature, saliency, resolved = lean_one_round(delta0, resolved, cut_stats)
    release_memory()
    # The crease test reads the k-NN of the points near the cut, the ridge test the balls
    # around each feature (of the filtered points when the filter ran, as the untiled run):
    # both asked tile by tile (one tile's grid or KD-tree at a time, not the whole cloud's).
    tree = TiledTree(points, boxes, 3.0 * np.sqrt(CREASE_K / np.pi) * stats.spacing)
    # crease_faces: the tiles' codes, the cut's rule applied here (no face grown in this process).
    feature, resolved = creases(points, used, delta0, feature, resolved, stats, tree, face_code)
    del delta0, face_code
    feature, resolved = face_edge_labels(feature, lines, resolved)
    del lines
    feature = thinned_band(points, used, feature, saliency, resolved, stats, tree)
    del tree
    saliency = saliency.astype(np.float32)
    release_memory()
    timings["selection"] = time.perf_counter() - t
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
        timings=timings,
        diagnostics=diagnostics_of(n, feature, boundary, params, resolved, stats,
                                   wall_points / n if params.walls == "split" else None),
    )


def _filtered(points: np.ndarray, params: DetectParams, cells, run: MapTiles, stats: CloudStats,
              timings: dict[str, float], progress: Progress | None):
    """The whole cloud's normal filter in tiles (:mod:`featdet.tiling.filter`) and the filtered
    cloud's statistics (:func:`featdet.stages.filtered_stats`, reduced from tiles), as the
    untiled run's: (points, cells, stats, moved, lines), the input's when the gate declines (the
    tiles then clip) unless ``declined_walls='slabs'`` moves the points onto their surfaces
    (:mod:`featdet.tiling.slabs`; its moved cloud is then the filtered one). ``moved``: the
    largest displacement of a point by the filter; ``lines``: ``face_edges``' :class:`~featdet.stages.FaceLines` from the filter's tiles (None without)."""
    from ..stages import face_limits, filter_reach
    from .filter import tiled_normal_filter
    from .stats import tiled_cloud_stats

    t = time.perf_counter()
    work, info, lines = tiled_normal_filter(points, params, cells, run, stats.spacing, progress, STATS_SHARE,
                                            filter_reach(params, stats), face_limits(params, stats))
    timings["filter"] = time.perf_counter() - t
    log.info("tiled normal filter: sigma_s %.4g, sigma_r %.4g, %d reruns%s", info["sigma_s"], info["sigma_r"],
             info["reruns"], "" if work is not None else " (gate: the tiles clip)")
    declined = (points, cells, dataclasses.replace(stats, normal_scatter=info["sigma_r"]), 0.0, None)
    slabs = False
    if work is None and params.declined_walls == "slabs":  # as stages.declined_slabs (featdet.tiling.slabs)
        from .slabs import tiled_slabs

        t = time.perf_counter()
        work, slab_info = tiled_slabs(points, params, cells, run, stats.spacing, stats.noise, progress, STATS_SHARE)
        timings["slabs"] = time.perf_counter() - t
        log.info("tiled slabs: sigma_f %.4g, wall share %.3f, %d reruns", slab_info["noise"],
                 slab_info["wall_share"], slab_info["reruns"])
        slabs = work is not None
    if work is None:
        return declined
    t = time.perf_counter()
    step = 1 << 20
    moved = max((float(np.sqrt(((work[s : s + step] - points[s : s + step]) ** 2).sum(axis=1).max()))
                 for s in range(0, points.shape[0], step)), default=0.0)
    work_cells = kd_cells(work, params.tile_points)  # the boxes of the filtered points (the tiles' detection)
    # The untiled filtered cloud is in the input's spatial order: the wide noise samples that order.
    new = tiled_cloud_stats(work, params, work_cells, run, progress, (STATS_SHARE, STATS_SHARE), order_of=points)
    timings["filtered_stats"] = time.perf_counter() - t
    if slabs and new.noise > 0:  # a moved cloud that still reads noisy is mis-denoised: clip (as untiled)
        return declined
    new = dataclasses.replace(new, filtered_from=float(stats.noise), normal_scatter=info["sigma_r"], slabs=slabs,
                              tangential_noise=None if lines is None else lines.tangential)
    return work, work_cells, new, moved, lines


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


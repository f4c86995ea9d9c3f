"""A detection tile of a tiled run (:mod:`featdet.tiling.run`): its task, its run and its halo's
certificate.

:func:`run_tile` detects a tile's core plus its halo with the whole cloud's statistics and
returns per core point what the caller reduces (δ⁰, the base-scale δ, boundary scores,
normals and, with ``crease_faces`` on a noise-free cloud, :func:`tile_face_codes`). A tile
is *certified* when every point a core point's results read lies in the tile with the
whole cloud's k nearest neighbours (:func:`_certify_knn`, :func:`_certify_reach`); else
it returns the halo it needs and the caller reruns it wider.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from ..cloud import PointCloud
from ..levers.face_creases import FACE_K, FACE_ROW_K, face_line_codes
from ..neighbors import build_tree, knn, take_rows
from ..params import DetectParams, ResolvedParams
from ..stages import (CloudStats, Stages, ball_radius, boundary_points, denoised,
                      first_saliency, given_or_computed_stats, neighbourhoods, normals_of, spatially_ordered,
                      weights, wide_scale_ratio, _knn_width, _needs_knn)
from .geometry import _core_distance, _kth_distance, _outside_distance, _widened, knn_halo_needed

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
    r = ball_radius(resolved, params, stats.noise)
    r *= wide_scale_ratio(params, stats, resolved.spacing)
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

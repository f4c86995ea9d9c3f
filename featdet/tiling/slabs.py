"""``declined_walls='slabs'`` in a tiled cloud: the whole-region slabs where the filter tiles decline.

:func:`featdet.stages.declined_slabs` moves a declined cloud's points onto their own surfaces
(:func:`featdet.levers.slabs.slab_projected`). Its steps are local except three gates (and ``face_edges``' σ_t), which
the tiles' results reduce to the untiled figures:

=================================  ===============================  ==========================
step                               per tile (core + halo)           reduction (the caller)
=================================  ===============================  ==========================
normals, regions, surfaces         65-NN PCA normals, regions over  –
                                   the (k_normals+1)-NN rows,
                                   each region's one-surface or
                                   slab fit
σ_f (1.4826 × median |residual|)   the residuals of its core points  median of the gathered
                                   on its own surfaces               residuals (one tile: the
                                                                     untiled σ_f)
kept surfaces, joins, moves        with the caller's σ_f; the        –
                                   second pass's planes over its
                                   points of no surface
                                   (``strip_surfaces``); the
                                   outline points kept at their
                                   input (``outline_points``)
``face_edges``' face-pair lines    its core points' distances and    distances in cloud order;
                                   short-pair counts on its          σ_t from the summed counts
                                   surfaces                          (``assembled_face_lines``)
wall share ≥ ``SLAB_WALL_SHARE``   core points moved onto a slab     sum / N
                                   side
the moved cloud's σ̂ reads 0        –                                 :func:`featdet.tiling.stats.tiled_cloud_stats`
                                                                     of the moved cloud (the
                                                                     filtered statistics)
=================================  ===============================  ==========================

Two passes over the tiles (*residuals*, then *moves* with σ_f), each growing and fitting the
tile's regions (the second repeats the first's fits: a tile holds no state between passes).
A region that spans tiles is fitted to each tile's part of it, as the filter tiles' faces
(:mod:`featdet.tiling.filter`): this is the documented difference from an untiled run (the
regions' growth and fits at a tile's cut differ; a part smaller than ``SLAB_NEIGHBOURS`` points
is not fitted, and a part's slab test reads fewer heights). The second pass's planes are grown among the tile's points of no surface and fitted to what
the tile holds of them, as the first pass's regions. A core point's move and face-pair distance read its own
17-NN row (the join) and the faces of its row's points, whose regions were grown with their
65-NN normals: each tile certifies that every point within one hop of its core has the whole
cloud's 65 nearest neighbours (:func:`featdet.tiling.geometry.knn_halo_needed`), else it asks
for a wider halo.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..cloud import PointCloud
from ..levers.slabs import (SLAB_NEIGHBOURS, SLAB_WALL_SHARE, kept_surfaces, outline_points, slab_moved,
                            slab_regions, slab_surfaces, strip_surfaces, surface_noise, wide_planes)
from ..levers.nullcut import face_interior
from ..levers.tangential import TangentialCounts
from ..neighbors import knn
from ..params import DetectParams
from ..levers.slabedges import wall_ids
from ..stages import Progress, SlabWalls, assembled_face_lines, core_face_lines, spatially_ordered
from .filter import closure
from .geometry import TILE_HALO_FACTOR, certified_tiles, knn_halo_needed
from .maps import release_memory

#: A slab tile's cost a point over a detection tile's on the numba backend, whose detection costs
#: the least a point of any backend (service/memory.py: ``SLAB_TILE_PER_POINT`` 550 B over the numba
#: ``per_point`` 400 B): so the slab cells of :func:`slab_cell_points` hold on every backend.
SLAB_TILE_COST_RATIO = 1.375


def slab_cell_points(tile_points: int, points: int) -> int:
    """The most core points of a slab tile's kd cell in a tiled run of ``points`` points with
    ``tile_points``: a slab tile (``TILE_HALO_FACTOR`` times that many points) then costs no more
    than a detection tile (``TILE_HALO_FACTOR`` × ``tile_points`` points, at most ``points``) on
    any backend, :data:`SLAB_TILE_COST_RATIO` times as much a point. That is the detection tile's
    points / (``SLAB_TILE_COST_RATIO`` × ``TILE_HALO_FACTOR``), at most ``tile_points``, rounded
    down to two significant digits (~0.72 × ``tile_points`` when the cloud holds a whole detection
    tile). The backend does not enter: the cells, and so the tiled labels, are the same on both."""
    detection = min(points, int(TILE_HALO_FACTOR * tile_points))  # a detection tile's points
    cell = min(int(detection / (SLAB_TILE_COST_RATIO * TILE_HALO_FACTOR)), tile_points)
    if cell < 1:  # a cloud of fewer points than one slab tile's halo factor
        return 1
    step = 10 ** max(len(str(cell)) - 2, 0)
    return cell // step * step


@dataclass(frozen=True)
class SlabTask:
    """A slab tile: its points (core + halo, ascending cloud ids); ``noise`` (σ̂ of the input)
    and ``height`` (the growth's limit, ``denoise`` × σ̂); ``sigma_f`` None: pass 1 (the core's
    residuals), else pass 2 (the core's moved positions)."""

    index: int
    points: np.ndarray
    core: np.ndarray
    lo: np.ndarray
    hi: np.ndarray
    halo: float
    params: DetectParams
    height: float
    sigma_f: float | None = None


@dataclass
class SlabResult:
    """Per core point values (in the order of the tile's core ids), or the halo needed."""

    index: int
    residuals: np.ndarray | None = None  # pass 1: the core surface points' residuals
    points: np.ndarray | None = None  # pass 2: the core's moved positions
    walls: int = 0  # pass 2: core points moved onto a slab side
    needed_halo: float | None = None
    #: pass 2, ``face_edges``: the core points' face-pair distances and short-pair counts (σ_t).
    face_distance: np.ndarray | None = None
    tangential: TangentialCounts | None = None
    #: pass 2, ``declined_cut='faces'``: whether each core point's whole row lies on one of the tile's
    #: surfaces as fitted (:func:`featdet.levers.nullcut.face_interior`).
    interior: np.ndarray | None = None
    #: pass 2, ``slab_labels``: each core point's wall among the tile's surfaces as fitted
    #: (:func:`featdet.levers.slabedges.wall_ids`, tile-local ids) and whether it is a rim point kept at its input.
    wall: np.ndarray | None = None
    rim: np.ndarray | None = None


def run_slab_tile(task: SlabTask) -> SlabResult:
    """One slab tile (module level: picklable for process pools and Dask)."""
    params = task.params
    points, perm, _, tree = spatially_ordered(PointCloud.from_arrays(task.points, None), None)
    n = points.shape[0]
    wide = knn(points, min(max(SLAB_NEIGHBOURS, params.k_normals + 1), n), tree)
    # The rows the untiled run grows over (its k_normals + 1), a copy: `del wide` then frees the wide rows.
    rows = np.ascontiguousarray(wide[:, : params.k_normals + 1])
    core = task.core[perm]
    reach = closure(rows, core, 1)  # the core's rows' points: their normals read their 65 nearest
    # The wide rows' last column (with k_normals + 1 > 65 the rows themselves are the wider ones): the
    # certificate reads the k-th distance only (a copy of every column would be the tile's largest array).
    needed = knn_halo_needed(points, reach, wide[reach, -1:], task.lo, task.hi, task.halo)
    if needed is not None:
        return SlabResult(task.index, needed_halo=needed)
    wide_cen, nrm = wide_planes(points, wide[:, :SLAB_NEIGHBOURS])
    label = slab_regions(points, rows, task.height, wide[:, :SLAB_NEIGHBOURS], normals=nrm)
    # Pass 2: the outline points (their rows' centroids; a core point's rows are certified).
    keep = None if task.sigma_f is None else outline_points(points, rows, wide[:, :SLAB_NEIGHBOURS], wide_cen, nrm)
    del wide, wide_cen, nrm
    surfaces = slab_surfaces(points, label, task.height, SLAB_NEIGHBOURS)
    del label
    if task.sigma_f is None:
        return SlabResult(task.index, residuals=np.concatenate(
            [sf[4][core[sf[0]]] for sf in surfaces] + [np.zeros(0)]))
    face, cen, frm, coef, partner = kept_surfaces(n, surfaces, task.sigma_f)
    del surfaces
    # The second pass over the tile's points of no surface (its regions grown among them alone).
    face, cen, frm, coef, partner = strip_surfaces(points, rows, face, cen, frm, coef, partner, task.sigma_f,
                                                   task.height)
    moved, _, sided, target = slab_moved(points, rows, face, cen, frm, coef, partner, task.sigma_f, keep)
    walls = int(np.count_nonzero(core[sided]))
    lines = {}
    inverse = np.empty_like(perm)
    inverse[perm] = np.arange(perm.size)
    mine = inverse[np.flatnonzero(task.core)]  # the core points, in tile order
    if params.face_edges != "off":  # stages.core_face_lines of the core points (their rows are certified)
        distance, counts, _ = core_face_lines(points, target, rows, cen, frm, coef, core=mine)
        lines = {"face_distance": distance, "tangential": counts}
    if params.declined_cut == "faces" and params.alpha_mode == "auto":  # stages.declined_null's rows, the core's
        lines["interior"] = face_interior(face, rows[mine], mine)
    if params.slab_labels != "off" and params.face_edges != "off":  # declined_slabs' walls (on the lines)
        lines["wall"] = wall_ids(face, partner)[mine]
        lines["rim"] = np.zeros(mine.size, dtype=bool) if keep is None else keep[mine]
    back = np.empty_like(moved)
    back[perm] = moved  # tile order: ascending cloud ids
    return SlabResult(task.index, points=back[task.core], walls=walls, **lines)


def first_slab_halo(params: DetectParams, spacing: float) -> float:
    """A halo for the 65-NN (or wider ``k_normals`` + 1) rows of the points one ``k_normals`` + 1 hop
    out (~√(k/π) spacings a row on an even surface sample, 1.2x for a random one). Reruns cover the rest."""
    k = params.k_normals + 1
    return float(1.2 * (np.sqrt(k / np.pi) + np.sqrt(max(SLAB_NEIGHBOURS, k) / np.pi)) * spacing)


def tiled_slabs(points: np.ndarray, params: DetectParams, cells, map_tiles, spacing: float, noise: float,
                progress: Progress | None = None, at: float = 0.0) -> tuple[np.ndarray | None, dict]:
    """:func:`featdet.levers.slabs.slab_projected` of the whole cloud ``points`` (the input, its
    σ̂ ``noise``, ``spacing`` sizing the first halos) in the tiles ``cells`` through ``map_tiles``,
    with :func:`featdet.stages.declined_slabs`' wall-share gate: the moved points (cloud order),
    or None when slab sides hold less than ``SLAB_WALL_SHARE`` of the points (the caller clips).
    The moved cloud's σ̂ test is the caller's (its filtered statistics). Also a dict of figures
    (σ_f, wall share, reruns) for the log, and (``face_edges``) ``lines``: the slab surfaces'
    :class:`~featdet.stages.FaceLines` from the tiles' cores (σ_n = σ_f), as
    :func:`featdet.stages.declined_slabs` returns them (also when the gate declines: the caller's
    ``declined_lines`` reads them on the clipped cloud); with ``declined_cut='faces'``, ``null``: the
    points whose whole row lies on one surface as its tile fitted it (cloud order; absent when none
    does), :func:`featdet.stages.declined_null`'s, which the caller's cut reads where it clips."""
    n = points.shape[0]
    height = params.denoise * noise
    info = {"noise": 0.0, "wall_share": 0.0, "reruns": 0}
    if not (noise > 0 and height > 0) or n == 0:
        return None, info
    halo = first_slab_halo(params, spacing)
    residuals: list[np.ndarray] = []

    def run(sigma_f, on_result):
        reruns: list[int] = []

        def make_task(i, tile, _mine):
            return SlabTask(i, points[tile.ids], tile.core, tile.lo, tile.hi, tile.halo, params, height, sigma_f)

        for ids, res in certified_tiles(points, cells, halo, run_slab_tile, make_task, map_tiles, None,
                                        "slab tiles", reruns):
            on_result(ids, res)
            del res
            release_memory()
            if progress is not None:
                progress("filter", at)
        info["reruns"] += len(reruns)

    run(None, lambda ids, res: residuals.append(res.residuals))
    surfaced = sum(r.size for r in residuals)
    sigma_f = surface_noise(residuals)
    del residuals
    info["noise"] = sigma_f
    if surfaced == 0:  # no surface: no slab side, as the untiled run
        return None, info
    work = np.empty((n, 3))
    walls = [0]
    lines = params.face_edges != "off"
    distance = np.full(n, np.inf) if lines else None
    counts: list[TangentialCounts] = []
    interior = np.zeros(n, dtype=bool) if params.declined_cut == "faces" and params.alpha_mode == "auto" else None
    # slab_labels: each point's wall, unique over the tiles (a wall that spans tiles is one wall a tile part:
    # a ball across a cut sees two walls and keeps its feature), and the rim points.
    wall = np.full(n, -1, dtype=np.int64) if params.slab_labels != "off" and lines else None
    rim = np.zeros(n, dtype=bool) if wall is not None else None

    def moved(ids, res):
        work[ids] = res.points
        walls[0] += res.walls
        if lines:
            distance[ids] = res.face_distance
            counts.append(res.tangential)
        if interior is not None:
            interior[ids] = res.interior
        if wall is not None:
            wall[ids] = np.where(res.wall >= 0, (np.int64(res.index) << 32) + res.wall, -1)
            rim[ids] = res.rim

    run(sigma_f, moved)
    info["wall_share"] = walls[0] / n
    if lines:  # declined too (the caller clips): with declined_lines the lines still label
        info["lines"] = assembled_face_lines(distance, sigma_f, counts)
    if interior is not None and interior.any():  # declined_cut='faces': the null, where the caller clips
        info["null"] = interior
    if info["wall_share"] < SLAB_WALL_SHARE:
        return None, info
    if wall is not None:  # the walls only where the slabs replace the clip, as stages.declined_slabs
        info["lines"] = info["lines"]._replace(walls=SlabWalls(wall, rim))
    return work, info

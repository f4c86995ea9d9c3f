"""The normal filter of a tiled cloud (``denoise_mode='normal_filter'``): the untiled points, exactly.

:func:`featdet.levers.denoise.normal_filtered` reads two whole-cloud scales and a gate,
then iterates over the kNN rows:

- σ_s, the median distance to the k-th neighbour, over every point;
- σ_r, the median sign-aligned neighbour normal difference (of the PCA normals) over
  the rows of every :func:`~featdet.levers.denoise.scatter_every`-th point of the cloud's
  *spatial order* (:func:`featdet.neighbors.spatial_order`), and the gate σ_r ≤ sin 15°
  (:data:`~featdet.levers.denoise.SEPARABLE_SCATTER`; past it the detection clips);
- ``NORMAL_ITERS`` normal and ``POSITION_ITERS`` position iterations, each a point's
  neighbours' values of the step before.

Here, through the same map function as the tiles' detection (:mod:`featdet.tiling.maps`),
one tile's points (core and halo) to a task:

1. pass *scales*: each tile returns the k-th distances of its core points and the normal
   differences of its core points that are among the sampled ones (the caller computes
   the whole cloud's spatial order, an O(N) sort, and sends each tile the indices of its
   sampled points, as :mod:`featdet.tiling.stats` does for the ``wide`` noise). The
   medians of the gathered values are σ_s and σ_r: those of the untiled run (a median
   depends on the multiset only), and so is the gate;
2. pass *filter*: each tile runs the iterations with the caller's σ_s and σ_r and returns
   its core points' filtered positions. A core point's result reads the kNN rows of the
   points up to H = ``NORMAL_ITERS + POSITION_ITERS`` hops from it (the PCA normals one
   row further, the positions one more): the tile certifies that every point within H hops
   of its core (the closure of its own rows) has the whole cloud's k nearest neighbours
   (its k-th distance below its distance to the outside of the tile, as
   :func:`featdet.tiling.tile._certify_knn`), else it asks for a wider halo. With
   ``denoise_faces`` the tile then fits its faces; with ``face_edges`` too it returns its
   core's face-pair distances and its parts of the two noise figures, which the caller
   reduces (:func:`tiled_normal_filter`).

The filtered cloud is assembled in the caller's memory (24 bytes a point, beside the
input's: the tiles' detection reads both, the filtered points for everything and the input
ones for the boundary score, as the untiled run does).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..cloud import PointCloud
from ..levers.denoise import (NORMAL_ITERS, POSITION_ITERS, SEPARABLE_SCATTER, filter_iterations,
                              kth_distances, local_planes, neighbour_differences, scatter_every)
from ..levers.faces import face_projected, noise_of_heights
from ..levers.tangential import TangentialCounts
from ..neighbors import knn, spatial_order
from ..params import DetectParams
from ..stages import FaceLines, Progress, _knn_width, assembled_face_lines, core_face_lines, spatially_ordered
from .geometry import _core_distance, certified_tiles, knn_halo_needed
from .maps import release_memory

#: Hops of the kNN graph a filtered position depends on (its rows must be the cloud's).
HOPS = NORMAL_ITERS + POSITION_ITERS


@dataclass(frozen=True)
class FilterTask:
    """A filter tile: its points (core + halo, ascending cloud ids) and what to compute.

    ``scales`` None: pass 1 (σ_s and σ_r's values; ``sample``: indices into ``points`` of
    the sampled core points); else (σ_s, σ_r, reach): pass 2, the filtered core positions
    (reach: :func:`featdet.stages.filter_reach`, None without a limit).
    """

    index: int
    points: np.ndarray
    core: np.ndarray
    lo: np.ndarray
    hi: np.ndarray
    halo: float
    params: DetectParams
    scales: tuple[float, float, float | None] | None = None
    sample: np.ndarray | None = None
    faces: tuple[float, float] | None = None  # denoise_faces: (σ̂ of the input, height limit)
    face_lines: bool = False  # face_edges: the core's face-pair distances and noise figures too


@dataclass
class FilterResult:
    """Per core point values (in the order of the tile's core ids), or the halo needed."""

    index: int
    kth: np.ndarray | None = None
    differences: np.ndarray | None = None
    points: np.ndarray | None = None
    needed_halo: float | None = None
    hops_reach: float = 0.0  # the farthest point (from the core box) whose rows were read
    #: ``face_edges``: the core points' face-pair distances, the heights of those on a face
    #: (σ_n's median is over all of them) and their short-pair counts (σ_t).
    face_distance: np.ndarray | None = None
    face_heights: np.ndarray | None = None
    tangential: TangentialCounts | None = None
    #: ``face_edges_smooth``: whether each core point's row lies on faces with no sharp pair.
    face_smooth: np.ndarray | None = None


#: Rows :func:`closure` gathers at a time (its memory: a chunk's ids, not a copy of every front row's).
CLOSURE_CHUNK = 1 << 16


def closure(rows: np.ndarray, start: np.ndarray, hops: int) -> np.ndarray:
    """The points within ``hops`` steps of ``start`` (a mask) along the kNN ``rows``."""
    reach = start.copy()
    front = np.flatnonzero(start)
    for _ in range(hops):
        hit = np.zeros_like(reach)
        for s in range(0, front.size, CLOSURE_CHUNK):
            hit[rows[front[s : s + CLOSURE_CHUNK]]] = True
        hit &= ~reach
        front = np.flatnonzero(hit)
        if front.size == 0:
            break
        reach |= hit
    return reach


def run_filter_tile(task: FilterTask) -> FilterResult:
    """One filter tile (module level: picklable for process pools and Dask)."""
    params = task.params
    points, perm, _, tree = spatially_ordered(PointCloud.from_arrays(task.points, None), None)
    # The rows the untiled run filters with: the first k_normals + 1 of its one kNN query.
    rows = knn(points, _knn_width(params), tree)[:, : params.k_normals + 1]
    core = task.core[perm]
    reach = closure(rows, core, 1 if task.scales is None else HOPS)
    needed = knn_halo_needed(points, reach, rows[reach], task.lo, task.hi, task.halo)
    if needed is not None:
        return FilterResult(task.index, needed_halo=needed)
    far = float(np.max(_core_distance(points[reach], task.lo, task.hi), initial=0.0))
    _, nrm = local_planes(points, rows)
    if task.scales is None:
        inverse = np.empty_like(perm)
        inverse[perm] = np.arange(perm.size)
        sampled = inverse[task.sample] if task.sample is not None else np.zeros(0, dtype=np.int64)
        diffs = neighbour_differences(nrm, rows[sampled], nrm[sampled])
        return FilterResult(task.index, kth=kth_distances(points, rows)[core], differences=diffs, hops_reach=far)
    sigma_s, sigma_r, height_reach = task.scales
    moved, nrm = filter_iterations(points.copy(), rows, nrm, sigma_s, sigma_r, reach=height_reach)
    lines = {}
    if task.faces is not None:  # the tile's faces: grown over its core and halo, fitted to what it holds
        moved, info = face_projected(points, moved, nrm, rows, *task.faces, count=core if task.face_lines else None)
        if task.face_lines:  # stages.core_face_lines of the core points (their rows' rows are certified)
            inverse = np.empty_like(perm)
            inverse[perm] = np.arange(perm.size)
            mine = inverse[np.flatnonzero(task.core)]  # the core points, in tile order
            # face_edges_fit='input': the lines of the tile's faces refitted to the input positions it holds.
            distance, counts, smooth = core_face_lines(points, info["face"], rows, info["centroids"], info["frames"],
                                                       info["coefs"], core=mine, smooth=params.face_edges_smooth,
                                                       refit=params.face_edges_fit == "input",
                                                       support=info["noise"] if params.face_edges_support == "dihedral"
                                                       else None)
            lines = {"face_distance": distance, "face_heights": info["heights"], "tangential": counts,
                     "face_smooth": smooth}
    back = np.empty_like(moved)
    back[perm] = moved  # tile order: ascending cloud ids
    return FilterResult(task.index, points=back[task.core], hops_reach=far, **lines)


def first_filter_halo(params: DetectParams, spacing: float, hops: int) -> float:
    """A halo for rows ``hops`` steps out: each step at most a k-th neighbour distance
    (~√(k/π) spacings on an even surface sample; 1.2x for a random one). Reruns cover the rest."""
    k = params.k_normals + 1
    return float((hops + 1) * 1.2 * np.sqrt(k / np.pi) * spacing)


def _run_pass(points, cells, halo, params, map_tiles, scales, sample, on_result, faces=None):
    reruns: list[int] = []
    lines = faces is not None and params.face_edges != "off"

    def make_task(i, tile, mine):
        return FilterTask(i, points[tile.ids], tile.core, tile.lo, tile.hi, tile.halo, params, scales, mine, faces,
                          lines)

    for ids, res in certified_tiles(points, cells, halo, run_filter_tile, make_task, map_tiles, sample,
                                    "filter tiles", reruns):
        on_result(ids, res)
        del res
        release_memory()
    return len(reruns)


def tiled_normal_filter(points: np.ndarray, params: DetectParams, cells, map_tiles, spacing: float,
                        progress: Progress | None = None, at: float = 0.0,
                        height_reach: float | None = None,
                        faces: tuple[float, float] | None = None
                        ) -> tuple[np.ndarray | None, dict, FaceLines | None]:
    """:func:`featdet.levers.denoise.normal_filtered` of the whole cloud ``points``, in the
    tiles ``cells`` through ``map_tiles``: the filtered points (cloud order), or None when
    the gate declines (σ_r > sin 15°: the detection clips). Also a dict of figures (σ_s,
    σ_r, reruns) for the log. ``spacing`` (the input's) sizes the first halos; ``progress``
    is called as ``("filter", at)`` after each tile (a caller's cancel checks come there);
    ``height_reach``: the position update's height limit (:func:`featdet.stages.filter_reach`).
    ``faces``: (σ̂ of the input, height limit) of ``denoise_faces``, None without it. Each
    tile then moves its filtered points onto the faces grown over its core and halo
    (:func:`featdet.levers.faces.face_projected`): a face that spans tiles is fitted to each
    tile's part of it, so the positions differ from an untiled run's by that fit's error
    (~σ̂/√(points of the part)), and a few labels at the cut may differ. The whole cloud's
    faces would need its kNN rows in one process (~136 bytes a point), which tiling avoids.

    With the faces and ``face_edges``, also the :class:`~featdet.stages.FaceLines` of
    :func:`featdet.stages.face_lines` (else None): each core point's distance to its row's
    face-pair line, from its tile's faces (8 bytes a point in the caller), σ_n the median of
    the heights of every core face point (gathered, as σ_r's differences) and σ_t from the
    cores' short-pair counts summed (:func:`featdet.levers.tangential.tangential_bound`): the
    whole cloud's figures for the tiles' faces.
    """
    n = points.shape[0]
    perm = spatial_order(points)
    sample = np.sort(perm[:: scatter_every(n)])  # the rows normal_scatter reads, as cloud ids
    del perm
    kth = np.empty(n)
    diffs: list[np.ndarray] = []

    def scales_of(ids, res):
        kth[ids] = res.kth
        diffs.append(res.differences)
        if progress is not None:
            progress("filter", at)

    reruns = _run_pass(points, cells, first_filter_halo(params, spacing, 1), params, map_tiles, None, sample,
                       scales_of)
    del sample
    sigma_s = float(np.median(kth))
    del kth
    gathered = np.concatenate(diffs) if diffs else np.zeros(0)
    del diffs
    sigma_r = float(np.median(gathered)) if gathered.size else 0.0
    del gathered
    info = {"sigma_s": sigma_s, "sigma_r": sigma_r, "reruns": reruns}
    if sigma_r > SEPARABLE_SCATTER:
        return None, info, None
    if not (sigma_s > 0 and sigma_r > 0):
        return np.array(points, dtype=np.float64), info, None  # nothing moves (normal_filtered's copy)
    work = np.empty((n, 3))
    lines = faces is not None and params.face_edges != "off"
    distance = np.full(n, np.inf) if lines else None
    smooth = np.zeros(n, dtype=bool) if lines and params.face_edges_smooth else None
    heights: list[np.ndarray] = []
    counts: list[TangentialCounts] = []

    def filtered(ids, res):
        work[ids] = res.points
        if lines:
            distance[ids] = res.face_distance
            if smooth is not None:
                smooth[ids] = res.face_smooth
            heights.append(res.face_heights)
            counts.append(res.tangential)
        if progress is not None:
            progress("filter", at)

    reach = []
    info["reruns"] += _run_pass(points, cells, first_filter_halo(params, spacing, HOPS), params, map_tiles,
                                (sigma_s, sigma_r, height_reach), None, lambda ids, res: (filtered(ids, res),
                                                                           reach.append(res.hops_reach)),
                                faces)
    info["hops_reach"] = max(reach, default=0.0)
    if not lines:
        return work, info, None
    noise = noise_of_heights(np.concatenate(heights) if heights else np.zeros(0))
    del heights
    return work, info, assembled_face_lines(distance, noise, counts, smooth)

"""The whole method: normals, saliency, structure-to-detail rounds, boundaries.

Algorithm 1, as read in METHOD.md: the loop runs while |F| < α·M and z < rounds.
Round z computes δ_i = k_i·D_i on Ωᶻ(p_i) for the candidates V, moves the top
α·M/2 (first round) or α·M/4 (later rounds) into F and the bottom γ·|V| out of V,
then splits the neighbourhoods of the points still in V. No split follows the last
round.

:func:`detect` runs the stages of :mod:`featdet.stages` in order. The accuracy levers
(docs/method.md, "Accuracy levers") sit inside the stage they change: the noise
estimate σ̂ (spacing and noise), the noise-clipped projection of the points
(denoising, :mod:`featdet.levers.denoise`), a radius that may grow with σ̂ (neighbourhoods),
the weight's statistic (weights), a second, wider scale at which a point must also be
salient (first saliency, :func:`featdet.saliency.multiscale_saliency`) and α chosen
from the first-round saliency (selection, :func:`featdet.stages.auto_cut`). With the
``paper`` preset every lever is off and the pipeline is the paper's.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from ._pages import small_pages
from .cloud import PointCloud
from .neighbors import forget_grids, take_rows
from .params import DetectParams, parse_params
from .result import Detection
from .levers.sheets import wall_rows_only
from .stages import (MAX_NOISE_RADIUS_RATIO, MAX_SCALE_RATIO, MIN_POINTS, CloudStats, Progress, Stages,
                     boundary_points, checked_cloud, cloud_stats, creases, denoised, diagnostics_of, face_codes,
                     feature_schedule,
                     filtered_stats,
                     first_saliency, local_frame,
                     neighbourhoods, normals_of, ridge_and_face_lines, selection, slab_labels, spatially_ordered,
                     statistics_and_face_rows, structure_to_detail, weights)

__all__ = ["detect", "CloudStats", "cloud_stats", "feature_schedule", "structure_to_detail",
           "MIN_POINTS", "MAX_SCALE_RATIO", "MAX_NOISE_RADIUS_RATIO"]


def detect(
    cloud: PointCloud | np.ndarray,
    params: DetectParams | dict | None = None,
    stats: CloudStats | None = None,
    *,
    normals: np.ndarray | None = None,
    progress: Progress | None = None,
    map_tiles=None,
) -> Detection:
    """Detect feature and boundary points of a point cloud.

    Parameters
    ----------
    cloud : PointCloud or ndarray, shape (N, 3)
    params : DetectParams or dict, optional
        Validated with :func:`featdet.params.parse_params`; defaults when omitted.
    stats : CloudStats, optional
        The cloud's spacing and noise (and auto cut); computed from ``cloud`` when
        omitted. Pass :func:`featdet.stages.cloud_stats` of a whole cloud to detect
        a part of it with the whole cloud's statistics.
        Given statistics are used as given, so ``denoise_mode='normal_filter'`` (whose
        filtered cloud has statistics of its own) then denoises with ``'clip'``.
    normals : ndarray, shape (N, 3), optional
        Input normals for ``normals='input'`` (overrides ``cloud.normals``).
    progress : callable(stage: str, fraction: float), optional
        Called after each stage with the share of the run done.
    map_tiles : callable(fn, tasks) -> results, optional
        With ``tile_points``: how the tiles run (:func:`featdet.tiling.process_map`, a
        local process pool, by default; ``map`` runs them here one at a time).

    Returns
    -------
    Detection

    Raises
    ------
    ParameterError, CloudFormatError, CloudTooSmallError
    """
    with small_pages():  # memory first touch: featdet._pages
        return _detect(cloud, params, stats, normals, progress, map_tiles)


def _detect(cloud, params, stats, normals, progress, map_tiles) -> Detection:
    params = params if isinstance(params, DetectParams) else parse_params(params)
    if stats is not None and params.denoise_mode == "normal_filter":
        # Given statistics (a whole cloud's, for a part of it) are kept as given: the filtered
        # cloud's own would replace them, and the filter's scales would be the part's, not the
        # whole's; so a part clips (tiled or not). A whole cloud filters, tiled or not.
        params = params.model_copy(update={"denoise_mode": "clip"})
    cloud = checked_cloud(cloud, normals)
    if params.tile_points and len(cloud) > params.tile_points:
        from .tiling import detect_tiled

        # The tiled run translates the cloud to its local frame itself (it is public on its own).
        return detect_tiled(cloud, params, stats, normals=normals, progress=progress, map_tiles=map_tiles)
    run = Stages(progress)  # run(stage, function, *args): times the stage, reports progress
    # Every stage reads small coordinates (georeferenced clouds); nothing returned carries a position.
    local, _ = run("origin", local_frame, cloud)
    del cloud  # memory: the local copy goes once ordered (the caller holds the input)
    points, perm, given_normals, tree = run("order", spatially_ordered, local, normals, True)
    del local
    try:  # the kNN queries of the statistics reuse the grid of the spatial order
        # With crease_faces on a noise-free cloud, the statistics' query also finds the faces' 32-NN rows.
        stats, knn_all, walls, face_rows = run("spacing", statistics_and_face_rows, points, params, tree, stats)
    finally:
        forget_grids()
    resolved = params.resolve(stats.spacing)
    work, work_tree, knn_idx, scatter, lines, slabs, null = denoised(points, knn_all, params, stats, tree)
    del knn_all  # memory: the rows denoising replaced
    thin_on = points  # the ridge band reads the input positions (the clip mode shifts creases)
    if params.denoise_mode == "normal_filter" and work is not points and knn_idx is None:  # the filter ran
        # The filtered cloud is the one detected: its own statistics, neighbours and walls.
        stats, knn_idx, walls = run("filtered_stats", filtered_stats, work, params, stats, work_tree)
        resolved = params.resolve(stats.spacing)
        thin_on = work
    # The diagnostics report the filter's gate, (face_edges) the in-plane noise and (declined_walls) the slabs.
    stats = dataclasses.replace(stats, normal_scatter=scatter, slabs=slabs,
                                tangential_noise=None if lines is None else lines.tangential)
    walls = None if walls is None else wall_rows_only(walls)  # memory
    # The normals before the balls (they read neither the other): the kNN rows are gone
    # before the balls exist, so the two never share the peak (memory, 10M points).
    used_normals = normals_of(work, knn_idx, params, given_normals, run, consume_knn=True)
    del knn_idx  # memory: reordered by the orientation, read by nothing after it
    face_code = None  # crease_faces' codes (work is points: σ̂ = 0), the 32-NN rows gone before the balls
    if face_rows is not None:
        face_code = run("faces", face_codes, work, used_normals, face_rows, resolved)
        del face_rows
    resolved, indptr, indices = run("neighbours", neighbourhoods, work, resolved, params, stats, work_tree,
                                    walls)
    if walls is not None:  # memory: the diagnostics read only which points are on a wall
        walls = walls._replace(normal=None, cut=None, spread=None)
    weight = run("weights", weights, work, used_normals, indptr, indices, resolved)
    delta0, base_delta, resolved = first_saliency(work, used_normals, weight, indptr, indices, resolved,
                                                  params, stats, run, work_tree)
    feature, saliency, resolved = selection(work, used_normals, weight, indptr, indices, delta0, base_delta,
                                            resolved, stats, run, null)
    del null
    feature, resolved = run("creases", creases, work, used_normals, delta0, feature, resolved, stats, work_tree,
                            face_code)
    del indptr, indices  # memory: the balls are not needed for the boundary
    feature, resolved = ridge_and_face_lines(thin_on, used_normals, feature, saliency, lines, resolved, stats,
                                             tree, run)
    if slabs and lines is not None and lines.walls is not None:  # slab_labels: read against the walls
        feature = run("slab_labels", slab_labels, points, work, feature, lines, resolved, params, stats, work_tree)
    score, boundary, resolved = run("boundary", boundary_points, points, resolved, tree)
    result = Detection(feature=feature, boundary=boundary, saliency=saliency.astype(np.float32),
                       boundary_score=score.astype(np.float32), normals=used_normals,
                       normals_estimated=params.normals == "estimate", params=resolved, timings=run.timings,
                       diagnostics=diagnostics_of(points.shape[0], feature, boundary, params, resolved, stats,
                                                  walls))
    return _in_input_order(result, perm)


def _in_input_order(result: Detection, perm: np.ndarray) -> Detection:
    """``result`` computed on ``points[perm]``, with every per-point array in input order."""
    inverse = np.empty_like(perm)
    inverse[perm] = np.arange(perm.size)
    per_point = {
        f.name: take_rows(getattr(result, f.name), inverse)
        for f in dataclasses.fields(result)
        if isinstance(getattr(result, f.name), np.ndarray) and getattr(result, f.name).shape[:1] == perm.shape
    }
    return dataclasses.replace(result, **per_point)

"""The whole method: normals, saliency, structure-to-detail rounds, boundaries.

Algorithm 1, as read in METHOD.md: the loop runs while |F| < α·M and z < rounds.
Round z computes δ_i = k_i·D_i on Ωᶻ(p_i) for the candidates V, moves the top
α·M/2 (first round) or α·M/4 (later rounds) into F and the bottom γ·|V| out of V,
then splits the neighbourhoods of the points still in V. No split follows the last
round.

Issue 3 adds levers around it (docs/method.md, "Accuracy levers"): a noise estimate
σ̂ and a noise-clipped projection of the points before everything else
(:mod:`featdet.denoise`), a radius that may grow with σ̂, the weight's statistic
(``weight_statistic``, :func:`featdet.saliency.weight_terms`), α chosen from the first-round
saliency (:mod:`featdet.adaptive`), and a second, wider scale whose size grows with σ̂: a
point must be salient at both (``scale_noise``, :func:`featdet.saliency.multiscale_saliency`). With the ``paper`` preset every lever is off and the
pipeline is the paper's.
"""

from __future__ import annotations

import dataclasses
import time
from typing import Callable

import numpy as np

from .adaptive import (DENSITY_K, NOISE_GATE, NOISE_K_WIDE, NOISE_K_WIDEST, NOISE_SAMPLE, auto_alpha,
                       completed_schedule, density_spacing, estimate_noise, estimate_noise_two_scale,
                       estimate_noise_wide, local_spacings)
from .diagnostics import diagnose, spacing_variation
from . import _backend
from .boundary import detect_boundary
from .denoise import clipped_projection
from .cloud import PointCloud
from .errors import CloudFormatError, CloudTooSmallError, ParameterError
from .io import MAX_COORDINATE
from .neighbors import build_tree, knn, mean_spacing, radius_neighbors, spatial_order
from .normals import check_normals, covariance_normals, orient_mst
from .params import DetectParams, ResolvedParams, parse_params
from .result import Detection
from .saliency import (bilateral_weight, centroid_projection, centroid_projection_wide, multiscale_saliency,
                       weight_terms)
from .sheets import keep_entries, own_face_mask, sheet_split
from .splitting import SPLITTERS

Progress = Callable[[str, float], None]

#: Largest r₂ / r of ``scale_noise`` (the defaults give ~2.3 on noisy clouds); bounds
#: the wide balls (a 4 r ball holds ~16x the points of Ω⁰) on clouds that are not
#: surfaces (σ̂ ~ spacing).
MAX_SCALE_RATIO = 4.0

#: Largest growth of the radius by ``radius_noise`` (r ≤ 2 × radius): without a bound a
#: cloud that is mostly noise would get balls of any size, and the memory a job needs
#: could not be known before it runs (service.memory assumes this bound).
MAX_NOISE_RADIUS_RATIO = 2.0

#: Smallest cloud the method accepts: PCA and the tensors need a few neighbours.
MIN_POINTS = 10

# Share of the run (for progress) at which each stage ends; measured on ~200K points.
_STAGE_END = {
    "spacing": 0.03,
    "neighbours": 0.12,
    "normals": 0.22,
    "orientation": 0.32,
    "weights": 0.45,
    "wide_scale": 0.5,
    "rounds": 0.75,
    "boundary": 1.0,
}


class _Stages:
    """Times each stage and reports progress."""

    def __init__(self, progress: Progress | None):
        self.progress = progress
        self.timings: dict[str, float] = {}
        self._t = time.perf_counter()

    def done(self, stage: str, fraction: float | None = None) -> None:
        now = time.perf_counter()
        self.timings[stage] = self.timings.get(stage, 0.0) + (now - self._t)
        self._t = now
        if self.progress is not None:
            self.progress(stage, _STAGE_END.get(stage, 0.0) if fraction is None else fraction)


def feature_schedule(n_points: int, alpha: float, rounds: int) -> list[int]:
    """Cumulative |F| targets per round: α·M/2, then +α·M/4 per round, capped at α·M."""
    target = int(round(alpha * n_points))
    cumulative, share, step = [], 0.0, 0.5
    for _ in range(rounds):
        share = min(1.0, share + step)
        step = 0.25
        cumulative.append(int(round(share * target)))
    return cumulative


def structure_to_detail(points, normals, weight, indptr, indices, params: ResolvedParams, stages=None,
                        *, targets=None, delta0=None):
    """Algorithm 1: the feature set F and the last saliency of each point.

    Parameters
    ----------
    points, normals : ndarray, shape (N, 3)
    weight : ndarray, shape (N,)
        k_i, fixed for all rounds.
    indptr, indices : CSR Ω⁰ neighbourhoods
    params : ResolvedParams
    targets : list of int, optional
        Cumulative |F| per round; the paper's :func:`feature_schedule` for
        ``params.alpha`` when omitted.
    delta0 : ndarray, shape (N,), optional
        δ on Ω⁰ if already computed (round 1 then reuses it).

    Returns
    -------
    feature : ndarray of bool, shape (N,)
    saliency : ndarray of float64, shape (N,)
    """
    n = points.shape[0]
    split = SPLITTERS[params.splitting]
    feature = np.zeros(n, dtype=bool)
    saliency = np.zeros(n) if delta0 is None else np.asarray(delta0, dtype=np.float64).copy()
    candidates = np.arange(n)
    mask = np.ones(indices.size, dtype=bool)
    if targets is None:
        targets = feature_schedule(n, params.alpha, params.rounds)
    for z, target in enumerate(targets):
        if feature.sum() >= targets[-1] or candidates.size == 0:
            break
        if z == 0 and delta0 is not None:
            delta = saliency
        else:
            delta = weight * centroid_projection(points, normals, indptr, indices, mask)
        saliency[candidates] = delta[candidates]
        # Descending δ; ties by index so that results are reproducible.
        order = candidates[np.lexsort((candidates, -delta[candidates]))]
        take = min(max(0, target - int(feature.sum())), order.size)
        drop = min(int(round(params.gamma * order.size)), order.size - take)
        # Only points salient beyond the floor may become features (floor 0: the paper).
        chosen = order[:take]
        if params.min_saliency_abs > 0:
            chosen = chosen[delta[chosen] > params.min_saliency_abs]
        feature[chosen] = True
        candidates = np.sort(order[take : order.size - drop])
        if z + 1 < len(targets) and candidates.size:
            mask = split(points, normals, indptr, indices, mask, candidates)
        if stages is not None:
            span = _STAGE_END["rounds"] - _STAGE_END["weights"]
            stages.done(f"round_{z + 1}", _STAGE_END["weights"] + span * (z + 1) / len(targets))
    return feature, saliency


def _as_cloud(data, normals) -> PointCloud:
    if isinstance(data, PointCloud):
        return data
    points = np.asarray(data, dtype=np.float64)
    _check_points(points)
    return PointCloud.from_arrays(points, normals)


def _check_points(points: np.ndarray) -> None:
    if points.ndim != 2 or points.shape[1] != 3:
        raise CloudFormatError(f"points must have shape (N, 3), got {points.shape}")
    if points.shape[0] < MIN_POINTS:
        raise CloudTooSmallError(
            f"the cloud has {points.shape[0]} points; the method needs at least {MIN_POINTS}"
        )
    finite = np.isfinite(points).all(axis=1)
    if not finite.all():
        first = int(np.flatnonzero(~finite)[0])
        raise CloudFormatError(f"coordinates contain NaN or infinite values (first at point {first})")
    huge = (np.abs(points) > MAX_COORDINATE).any(axis=1)
    if huge.any():
        first = int(np.flatnonzero(huge)[0])
        raise CloudFormatError(
            f"coordinates beyond ±{MAX_COORDINATE:g} cannot be processed (first at point {first})"
        )


def detect(
    cloud: PointCloud | np.ndarray,
    params: DetectParams | dict | None = None,
    *,
    normals: np.ndarray | None = None,
    progress: Progress | None = None,
) -> Detection:
    """Detect feature and boundary points of a point cloud.

    Parameters
    ----------
    cloud : PointCloud or ndarray, shape (N, 3)
    params : DetectParams or dict, optional
        Validated with :func:`featdet.params.parse_params`; defaults when omitted.
    normals : ndarray, shape (N, 3), optional
        Input normals for ``normals='input'`` (overrides ``cloud.normals``).
    progress : callable(stage: str, fraction: float), optional
        Called after each stage with the share of the run done.

    Returns
    -------
    Detection

    Raises
    ------
    ParameterError, CloudFormatError, CloudTooSmallError
    """
    params = params if isinstance(params, DetectParams) else parse_params(params)
    cloud = _as_cloud(cloud, normals)
    points = cloud.points
    _check_points(points)
    stages = _Stages(progress)

    # Speed (issue 5): work on the points in spatial order, so that neighbours are
    # close in memory; _in_input_order puts every per-point result back at the end.
    perm = spatial_order(points)
    points = points[perm]
    normals = cloud.normals if normals is None else normals
    if normals is not None and np.shape(normals)[:1] == perm.shape:
        normals = np.asarray(normals)[perm]

    tree = None if _backend.use_numba() else build_tree(points)  # numba: grids, no tree
    n_pts = points.shape[0]
    needs_noise = (params.denoise > 0 or params.radius_noise > 0 or params.scale_noise > 0
                   or params.noise_margin > 0)
    density = params.spacing_mode == "density"
    # 'two_scale' and 'wide' both start from the curvature-corrected 8/16-NN estimate.
    curvature_corrected = needs_noise and params.noise_model in ("two_scale", "wide")
    k_wide = NOISE_K_WIDE + 1 if curvature_corrected else 0  # that estimate's neighbours
    # One kNN query serves the normals, the density spacing and the noise estimate.
    k_query = max(params.k_normals + 1, DENSITY_K + 1 if density else 0, k_wide)
    knn_all = None
    if density:
        # The density spacing replaces the mean spacing r̄, so r̄ is not computed
        # (issue 5): r̄ = 0 (the error below) iff no point has a distinct nearest
        # other point, which the kNN rows (itself among the first two) tell.
        knn_all = knn(points, k_query, tree)
        spaced = _nearest_other_positive(points, knn_all)
    else:
        spacing = mean_spacing(points, tree)
        spaced = spacing > 0
    if not spaced:
        raise CloudFormatError("degenerate cloud: all points coincide with a neighbour (mean spacing is 0)")
    extent = np.ptp(points, axis=0).max()
    if extent <= 0:
        raise CloudFormatError("degenerate cloud: all points are equal")

    # k nearest neighbours: for PCA normals, and for the density spacing, the noise
    # estimate and the denoising (issue 3) whenever a lever needs them.
    knn_idx = None
    noise = 0.0
    walls = None
    local = None
    if params.normals == "estimate" or needs_noise or density:
        if knn_all is None:
            knn_all = knn(points, k_query, tree)
        knn_idx = knn_all[:, : params.k_normals + 1]
        local = local_spacings(points, knn_all)  # also the diagnostics' density variation
        if density:
            spacing = density_spacing(points, knn_all, local=local)
        if params.walls == "split":
            walls = sheet_split(points, knn_all, spacing)
        if needs_noise:
            face = None if walls is None else (walls[0], walls[3])
            noise = (estimate_noise_two_scale(points, knn_all, face=face) if curvature_corrected
                     else estimate_noise(points, knn_all))
        del knn_all
        if needs_noise and params.noise_model == "wide":
            noise = _wide_noise(points, noise, spacing, tree)
    resolved = params.resolve(spacing)
    stages.done("spacing")

    work, work_tree = points, tree
    if params.denoise > 0 and noise > 0:
        work = clipped_projection(points, knn_idx, params.denoise * noise)
        work_tree = None if tree is None else build_tree(work)  # numba: no tree
        if params.normals == "estimate":
            knn_idx = knn(work, params.k_normals + 1, work_tree)
    radius_abs = min(resolved.radius_abs + params.radius_noise * noise,
                     MAX_NOISE_RADIUS_RATIO * resolved.radius_abs)
    resolved = dataclasses.replace(resolved, radius_abs=float(radius_abs), noise_abs=float(noise))
    indptr, indices = radius_neighbors(work, resolved.radius_abs, work_tree, sort=False)
    if walls is not None and walls[0].any():
        # Thin walls: a wall point's ball keeps its own face only.
        keep = own_face_mask(work, indptr, indices, walls[0], walls[1], walls[2])
        indptr, indices = keep_entries(indptr, indices, keep)
    stages.done("neighbours")

    if params.normals == "input":
        given = normals if normals is not None else cloud.normals
        if given is None:
            raise ParameterError(
                "The 'normals' parameter is 'input' but the cloud has no normals (nx, ny, nz). "
                "Use normals='estimate'.",
                "normals",
            )
        try:
            used_normals = check_normals(given, n_pts)
        except ValueError as exc:
            raise CloudFormatError(str(exc)) from None
        stages.done("normals")
    else:
        raw = covariance_normals(work, knn_idx)
        stages.done("normals")
        used_normals = orient_mst(work, raw, knn_idx)
        stages.done("orientation")

    if resolved.weight == "none":
        weight = np.ones(n_pts)  # k = 1: rho and pi are not needed
    else:
        rho, pi = weight_terms(work, used_normals, indptr, indices, resolved.weight_statistic)
        weight = bilateral_weight(rho, pi, resolved.mu_n, resolved.mu_p_abs, resolved.weight)
    stages.done("weights")

    delta0 = weight * centroid_projection(work, used_normals, indptr, indices)
    base_delta = delta0
    if params.scale_noise > 0 and noise > 0:
        # Second, wider scale (issue 3, scale_noise): keep what is salient at both.
        ratio = min(1.0 + params.scale_noise * noise / resolved.spacing, MAX_SCALE_RATIO)
        r_wide = resolved.radius_abs * ratio
        per_row = indices.size / max(n_pts, 1) * (r_wide / resolved.radius_abs) ** 2
        wide = weight * centroid_projection_wide(work, used_normals, r_wide, work_tree, per_row)
        delta0 = multiscale_saliency(delta0, wide, resolved.radius_abs, r_wide)
        del wide
        resolved = dataclasses.replace(resolved, wide_radius_abs=float(r_wide))
        stages.done("wide_scale")
    if resolved.alpha_mode == "auto":
        # The cut is read off the base scale's δ (the wide scale only vetoes points).
        alpha, threshold = auto_alpha(delta0, resolved.auto_alpha_factor, resolved.min_saliency_abs,
                                      reference=base_delta, margin=resolved.noise_margin * noise,
                                      separation=resolved.cut_separation)
        targets = completed_schedule(n_pts, alpha, resolved.rounds)
        resolved = dataclasses.replace(resolved, alpha_used=alpha, saliency_threshold_abs=threshold)
    else:
        targets = feature_schedule(n_pts, resolved.alpha, resolved.rounds)
        resolved = dataclasses.replace(resolved, alpha_used=resolved.alpha)
    feature, saliency = structure_to_detail(
        work, used_normals, weight, indptr, indices, resolved, stages, targets=targets, delta0=delta0
    )
    del indptr, indices

    unit = resolved.spacing if resolved.length_unit == "spacing" else 1.0
    rb = resolved.boundary_radius * unit if resolved.boundary_radius > 0 else 2.0 * resolved.radius_abs
    resolved = dataclasses.replace(resolved, boundary_radius_abs=rb)
    if resolved.boundary_threshold < 1.0:
        score, boundary = detect_boundary(points, rb, resolved.boundary_threshold, tree)
    else:
        score = np.zeros(n_pts)
        boundary = np.zeros(n_pts, dtype=bool)
    stages.done("boundary")

    diagnostics = diagnose(
        n_points=n_pts, labelled=int(np.count_nonzero(feature | boundary)), spacing=resolved.spacing,
        noise=noise if needs_noise else None, variation=spacing_variation(local),
        wall_share=None if walls is None else float(walls[0].mean()))
    result = Detection(
        feature=feature,
        boundary=boundary,
        saliency=saliency.astype(np.float32),
        boundary_score=score.astype(np.float32),
        normals=used_normals,
        normals_estimated=params.normals == "estimate",
        params=resolved,
        timings=stages.timings,
        diagnostics=diagnostics,
    )
    return _in_input_order(result, perm)


def _wide_noise(points: np.ndarray, small: float, spacing: float, tree) -> float:
    """``noise_model='wide'``: σ̂ from 16 and 32 neighbours, given the 8/16 estimate.

    The 33 neighbours are queried only past the gate (a noisy cloud): clean clouds, the
    common case, pay nothing for them; the detection works on the points in spatial
    order, so every n/NOISE_SAMPLE-th point is an even sample.
    """
    if not small >= NOISE_GATE * spacing:
        return 0.0
    n = points.shape[0]
    # An even sample of a large cloud (in spatial order, so spread over it): one KD-tree
    # query of NOISE_SAMPLE rows instead of 33 neighbours for every point.
    rows = None if n <= NOISE_SAMPLE else np.linspace(0, n - 1, NOISE_SAMPLE).round().astype(np.int64)
    return estimate_noise_wide(points, knn(points, NOISE_K_WIDEST + 1, tree, rows=rows), spacing, small=small)


def _nearest_other_positive(points: np.ndarray, knn_idx: np.ndarray) -> bool:
    """Whether some point's nearest other point is at a distance > 0 (r̄ > 0).

    ``knn_idx`` rows are sorted by distance with the point itself among the first two
    (first unless it has a duplicate), so the distance to its nearest other point is
    the larger of the first two distances of its row.
    """
    if knn_idx.shape[1] < 2:
        return False
    for col in (1, 0):  # column 1 settles it on any cloud with a distinct pair
        d = np.linalg.norm(points[knn_idx[:, col]] - points, axis=1)
        if bool((d > 0).any()):
            return True
    return False


def _in_input_order(result: Detection, perm: np.ndarray) -> Detection:
    """``result`` computed on ``points[perm]``, with every per-point array in input order."""
    inverse = np.empty_like(perm)
    inverse[perm] = np.arange(perm.size)
    per_point = {
        f.name: getattr(result, f.name)[inverse]
        for f in dataclasses.fields(result)
        if isinstance(getattr(result, f.name), np.ndarray) and getattr(result, f.name).shape[:1] == perm.shape
    }
    return dataclasses.replace(result, **per_point)

# Long file: one function per stage of detect, in pipeline order, so that the detector reads as their sequence
"""The stages of :func:`featdet.detector.detect`, one function each, in pipeline order.

Every stage takes what it needs and returns what the next needs; every accuracy lever
(docs/method.md, "Accuracy levers") lives inside the stage it changes, so that with
the ``paper`` preset each stage is the paper's step:

0. :func:`checked_cloud` - the input as a :class:`~featdet.cloud.PointCloud`, validated; then
   :func:`local_frame` - the cloud translated to an origin near its middle (every later stage,
   tiled or not, reads small coordinates: georeferenced clouds).
1. :func:`spatially_ordered` - the points in spatial order (neighbours close in memory).
2. :func:`spacing_and_noise` - the cloud's global statistics (:class:`CloudStats`:
   spacing r̄ or the density spacing, noise σ̂), the k-NN rows found on the way, and
   the thin walls among them (``walls``, :func:`thin_walls`).
   :func:`cloud_stats` computes the same value for a caller (e.g. once for a whole
   cloud, then passed to the detection of each tile).
3. :func:`denoised` - the noise-clipped projection of the points (``denoise``).
4. :func:`neighbourhoods` - Ω⁰, the radius balls (radius grown with σ̂: ``radius_noise``;
   a thin wall's point keeps its own face: ``walls``).
5. :func:`normals_of` - input normals, or PCA normals oriented by an MST (run before 4:
   neither reads the other, and the kNN rows go before the balls come: memory); then, with
   ``crease_faces`` on a noise-free cloud, :func:`face_codes` from the 32-NN rows the statistics'
   query found (:func:`statistics_and_face_rows`), also before the balls.
6. :func:`weights` - k_i from ρ_i and π_i (``weight``, ``weight_statistic``).
7. :func:`first_saliency` - δ⁰ = k·D on Ω⁰, vetoed by a wider scale (``scale_noise``).
8. :func:`selection` - the cut (α, or α chosen from δ⁰: :func:`auto_cut`, with
   ``cut_separation``) and the structure-to-detail rounds (:func:`structure_to_detail`);
   then :func:`creases`: the points near the cut on a two-plane crease (``crease_band``).
9. :func:`thinned_band` - on a noisy cloud, the features near the ridge of δ (``ridge_band``).
10. :func:`boundary_points` - the boundary score and labels.
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass
from typing import Callable, NamedTuple

import numpy as np

from . import _backend
from .levers.adaptive import (DENSITY_K, NOISE_GATE, NOISE_K, NOISE_K_WIDE, NOISE_K_WIDEST, NOISE_SAMPLE, auto_alpha,
                       completed_schedule, density_spacing, estimate_noise, estimate_noise_two_scale, feature_schedule,
                       _nearest_other_positive, _rows_plane_residuals, estimate_noise_wide, local_spacings,
                       plane_residual_pair, top_ranked, NOISE_GROWTH, _residuals_reference)
from .boundary import detect_boundary
from .cloud import PointCloud
from .levers.creases import ambiguous_rows, crease_bands, supported_features
from .levers.face_creases import FACE_K, face_line_codes, face_line_features
from .levers.denoise import clipped_projection, gated_normal_filter
from .levers.faces import face_projected
from .levers.tangential import TangentialCounts, tangential_bound, tangential_counts
from .levers.slabs import SLAB_WALL_SHARE, slab_projected
from .levers.slabedges import LINE_REACH_BALLS, line_band, wall_ids, wall_interior
from .levers.nullcut import face_interior, null_mixture_cut
from .levers.facelines import face_pair_distances, slope_errors, smooth_face_rows
from .levers.facerefit import input_refit
from .diagnostics import diagnose, spacing_variation
from .errors import CloudFormatError, CloudTooSmallError, ParameterError
from .neighbors import build_tree, knn, leading_ties, mean_spacing, radius_neighbors, spatial_order, take_rows
from .normals import check_normals, covariance_normals, orient_mst
from .io import MAX_COORDINATE
from .params import DetectParams, ResolvedParams, parse_params
from .saliency import (bilateral_weight, centroid_projection, centroid_projection_wide, multiscale_saliency,
                       weight_terms)
from .levers.ridge import RIDGE_FLOOR, RIDGE_REACH, thin_to_ridge
from .levers.sheets import (SHEET_K, Walls, face_noise_bound, keep_entries, own_face_mask, sheet_split,
                     wall_candidates)
from .splitting import SPLITTERS

Progress = Callable[[str, float], None]

#: Largest r₂ / r of ``scale_noise`` (the defaults give ~2.3 on noisy clouds); bounds
#: the wide balls (a 4 r ball holds ~16x the points of Ω⁰) on clouds that are not
#: surfaces (σ̂ ~ spacing).
MAX_SCALE_RATIO = 4.0

#: ``face_edges='tangential'`` adds the face lines' points when the in-plane noise is at least this
#: share of the normal one: the midpoint between normal-only (0) and isotropic (1) noise. The
#: measured shares fall far from it (noisy ABC ≤ 0.21, cadset noisy 1, docs/method.md, twelfth pass).
ISOTROPIC_SHARE = 0.5

#: Largest growth of the radius by ``radius_noise`` (r ≤ 2 × radius): without a bound a
#: cloud that is mostly noise would get balls of any size, and the memory a job needs
#: could not be known before it runs (service.memory assumes this bound).
MAX_NOISE_RADIUS_RATIO = 2.0

# Share of the run (for progress) at which each stage ends, in detect's order (~200K points).
STAGE_END = {
    "origin": 0.005,
    "order": 0.01,
    "spacing": 0.03,
    "filtered_stats": 0.06,
    "normals": 0.13,
    "orientation": 0.23,
    "faces": 0.26,
    "neighbours": 0.32,
    "weights": 0.45,
    "wide_scale": 0.5,
    "rounds": 0.75,
    "creases": 0.77,
    "face_edges": 0.78,
    "ridge": 0.79,
    "declined_support": 0.79,
    "slab_labels": 0.795,
    "boundary": 1.0,
}


class Stages:
    """Times each stage and reports progress."""

    def __init__(self, progress: Progress | None):
        self.progress = progress
        self.timings: dict[str, float] = {}
        self._t = time.perf_counter()

    def done(self, stage: str, fraction: float | None = None) -> None:
        """``stage`` ended: its time is the time since the previous stage ended."""
        now = time.perf_counter()
        self.timings[stage] = self.timings.get(stage, 0.0) + (now - self._t)
        self._t = now
        if self.progress is not None:
            self.progress(stage, STAGE_END.get(stage, 0.0) if fraction is None else fraction)

    def __call__(self, stage: str, function: Callable, *args):
        """``function(*args)``, then :meth:`done` for ``stage``."""
        out = function(*args)
        self.done(stage)
        return out


@dataclass(frozen=True)
class CloudStats:
    """Global statistics of a cloud, the input of every length the parameters scale.

    Attributes
    ----------
    spacing : float
        r̄ (mean nearest-neighbour distance) or, with ``spacing_mode='density'``, the
        density spacing h; the unit of the radii.
    noise : float
        σ̂, the noise estimate (0 when no lever needs it or the cloud is clean).
    cut : float or None
        With ``alpha_mode='auto'``: the saliency threshold that sets α (None: chosen
        from this cloud's first-round saliency, :func:`auto_cut`). A caller detecting
        parts of a cloud passes the whole cloud's cut so that every part cuts alike.
    spacing_variation : float or None
        q90 / q10 of the local spacings (:func:`featdet.diagnostics.spacing_variation`;
        None when no k-NN query was made). Reported only, in the diagnostics.
    filtered_from : float
        With ``denoise_mode='normal_filter'``: σ̂ of the input cloud these statistics'
        filtered cloud came from (0: the cloud is the input). A filtered cloud is never
        read as noise-free by the edge-mode test of the cut (``cut_separation``).
    normal_scatter : float or None
        With ``denoise_mode='normal_filter'`` on a noisy cloud: the normal filter's gate
        value σ_r (:func:`featdet.levers.denoise.normal_scatter`; the filter runs iff it is
        at most sin 15°). Reported only, in the diagnostics; None when not measured.
    tangential_noise : float or None
        With ``face_edges`` on a cloud the filter ran on: the input's noise measured in the
        fitted faces' planes (:class:`FaceLines`). Reported only, in the diagnostics; None
        when not measured.
    slabs : bool
        ``declined_walls='slabs'``: the filter declined and these statistics' cloud is the
        slab-projected input (:func:`declined_slabs`). Reported in the diagnostics;
        ``scale_filtered`` reads it (:func:`wide_scale_noise`).
    """

    spacing: float
    noise: float = 0.0
    cut: float | None = None
    spacing_variation: float | None = None
    filtered_from: float = 0.0
    normal_scatter: float | None = None
    tangential_noise: float | None = None
    slabs: bool = False


#: Smallest cloud the method accepts: PCA and the tensors need a few neighbours.
MIN_POINTS = 10


def checked_cloud(data: PointCloud | np.ndarray, normals: np.ndarray | None) -> PointCloud:
    """``data`` as a PointCloud (with ``normals``, for an array), its points checked.

    Raises
    ------
    CloudFormatError, CloudTooSmallError
    """
    cloud = data if isinstance(data, PointCloud) else None
    if cloud is None:
        points = np.asarray(data, dtype=np.float64)
        _check_points(points)
        cloud = PointCloud.from_arrays(points, normals)
    _check_points(cloud.points)
    return cloud


def local_frame(cloud: PointCloud) -> tuple[PointCloud, np.ndarray]:
    """``cloud`` translated to an origin near its middle, and that origin.

    Every quantity the method reads is a difference of positions, so in exact arithmetic the
    labels do not depend on where a cloud lies; the round-off does. A georeferenced cloud (LiDAR:
    coordinates ~5e6 m, mm detail) keeps its detail in float64, but the covariances, plane fits and
    the compiled kernels' round-off margins (which scale with the largest coordinate,
    :func:`featdet.levers.facelines.coordinate_scale`) then work ~1e6 times coarser than on the same
    cloud at the origin.

    The origin is the per-axis lower median of an evenly strided sample of at most
    :data:`FRAME_SAMPLE` points, rounded to a multiple of q, the power of two at or above the
    sample's spread (per axis, its 1st to 99th percentile; the largest). So:

    - the translation is exact for every point within a few q of the origin (all but far
      outliers): the coordinate and the origin are multiples of the coordinate's ulp and their
      difference is at most a few q, so no input digit is lost and no new round-off enters;
    - a cloud within about q/2 of the origin is not moved at all (its origin rounds to 0): its
      labels are bit for bit those of the detector without this stage, and its tiles' too;
    - a cloud moved by a multiple of q gets the same local cloud, bit for bit;
    - a far outlier cannot move the origin (a median) nor shrink q below the bulk's spread (the
      percentiles); the bounding box's centre would put one point at 1e30 at the origin's 5e29,
      where the rest of the cloud rounds to one point.

    Nothing :func:`featdet.detect` returns carries a position (labels, scores, normals, lengths:
    translation-invariant), so nothing is translated back; the applications read the input cloud.

    Parameters
    ----------
    cloud : PointCloud
        Checked (:func:`checked_cloud`).

    Returns
    -------
    local : PointCloud
        A new cloud of the translated points (N, 3), its normals the input's (no properties: no
        stage reads them); ``cloud`` itself when the origin is 0.
    origin : ndarray, shape (3,)
        In the input frame: input = local + origin.
    """
    points = cloud.points
    sample = points[:: max(1, -(-len(points) // FRAME_SAMPLE))]
    mid = (len(sample) - 1) // 2
    median = np.partition(sample, mid, axis=0)[mid]
    lo, hi = np.percentile(sample, [1.0, 99.0], axis=0)
    spread = float(np.max(hi - lo))
    if not (np.isfinite(spread) and spread > 0.0):
        return cloud, np.zeros(3)
    q = math.ldexp(1.0, math.frexp(spread)[1])  # a power of two, spread < q <= 2 spread
    origin = np.round(median / q) * q  # exact: q is a power of two
    if not origin.any():
        return cloud, origin
    return PointCloud(points - origin, cloud.normals, {}, cloud.source_format), origin


#: Points read to choose :func:`local_frame`'s origin (a median: its sample need not be large).
FRAME_SAMPLE = 65_536


def _check_points(points: np.ndarray) -> None:
    if points.ndim != 2 or points.shape[1] != 3:
        raise CloudFormatError(f"points must have shape (N, 3), got {points.shape}")
    if points.shape[0] < MIN_POINTS:
        raise CloudTooSmallError(
            f"the cloud has {points.shape[0]} points; the method needs at least {MIN_POINTS}"
        )
    if -MAX_COORDINATE <= points.min() and points.max() <= MAX_COORDINATE:
        return  # every coordinate finite and in range (NaN fails both): two reductions, no temporaries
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


def _needs_noise(params: DetectParams) -> bool:
    return params.denoise > 0 or params.radius_noise > 0 or params.scale_noise > 0 or params.noise_margin > 0


def _curvature_corrected(params: DetectParams) -> bool:
    # 'two_scale' and 'wide' both start from the curvature-corrected 8/16-NN estimate.
    return _needs_noise(params) and params.noise_model in ("two_scale", "wide")


def _knn_width(params: DetectParams) -> int:
    """Neighbours of the one kNN query that serves the normals, the density spacing and σ̂."""
    k_wide = NOISE_K_WIDE + 1 if _curvature_corrected(params) else 0
    return max(params.k_normals + 1, DENSITY_K + 1 if params.spacing_mode == "density" else 0, k_wide)


def _needs_knn(params: DetectParams) -> bool:
    return params.normals == "estimate" or _needs_noise(params) or params.spacing_mode == "density"


def spatially_ordered(cloud: PointCloud, normals: np.ndarray | None, keep_grid: bool = False):
    """The points in spatial order (neighbours close in memory), for speed.

    ``keep_grid``: the compiled backend keeps its kNN grid for the queries of the next
    stage (:func:`featdet.neighbors.spatial_order`); the caller then calls
    :func:`featdet.neighbors.forget_grids`.

    Returns
    -------
    points : ndarray, shape (N, 3)
        ``cloud.points[perm]``.
    perm : ndarray of int, shape (N,)
    normals : ndarray, shape (N, 3) or None
        The given normals (``normals``, else ``cloud.normals``) in the same order.
    tree : cKDTree or None
        The KD-tree of ``points`` for the NumPy backend (the compiled one uses grids).
    """
    points = cloud.points
    perm = spatial_order(points, keep_grid)
    points = take_rows(points, perm)
    normals = cloud.normals if normals is None else normals
    if normals is not None and np.shape(normals)[:1] == perm.shape:
        normals = take_rows(np.asarray(normals), perm)
    tree = None if _backend.use_numba() else build_tree(points)
    return points, perm, normals, tree


def spacing_and_noise(points: np.ndarray, params: DetectParams, tree=None):
    """The cloud's :class:`CloudStats`, and the k-NN rows the query for them found.

    Parameters
    ----------
    points : ndarray, shape (N, 3)
        In spatial order (the ``wide`` noise model samples every n/NOISE_SAMPLE-th point).
    params : DetectParams
    tree : cKDTree, optional

    Returns
    -------
    stats : CloudStats
    knn_rows : ndarray of int64, shape (N, K) or None
        The k nearest neighbours (K = :func:`_knn_width`), when a later stage needs them.
    walls : Walls or None
        :func:`thin_walls` (``walls='split'``); its points' noise is their own face's.

    Raises
    ------
    CloudFormatError
        The cloud is degenerate (spacing 0 or zero extent).
    """
    return _spacing_and_noise(points, params, tree, 0)[:3]


def _spacing_and_noise(points: np.ndarray, params: DetectParams, tree, width: int):
    """:func:`spacing_and_noise`, and with ``width`` > :func:`_knn_width` the ``width``-NN rows its
    query found (:func:`shared_knn`; the statistics read their first columns), kept when σ̂ = 0 (else
    None): (stats, knn_rows, walls, wide rows)."""
    needs_noise = _needs_noise(params)
    wide = None
    density = params.spacing_mode == "density"
    knn_all = None
    if density:
        # The density spacing replaces r̄, so r̄ is not computed: r̄ = 0 (the error
        # below) iff no point has a distinct nearest other point, which the kNN rows
        # (itself among the first two) tell.
        knn_all, wide = shared_knn(points, _knn_width(params), _unless_noisy(points, params, tree, width), tree)
        spaced = _nearest_other_positive(points, knn_all)
    else:
        spacing = mean_spacing(points, tree)
        spaced = spacing > 0
    _check_extent(points, spaced)
    noise = 0.0
    variation = walls = None
    if _needs_knn(params):
        if knn_all is None:
            knn_all, wide = shared_knn(points, _knn_width(params), _unless_noisy(points, params, tree, width), tree)
        local = local_spacings(points, knn_all)
        variation = spacing_variation(local)
        if density:
            spacing = density_spacing(points, knn_all, local=local)
        # The 8- and 16-NN plane residuals the wall split and the noise both read: one pass.
        pair = None
        if (params.walls == "split" and _curvature_corrected(params) and SHEET_K == NOISE_K_WIDE
                and knn_all.shape[1] >= NOISE_K_WIDE):
            pair = plane_residual_pair(points, knn_all, NOISE_K, NOISE_K_WIDE)
        walls = thin_walls(points, knn_all, params, spacing, None if pair is None else pair[1])
        if needs_noise:
            face = None if walls is None else (walls.wall, face_noise_bound(points, walls, params.wall_noise, tree))
            noise = (estimate_noise_two_scale(points, knn_all, face=face, residuals=pair)
                     if _curvature_corrected(params) else estimate_noise(points, knn_all))
            if params.noise_model == "wide":
                noise = _wide_noise(points, noise, spacing, tree)
        del pair
    stats = CloudStats(spacing=float(spacing), noise=float(noise), spacing_variation=variation)
    return stats, knn_all, walls, (wide if noise == 0 else None)


def shared_knn(points: np.ndarray, k: int, width: int, tree=None):
    """The ``k``-NN rows, and (``width`` > ``k``) the ``width``-NN rows from the same query: (rows
    (N, k), wide rows (N, width) or None).

    One query of ``width`` neighbours whose first ``k`` columns (a copy: the rows the statistics and
    the orientation read) are the ``k``-NN query's rows when no row has two of its first ``k + 1``
    neighbours at (nearly) equal distances (:func:`featdet.neighbors.leading_ties`: its rows are then
    fixed by the distances alone, whichever grid or tree finds them); else (ties: a lattice, copies of
    points) the ``k``-NN query as well, so the rows are always what ``knn(points, k)`` returns.
    """
    if width <= k or points.shape[0] <= width:
        return knn(points, k, tree), None
    wide = knn(points, width, tree)
    if leading_ties(points, wide, k + 1).any():
        return knn(points, k, tree), wide
    return np.ascontiguousarray(wide[:, :k]), wide


#: Points of :func:`looks_noisy`'s sample (an even sample of the cloud in spatial order).
NOISE_GUESS_SAMPLE = 4096
#: :func:`looks_noisy` reads a cloud as noisy when its sample's σ̂ exceeds this many spacings: twice
#: ``noise_model='wide'``'s gate (:data:`~featdet.levers.adaptive.NOISE_GATE`; noise-free shapes read
#: 0-0.016, the noisy clouds 0.25-0.3), so a noise-free cloud's sample does not cross it by chance.
NOISE_GUESS = 2.0 * NOISE_GATE


def looks_noisy(points: np.ndarray, params: DetectParams, tree=None) -> bool:
    """Whether the cloud is clearly noisy, from the two-scale σ̂ (``noise_model='plane'``: the plane
    residual's) of the 17-NN rows of :data:`NOISE_GUESS_SAMPLE` points against :data:`NOISE_GUESS` ×
    their density spacing: :func:`statistics_and_face_rows` then skips the faces' wider query (a
    guess that decides the speed only, never the labels: the rows and σ̂ are computed in full either
    way; a noisy cloud read as clean pays the wider query, a clean one read as noisy a second query
    in the creases stage)."""
    n = points.shape[0]
    if not _needs_noise(params) or n <= 4 * NOISE_GUESS_SAMPLE:
        return False
    sample = np.linspace(0, n - 1, NOISE_GUESS_SAMPLE).round().astype(np.int64)
    rows = knn(points, max(NOISE_K_WIDE, DENSITY_K) + 1, tree, rows=sample)
    local = np.linalg.norm(points[rows[:, DENSITY_K]] - points[sample], axis=1) * np.sqrt(np.pi / DENSITY_K)
    # By NumPy (a few thousand rows: a compiled kernel's parallel launch would cost more).
    ra, rb = (_residuals_reference(points, rows, k) for k in (NOISE_K, NOISE_K_WIDE))
    if params.noise_model == "plane":
        sigma = float(np.median(ra))
    else:  # two_scale_variances' σ_i² (the curvature part removed)
        b2 = (rb * rb - NOISE_GROWTH * ra * ra) / (NOISE_K_WIDE ** 2 - NOISE_GROWTH * NOISE_K ** 2)
        sigma = float(np.sqrt(np.median(np.clip(ra * ra - NOISE_K ** 2 * b2, 0.0, ra * ra))))
    return sigma > NOISE_GUESS * float(np.median(local))


def _unless_noisy(points: np.ndarray, params: DetectParams, tree, width: int) -> int:
    """``width``, or 0 when it is wider than the statistics need and the cloud :func:`looks_noisy` (the
    faces will not run: no wider query; speed only)."""
    return 0 if width > _knn_width(params) and looks_noisy(points, params, tree) else width


def face_rows_width(params: DetectParams) -> int:
    """The width of :func:`statistics_and_face_rows`' kNN query: ``crease_faces``' 32-NN rows
    (:data:`~featdet.levers.face_creases.FACE_K`) when the faces may run (``crease_faces`` and
    ``crease_band`` on, an auto cut, and a kNN query for the statistics to share; σ̂ = 0 is known
    after it), else 0 (the statistics' own width)."""
    wanted = params.crease_faces and params.crease_band > 0 and params.alpha_mode == "auto" and _needs_knn(params)
    return FACE_K if wanted and FACE_K > _knn_width(params) else 0


def statistics_and_face_rows(points: np.ndarray, params: DetectParams, tree=None, stats: CloudStats | None = None):
    """:func:`given_or_computed_stats`, and the 32-NN rows ``crease_faces`` reads, from the same
    query (:func:`shared_knn`) when the faces will run (σ̂ = 0; :func:`face_rows_width`), else
    None: (stats, knn rows, walls, face rows). The rows are :func:`featdet.neighbors.knn`'s either
    way, so the labels are those of separate queries."""
    width = face_rows_width(params)
    if stats is None:
        return _spacing_and_noise(points, params, tree, width)
    if not (width and stats.noise == 0 and stats.filtered_from == 0):
        return (*given_or_computed_stats(points, params, tree, stats), None)
    rows, wide = shared_knn(points, _knn_width(params), width, tree)
    return stats, rows, thin_walls(points, rows, params, stats.spacing), wide


def face_codes(work: np.ndarray, normals: np.ndarray, rows: np.ndarray, resolved: ResolvedParams) -> np.ndarray:
    """``crease_faces``' per-point codes (:func:`featdet.levers.face_creases.face_line_codes`) of the
    whole cloud from its 32-NN ``rows``, what :func:`creases` would compute on its own (the rows and
    the normals are the same): read there as its ``face_code``. The detector computes them before
    the balls, so that the rows are freed before the balls exist (memory)."""
    unit = resolved.spacing if resolved.length_unit == "spacing" else 1.0
    return face_line_codes(work, normals, rows, resolved.crease_band * unit, resolved.spacing,
                           smooth=resolved.crease_faces_smooth, narrow=resolved.crease_faces_narrow)


def thin_walls(points: np.ndarray, knn_all: np.ndarray | None, params: DetectParams, spacing: float,
               r16: np.ndarray | None = None) -> Walls | None:
    """``walls='split'``: the points whose k-NN patch is two faces of a thin wall
    (:func:`featdet.levers.sheets.sheet_split`); None when off or without k-NN rows (``r16``: given residuals)."""
    if params.walls != "split" or knn_all is None:
        return None
    # Only patches with some height spread can hold two faces (speed: the split costs
    # ~15 us a point in NumPy, ~1 us compiled, the residual kernel far less).
    if r16 is None:
        r16 = _rows_plane_residuals(points, knn_all, SHEET_K)
    rows = wall_candidates(r16, spacing)
    return sheet_split(points, knn_all, spacing, rows=rows)


def given_or_computed_stats(points: np.ndarray, params: DetectParams, tree=None, stats: CloudStats | None = None):
    """:func:`spacing_and_noise`, or ``stats`` as given with the kNN rows (and thin walls)
    the next stages need."""
    if stats is None:
        return spacing_and_noise(points, params, tree)
    rows = knn_rows(points, params, tree)
    return stats, rows, thin_walls(points, rows, params, stats.spacing)


def cloud_stats(cloud: PointCloud | np.ndarray, params: DetectParams | dict | None = None) -> CloudStats:
    """:class:`CloudStats` of a whole cloud, as :func:`featdet.detector.detect` computes them.

    Pass the result as ``detect(part, params, stats=...)`` to detect parts (tiles) of
    the cloud with the whole cloud's spacing and noise.
    """
    params = params if isinstance(params, DetectParams) else parse_params(params)
    points, _, _, tree = spatially_ordered(local_frame(checked_cloud(cloud, None))[0], None)  # as detect's
    return spacing_and_noise(points, params, tree)[0]


def diagnostics_of(n_points: int, feature: np.ndarray, boundary: np.ndarray, params: DetectParams,
                   resolved: ResolvedParams, stats: CloudStats, walls: Walls | float | None) -> dict:
    """The result's ``diagnostics`` (:func:`featdet.diagnostics.diagnose`); ``walls``: or their share."""
    share = None if walls is None else float(walls) if isinstance(walls, float) else float(walls.wall.mean())
    filtered = stats.filtered_from > 0  # the normal filter ran (it runs only where σ̂ > 0)
    clipped = not filtered and params.denoise > 0 and stats.noise > 0
    return diagnose(n_points=n_points, labelled=int(np.count_nonzero(feature | boundary)),
                    spacing=resolved.spacing,
                    noise=(stats.filtered_from or stats.noise) if _needs_noise(params) else None,
                    variation=stats.spacing_variation, wall_share=share,
                    denoising="slabs" if stats.slabs else "normal_filter" if filtered else "clip" if clipped else None,
                    filtered_noise=stats.noise if filtered else None,
                    filter_declined=clipped and params.denoise_mode == "normal_filter",
                    normal_scatter=stats.normal_scatter if filtered or clipped else None,
                    tangential_noise=stats.tangential_noise if filtered or clipped else None)


def _check_extent(points: np.ndarray, spaced: bool) -> None:
    if not spaced:
        raise CloudFormatError("degenerate cloud: all points coincide with a neighbour (mean spacing is 0)")
    if not (points != points[0]).any():  # (np.ptp(points, axis=0).max() <= 0, contiguous: speed)
        raise CloudFormatError("degenerate cloud: all points are equal")


def knn_rows(points: np.ndarray, params: DetectParams, tree=None) -> np.ndarray | None:
    """The k-NN rows :func:`spacing_and_noise` would return, for given statistics."""
    if not _needs_knn(params):
        return None
    return knn(points, _knn_width(params), tree)


def denoised(points: np.ndarray, knn_all: np.ndarray | None, params: DetectParams, stats: CloudStats, tree=None):
    """The points the method works on (``denoise``: projected onto local planes).

    Returns
    -------
    work : ndarray, shape (N, 3)
    work_tree : cKDTree or None
    knn_idx : ndarray of int64, shape (N, k_normals + 1) or None
        The normals' neighbours, found among ``work``.
    scatter : float or None
        The normal filter's gate value σ_r, when the filter was tried (for the diagnostics).
    lines : FaceLines or None
        ``face_edges``: each input point's distance to its row's nearest face-pair line
        (:func:`face_lines`, of the filtered cloud's faces or the slabs' surfaces, with
        ``declined_lines`` also where the slabs declined and the clip runs); None when no faces were fitted.
    slabs : bool
        ``declined_walls='slabs'`` replaced the clip (:func:`declined_slabs`).
    null : ndarray of bool, shape (N,), or None
        ``declined_cut='faces'`` where the filter declined and the clip runs: the points whose whole
        ``knn_idx`` row lies on one slab surface (:func:`featdet.levers.nullcut.face_interior`), the
        null :func:`auto_cut` raises the cut against; None otherwise.
    """
    knn_idx = None if knn_all is None else knn_all[:, : params.k_normals + 1]
    if not (params.denoise > 0 and stats.noise > 0):
        return points, tree, knn_idx, None, None, False, None
    scatter = lines = null = None
    slabs = False
    if params.denoise_mode == "normal_filter":
        reach = filter_reach(params, stats)
        faces = face_limits(params, stats)
        work, scatter, filtered_normals = gated_normal_filter(points, knn_idx, reach=reach)
        if work is not None and faces is not None:  # the filtered points onto their faces
            work, info = face_projected(points, work, filtered_normals, knn_idx, *faces)
            lines = face_lines(points, knn_idx, info, params, smooth=params.face_edges_smooth,
                               refit=params.face_edges_fit == "input",
                               support=params.face_edges_support == "dihedral")
        if work is None and params.declined_walls == "slabs":  # declined: a thin wall's faces kept apart
            work, lines, null = declined_slabs(points, knn_idx, params, stats)
            slabs = work is not None
        if work is not None:  # None: normals too noisy to filter; clip
            # No kNN rows: filtered_stats finds the moved cloud's.
            return work, (None if tree is None else build_tree(work)), None, scatter, lines, slabs, None
    # Clipped: with declined_lines, the slabs' surfaces' face-pair lines (declined_slabs) still label;
    # with declined_cut='faces', their face points (null) raise the cut (auto_cut).
    work = clipped_projection(points, knn_idx, params.denoise * stats.noise)
    work_tree = None if tree is None else build_tree(work)  # numba: no tree
    if params.normals == "estimate":
        knn_idx = knn(work, params.k_normals + 1, work_tree)
    return work, work_tree, knn_idx, scatter, lines, False, null


def declined_slabs(points: np.ndarray, knn_idx: np.ndarray, params: DetectParams,
                   stats: CloudStats) -> tuple[np.ndarray | None, FaceLines | None, np.ndarray | None]:
    """``declined_walls='slabs'``: the input points moved onto their own surfaces, a thin wall's
    two faces apart (:func:`featdet.levers.slabs.slab_projected`, with its second pass over the
    points of no surface), when slab sides hold at least
    :data:`~featdet.levers.slabs.SLAB_WALL_SHARE` of the points (the walls are what the filter's
    gate declined) and the moved cloud's σ̂ reads 0 (a moved cloud that still reads noisy
    is mis-denoised); None otherwise (the caller clips).
    Returns (moved, lines): ``face_edges``' face-pair lines of the slab surfaces (:func:`face_lines`,
    σ_n = σ_f; None with ``face_edges='off'``), as a filtered cloud's faces give them, without
    ``face_edges_smooth``'s rows (an option of the filtered cloud's faces: a slab's two antiparallel
    faces hold no pair, so it would read a wall as smooth; the tiles' slabs compute none either).
    Where the caller clips (moved None) the lines are returned too with ``declined_lines``
    (docs/method.md, fourteenth pass), else None; and None when the fit finds no surface (no face
    holds a pair: as the tiled slabs, :func:`featdet.tiling.slabs.tiled_slabs`).
    Third, where the caller clips: ``declined_cut='faces'``'s null (:func:`declined_null`), else None."""
    moved, info = slab_projected(points, knn_idx, stats.noise, params.denoise * stats.noise)
    if info["faces"] == 0:  # no surface (no slab side either): no lines, no in-plane noise measured
        return None, None, None
    if info["wall_share"] < SLAB_WALL_SHARE or spacing_and_noise(moved, params)[0].noise > 0:
        return None, (face_lines(points, knn_idx, info, params, smooth=False) if params.declined_lines else None), \
            declined_null(knn_idx, params, info)
    lines = face_lines(points, knn_idx, info, params, smooth=False)
    if lines is not None and params.slab_labels != "off":  # the walls the labels are read against
        lines = lines._replace(walls=SlabWalls(wall_ids(info["fitted"], info["partner"]), info["rim"]))
    return moved, lines, None


def declined_null(knn_idx: np.ndarray, params: DetectParams, info: dict) -> np.ndarray | None:
    """``declined_cut='faces'`` (with ``alpha_mode='auto'``) on a cloud the filter declined and the
    clip denoises after ``declined_walls='slabs'``' fit (``info``, :func:`declined_slabs`): the points
    whose whole ``knn_idx`` row (the normals' patch) lies on one surface of the fit as fitted, before
    the points of no surface join one (their noise tails and edge strips:
    :func:`featdet.levers.nullcut.face_interior` of ``info['fitted']``), shape (N,); None when the
    option is off or no point qualifies."""
    if params.declined_cut != "faces" or params.alpha_mode != "auto":
        return None
    null = face_interior(info["fitted"], knn_idx)
    return null if null.any() else None


class FaceLines(NamedTuple):
    """``face_edges``: each input point's distance to its row's nearest face-pair line (∞ where
    its row holds no such pair), the input's noise measured on the faces along their normals, and
    in their planes (:func:`featdet.levers.tangential.tangential_noise`, at most the normal one);
    with ``face_edges_smooth``, whether each point's row lies on faces with no such pair
    (:func:`featdet.levers.facelines.smooth_face_rows`; None without); with ``slab_labels`` on a
    slab-moved cloud, its walls (:class:`SlabWalls`; None otherwise)."""

    distance: np.ndarray
    noise: float
    tangential: float
    smooth: np.ndarray | None = None
    walls: "SlabWalls | None" = None


class SlabWalls(NamedTuple):
    """``slab_labels``: a slab-moved cloud's walls (:func:`declined_slabs`; tiled runs: each slab tile's walls,
    :func:`featdet.tiling.slabs.tiled_slabs`): each point's wall (:func:`featdet.levers.slabedges.wall_ids`,
    shape (N,)) and the rim points kept at their input (:func:`featdet.levers.slabs.outline_points`,
    shape (N,) bool)."""

    wall: np.ndarray
    rim: np.ndarray


def face_lines(points: np.ndarray, rows: np.ndarray, faces: dict, params: DetectParams, *,
               smooth: bool, refit: bool = False, support: bool = False) -> FaceLines | None:
    """``face_edges``: the distance of each (input) point to the nearest line where two faces of
    its row meet at ≥ 30° (:func:`featdet.levers.facelines.face_pair_distances`; ``faces``: the
    info of :func:`featdet.levers.faces.face_projected` or of the slabs) and the noise's two parts;
    with ``smooth`` also ``face_edges_smooth``'s rows (:func:`featdet.levers.facelines.smooth_face_rows`:
    the filtered cloud's faces only); with ``refit`` (``face_edges_fit='input'``: the filtered cloud's
    faces only) the distances read the faces' linear parts refitted to the input positions
    (:func:`featdet.levers.facerefit.input_refit`; the noise figures read the faces as fitted);
    with ``support`` (``face_edges_support='dihedral'``: the filtered cloud's faces only) only the pairs
    whose angle the faces' fits support (σ: the faces' noise); None with ``face_edges='off'``."""
    if params.face_edges == "off":
        return None
    distance, counts, smooth_rows = core_face_lines(points, faces["face"], rows, faces["centroids"],
                                                    faces["frames"], faces["coefs"], smooth=smooth, refit=refit,
                                                    support=faces["noise"] if support else None)
    return assembled_face_lines(distance, faces["noise"], [counts], smooth_rows)


def core_face_lines(points: np.ndarray, face: np.ndarray, rows: np.ndarray, centroids: np.ndarray,
                    frames: np.ndarray, coefs: np.ndarray, *, core: np.ndarray | None = None,
                    smooth: bool = False, refit: bool = False,
                    support: float | None = None) -> tuple[np.ndarray, TangentialCounts, np.ndarray | None]:
    """``face_edges``' per-point parts of :class:`FaceLines`, of the whole cloud (:func:`face_lines`)
    or of a tile's core points (:func:`featdet.tiling.filter.run_filter_tile`,
    :func:`featdet.tiling.slabs.run_slab_tile`); the noise σ_n is each caller's (the faces'
    heights, gathered over the tiles, or the slabs' σ_f), as is the join
    (:func:`assembled_face_lines`).

    Parameters
    ----------
    points : ndarray, shape (N, 3)
        The input positions (a tile's core and halo).
    face : ndarray of int, shape (N,)
        Each point's face (index into the fits), -1 for none.
    rows : ndarray of int, shape (N, k)
        kNN rows; a measured point's rows and their rows must be the whole cloud's (a tile certifies them).
    centroids, frames, coefs : ndarray, shapes (F, 3), (F, 3, 3), (F, 6)
        The faces' fits (:func:`featdet.levers.faces.face_planes`).
    core : ndarray of int, shape (M,), optional
        The points measured, indices into ``points`` in the answer's order (a tile's core points by
        cloud id); default all, in order (M = N).
    smooth : bool
        Also ``face_edges_smooth``'s rows (the filtered cloud's faces only).
    refit : bool
        ``face_edges_fit='input'`` (the filtered cloud's faces only): the distances read the faces'
        linear parts refitted to ``points`` (:func:`featdet.levers.facerefit.input_refit`); the
        short-pair counts read the faces as fitted.
    support : float, optional
        ``face_edges_support='dihedral'`` (the filtered cloud's faces only): the noise σ of one input
        height (the faces' σ_f: the whole cloud's, or a tile's own); only the pairs whose angle exceeds
        30° by :data:`~featdet.levers.facelines.SUPPORT_Z` standard errors of it count
        (:func:`featdet.levers.facelines.slope_errors` of ``points``).

    Returns
    -------
    distance : ndarray, shape (M,)
        Each measured point's distance to its row's nearest face-pair line
        (:func:`featdet.levers.facelines.face_pair_distances`; ∞: none).
    counts : TangentialCounts
        The measured points' short-pair counts (:func:`featdet.levers.tangential.tangential_counts`).
    smooth_rows : ndarray of bool, shape (M,), or None
        :func:`featdet.levers.facelines.smooth_face_rows` of the measured points; None without ``smooth``.
    """
    line_coefs = input_refit(points, face, centroids, frames, coefs) if refit else coefs
    errors = None if support is None else slope_errors(points, face, centroids, frames, support)
    if core is None:
        measured, count = rows, None
        distance = face_pair_distances(points, face, rows, centroids, frames, line_coefs, errors=errors)
    else:
        measured = rows[core]
        count = np.zeros(points.shape[0], dtype=bool)
        count[core] = True
        distance = face_pair_distances(points[core], face, measured, centroids, frames, line_coefs, errors=errors)
    smooth_rows = smooth_face_rows(distance, face, measured) if smooth else None
    del measured
    return distance, tangential_counts(points, face, centroids, frames, coefs, rows, count=count), smooth_rows


def assembled_face_lines(distance: np.ndarray, noise: float, parts: list[TangentialCounts],
                         smooth: np.ndarray | None = None) -> FaceLines:
    """The :class:`FaceLines` of the distances (shape (N,)), σ_n, the parts' short-pair counts
    (:func:`featdet.levers.tangential.tangential_counts`: the whole cloud, or a tiled run's cores)
    and (``face_edges_smooth``) the smooth rows (shape (N,))."""
    # The in-plane noise is read as at most the normal one: between normal-only and isotropic
    # noise (a uniformly random sampling bounds nothing and reads as isotropic).
    tangential = min(noise, tangential_bound(parts)[0])
    return FaceLines(distance, noise, float(tangential), smooth)


def face_edge_labels(feature: np.ndarray, lines: FaceLines | None,
                     resolved: ResolvedParams) -> tuple[np.ndarray, ResolvedParams]:
    """``face_edges``' labels: :func:`face_edge_rule` of ``lines`` applied to ``feature``
    (:func:`applied_face_edges`). Returns the labels and ``resolved`` with α used = the share labelled."""
    return applied_face_edges(feature, face_edge_rule(lines, resolved), resolved)


def face_edge_rule(lines: FaceLines | None,
                   resolved: ResolvedParams) -> tuple[np.ndarray | None, np.ndarray | None]:
    """What ``face_edges`` changes in any labels, as two masks of shape (N,) (None: no change).

    ``'union'``: a point within hypot(``crease_band``, √2 σ) of its face-pair line is
    also a feature, σ the input's noise measured on the faces: a point at the band's edge, its
    input displaced by isotropic noise of σ an axis, reads √(band² + 2σ²) from the line on average
    (the two axes across it). ``'tangential'``: σ is the noise measured in the faces' planes, σ_t
    (:func:`featdet.levers.tangential.tangential_noise`, at most σ_n, the one along their normals), and
    the union applies only when σ_t ≥ σ_n / 2 (:data:`ISOTROPIC_SHARE`: the noise is nearer
    isotropic than normal-only; docs/method.md, twelfth pass).
    With ``face_edges_smooth`` (``lines.smooth``), first a feature whose row lies on faces with no
    such pair is none (:func:`featdet.levers.facelines.smooth_face_rows`), whether the union applies or not.

    Returns
    -------
    dropped : ndarray of bool, shape (N,), or None
        The points no feature (``face_edges_smooth``'s rows).
    added : ndarray of bool, shape (N,), or None
        The points a feature after the drop (the union's band around the lines).
    """
    if lines is None or resolved.face_edges == "off":
        return None, None
    dropped = lines.smooth if resolved.face_edges_smooth and lines.smooth is not None else None
    if resolved.face_edges == "tangential" and lines.tangential < ISOTROPIC_SHARE * lines.noise:
        return dropped, None
    sigma = lines.tangential if resolved.face_edges == "tangential" else lines.noise
    return dropped, lines.distance <= line_band_limit(resolved, sigma)


def line_band_limit(resolved: ResolvedParams, sigma: float) -> float:
    """hypot(``crease_band``, √2 σ): how far from an edge line a point at the band's edge reads, its
    input displaced by isotropic noise of σ an axis (the two axes across the line). ``face_edges``'
    union (:func:`face_edge_rule`) and ``slab_labels``' band (:func:`slab_labels`) label within it."""
    unit = resolved.spacing if resolved.length_unit == "spacing" else 1.0
    return float(np.hypot(resolved.crease_band * unit, np.sqrt(2.0) * sigma))


def applied_face_edges(feature: np.ndarray, rule: tuple[np.ndarray | None, np.ndarray | None],
                       resolved: ResolvedParams) -> tuple[np.ndarray, ResolvedParams]:
    """``feature`` (N,) with :func:`face_edge_rule`'s ``rule`` applied (its drop, then its union), and
    ``resolved`` with α used = the share labelled (unchanged when the rule changes nothing)."""
    dropped, added = rule
    if dropped is None and added is None:
        return feature, resolved
    if dropped is not None:
        feature = feature & ~dropped
    if added is not None:
        feature = feature | added
    return feature, dataclasses.replace(resolved, alpha_used=float(np.count_nonzero(feature)) / max(feature.size, 1))


def ridge_and_face_lines(points: np.ndarray, normals: np.ndarray, feature: np.ndarray, saliency: np.ndarray,
                         lines: FaceLines | None, resolved: ResolvedParams, stats: CloudStats,
                         tree=None, stages: Stages | None = None) -> tuple[np.ndarray, ResolvedParams]:
    """The ridge band (:func:`thinned_band`, ``points`` the ones it reads) and ``face_edges``' lines
    (:func:`face_edge_labels`) in their order: on a filtered or slab-moved cloud the lines first, then
    the band (σ̂ > 0 after it); where the clip ran (``declined_lines``: ``lines`` and
    ``stats.filtered_from`` 0) the band first, which thins the cut's band alone, then the lines, which
    carry their own (docs/method.md, fourteenth pass); their rule (:func:`face_edge_rule`) is found
    once and applied to the labels before the band (for α used) and after it. Either way ``alpha_used``
    is the share the labels before the ridge band reach, the lines' included: the selection's α, as the
    label rules leave it, not thinned. Last, on a clipped cloud the filter declined, ``declined_support``
    (:func:`declined_support_applies`). ``stages``: the timed runner (:class:`Stages`; None: plain calls)."""
    def run(name, fn, *args):
        return fn(*args) if stages is None else stages(name, fn, *args)

    if lines is not None and stats.filtered_from == 0:
        rule = face_edge_rule(lines, resolved)
        _, resolved = applied_face_edges(feature, rule, resolved)  # alpha_used: the share before the band
        feature = run("ridge", thinned_band, points, normals, feature, saliency, resolved, stats, tree)
        feature, _ = applied_face_edges(feature, rule, resolved)
        if stages is not None:
            stages.done("face_edges", STAGE_END["ridge"])
    else:
        feature, resolved = run("face_edges", face_edge_labels, feature, lines, resolved)
        feature = run("ridge", thinned_band, points, normals, feature, saliency, resolved, stats, tree)
    if declined_support_applies(resolved, stats):
        feature = run("declined_support", supported_features, points, feature, resolved.feature_support, tree)
    return feature, resolved


def declined_support_applies(resolved: ResolvedParams, stats: CloudStats) -> bool:
    """``declined_support``: whether the final labels lose the features that have fewer than
    ``feature_support`` other features among their :data:`~featdet.levers.creases.SUPPORT_K` nearest
    input points (:func:`featdet.levers.creases.supported_features`): on a cloud the normal filter
    declined (its gate was read: ``stats.normal_scatter``) and the clip denoised (no filtered or
    slab-moved statistics: ``stats.filtered_from`` 0, σ̂ > 0), with the auto cut (as ``feature_support``
    in :func:`creases`). A filtered or slab-moved cloud that reads noise-free takes the rule in
    :func:`creases`; a clipped one reads noisy and would not. Alpha used is left as the labels before
    the ridge band give it (docs/method.md, sixteenth pass)."""
    return bool(resolved.declined_support and resolved.feature_support > 0
                and resolved.saliency_threshold_abs is not None and stats.normal_scatter is not None
                and stats.filtered_from == 0 and not stats.slabs and stats.noise > 0)


def slab_labels(points: np.ndarray, work: np.ndarray, feature: np.ndarray, lines: FaceLines | None,
                resolved: ResolvedParams, params: DetectParams, stats: CloudStats, work_tree=None) -> np.ndarray:
    """``slab_labels`` on a cloud ``declined_walls='slabs'`` moved (``lines.walls``; otherwise ``feature``
    as it is): ``'wall_band'`` first drops the features whose whole ball (on the moved cloud ``work``) lies
    on their own wall's two sides with no rim point (:func:`featdet.levers.slabedges.wall_interior`); then
    ``'band'`` and ``'wall_band'`` label every input point (``points``) within hypot(``crease_band``, √2 σ_f)
    of the features' own line (:func:`featdet.levers.slabedges.line_band`, the line read within
    :data:`~featdet.levers.slabedges.LINE_REACH_BALLS` ball radii; σ_f the noise read off the slabs'
    surfaces, ``lines.noise``: a band's edge point displaced by isotropic noise σ_f an axis reads that far
    from the line, ``face_edges``' rule). ``work_tree``: the detection's tree over ``work`` (a cKDTree or
    a tiled run's TiledTree; None: the balls' own search). Returns the labels, shape (N,) (α used stays the
    selection's, as the ridge band leaves it)."""
    if lines is None or lines.walls is None or params.slab_labels == "off":
        return feature
    radius = resolved.radius_abs  # the balls' (neighbourhoods: ball_radius, grown with σ̂)
    if params.slab_labels == "wall_band":
        feature = feature & ~wall_interior(work, feature, lines.walls.wall, lines.walls.rim, radius, work_tree)
    return line_band(points, feature, LINE_REACH_BALLS * radius, line_band_limit(resolved, lines.noise))


def filter_reach(params: DetectParams, stats: CloudStats) -> float | None:
    """``filter_reach='noise'``: the largest height above a point's filtered tangent plane at
    which the filter's position update reads a neighbour, the clip's limit ``denoise`` × σ̂
    (:func:`featdet.levers.denoise.filter_iterations`); None: no limit."""
    return params.denoise * stats.noise if params.filter_reach == "noise" else None


def face_limits(params: DetectParams, stats: CloudStats) -> tuple[float, float] | None:
    """``denoise_faces``: the ``noise`` and ``height`` arguments of
    :func:`featdet.levers.faces.face_projected` (σ̂ of the input and the clip's limit
    ``denoise`` × σ̂); None: no face projection."""
    return None if params.denoise_faces == "off" else (stats.noise, params.denoise * stats.noise)


def filtered_stats(work: np.ndarray, params: DetectParams, stats: CloudStats, work_tree=None):
    """``denoise_mode='normal_filter'``: the statistics, k-NN rows and thin walls of the
    filtered cloud (:func:`spacing_and_noise` of ``work``), which the rest of the
    detection reads instead of the input's: a cloud the filter made clean takes the
    clean path (``crease_band``, ``smooth_residual``, no noise levers).

    Returns
    -------
    stats : CloudStats
        With ``filtered_from`` = the input's σ̂.
    knn_idx : ndarray of int or None
        The normals' neighbours among ``work``.
    walls : Walls or None
    """
    new, knn_all, walls = spacing_and_noise(work, params, work_tree)
    knn_idx = None if knn_all is None else knn_all[:, : params.k_normals + 1]
    return dataclasses.replace(new, filtered_from=float(stats.noise)), knn_idx, walls


def ball_radius(resolved: ResolvedParams, params: DetectParams, noise: float) -> float:
    """The balls' radius r (a length): the resolved radius grown with σ̂ ``noise`` by ``radius_noise``,
    at most :data:`MAX_NOISE_RADIUS_RATIO` times the radius (:func:`neighbourhoods`; a tile's halo
    and the service's memory estimate size themselves by it)."""
    return min(resolved.radius_abs + params.radius_noise * noise, MAX_NOISE_RADIUS_RATIO * resolved.radius_abs)


def neighbourhoods(work: np.ndarray, resolved: ResolvedParams, params: DetectParams, stats: CloudStats,
                   work_tree=None, walls: Walls | None = None):
    """Ω⁰: the balls of radius r (grown with σ̂ by ``radius_noise``, at most 2x); the
    ball of a point on a thin wall keeps its own face (``walls``).

    Returns
    -------
    resolved : ResolvedParams
        With the radius used and σ̂.
    indptr, indices : CSR Ω⁰ neighbourhoods
    """
    radius_abs = ball_radius(resolved, params, stats.noise)
    resolved = dataclasses.replace(resolved, radius_abs=float(radius_abs), noise_abs=float(stats.noise))
    indptr, indices = radius_neighbors(work, resolved.radius_abs, work_tree, sort=False)
    if walls is not None and walls.wall.any():
        keep = own_face_mask(work, indptr, indices, walls.wall, walls.normal, walls.cut)
        indptr, indices = keep_entries(indptr, indices, keep, in_place=True)  # the balls' own arrays
    return resolved, indptr, indices


def normals_of(work: np.ndarray, knn_idx: np.ndarray | None, params: DetectParams, given: np.ndarray | None,
               stages: Stages, consume_knn: bool = False) -> np.ndarray:
    """The normals, shape (N, 3): the input ones, or PCA normals oriented by an MST.

    ``consume_knn``: the caller has no further use for ``knn_idx``, which the
    orientation may then reorder within its rows instead of copying (memory)."""
    if params.normals == "input":
        if given is None:
            raise ParameterError(
                "The 'normals' parameter is 'input' but the cloud has no normals (nx, ny, nz). "
                "Use normals='estimate'.",
                "normals",
            )
        try:
            used = check_normals(given, work.shape[0])
        except ValueError as exc:
            raise CloudFormatError(str(exc)) from None
        stages.done("normals")
        return used
    raw = covariance_normals(work, knn_idx)
    stages.done("normals")
    used = orient_mst(work, raw, knn_idx, overwrite=consume_knn, out=raw)  # raw: read by nothing else
    stages.done("orientation")
    return used


def weights(work: np.ndarray, normals: np.ndarray, indptr, indices, resolved: ResolvedParams) -> np.ndarray:
    """k_i, shape (N,): the bilateral weight of ρ_i and π_i (1 with ``weight='none'``)."""
    if resolved.weight == "none":
        return np.ones(work.shape[0])  # k = 1: rho and pi are not needed
    rho, pi = weight_terms(work, normals, indptr, indices, resolved.weight_statistic)
    return bilateral_weight(rho, pi, resolved.mu_n, resolved.mu_p_abs, resolved.weight)


def first_saliency(work: np.ndarray, normals: np.ndarray, weight: np.ndarray, indptr, indices,
                   resolved: ResolvedParams, params: DetectParams, stats: CloudStats, stages: Stages,
                   work_tree=None):
    """δ⁰ = k·D on Ω⁰; with ``scale_noise`` a point must also be salient at a wider scale.

    Returns
    -------
    delta0 : ndarray, shape (N,)
        The saliency the first round selects on.
    base_delta : ndarray, shape (N,)
        δ⁰ at the base scale alone (the auto cut reads it; the wide scale only vetoes).
    resolved : ResolvedParams
        With the wide radius, if used.
    """
    delta0 = weight * centroid_projection(work, normals, indptr, indices)
    base_delta = delta0
    ratio = wide_scale_ratio(params, stats, resolved.spacing)
    if ratio > 1.0:
        n_pts = work.shape[0]
        r_wide = resolved.radius_abs * ratio
        per_row = indices.size / max(n_pts, 1) * (r_wide / resolved.radius_abs) ** 2
        wide = weight * centroid_projection_wide(work, normals, r_wide, work_tree, per_row)
        delta0 = multiscale_saliency(delta0, wide, resolved.radius_abs, r_wide)
        del wide
        resolved = dataclasses.replace(resolved, wide_radius_abs=float(r_wide))
        stages.done("wide_scale")
    return delta0, base_delta, resolved


def wide_scale_noise(params: DetectParams, stats: CloudStats) -> float:
    """The noise that grows ``scale_noise``'s wider scale: σ̂ of the cloud; with ``scale_filtered``, on a
    cloud the normal filter made clean (σ̂ 0; not the declined walls' slabs, whose moved cloud also
    reads 0: there it loses, docs/method.md, thirteenth pass), the input's σ̂ (``filtered_from``);
    0: one scale."""
    if stats.noise > 0:
        return float(stats.noise)
    return float(stats.filtered_from) if params.scale_filtered and not stats.slabs else 0.0


def wide_scale_ratio(params: DetectParams, stats: CloudStats, spacing: float) -> float:
    """The wider scale's radius over the base ball's: 1 + ``scale_noise`` × the noise of
    :func:`wide_scale_noise` in spacings, at most ``MAX_SCALE_RATIO``; 1 when there is no wider scale
    (``scale_noise`` 0, or no noise to grow it). One rule for the detection, its tiles' halos and
    the tiles' memory reservation."""
    noise = wide_scale_noise(params, stats)
    if params.scale_noise <= 0 or noise <= 0:
        return 1.0
    return min(1.0 + params.scale_noise * noise / spacing, MAX_SCALE_RATIO)


def auto_cut(delta0: np.ndarray, base_delta: np.ndarray, resolved: ResolvedParams, stats: CloudStats,
             null: np.ndarray | None = None):
    """``alpha_mode='auto'``: α and the saliency threshold, from the first-round δ.

    The threshold is ``stats.cut`` when given (e.g. a whole cloud's, for one of its
    tiles), else Otsu's on ``base_delta`` (× ``auto_alpha_factor``, + ``noise_margin``·σ̂),
    raised with ``null`` (``declined_cut='faces'``: a mask of shape (N,) of face points,
    :func:`declined_null`) to :func:`featdet.levers.nullcut.null_mixture_cut` of ``delta0``
    against their ``delta0`` when that is higher; α is the share of points with ``delta0`` above it.
    """
    if stats.cut is not None:
        n = max(int(delta0.size), 1)
        return float(np.count_nonzero(delta0 > stats.cut)) / n, float(stats.cut)
    # The edge-mode test (cut_separation) reads the spread of δ as the shape's: on a
    # noisy cloud the noise alone makes δ unimodal and blurs the edge mode, so the test
    # says nothing about the shape there; it applies to clouds read as noise-free.
    # A filtered cloud keeps some of its noise's spread in δ too (filtered_from).
    separation = resolved.cut_separation if stats.noise == 0 and stats.filtered_from == 0 else 0.0
    alpha, cut = auto_alpha(delta0, resolved.auto_alpha_factor, resolved.min_saliency_abs,
                            reference=base_delta, margin=resolved.noise_margin * stats.noise,
                            separation=separation)
    if null is None:
        return alpha, cut
    # Only raised: the mixture's E leaves out the non-edge points near edges (higher δ⁰ than the
    # faces' interiors), so a cut it lowered would label them (docs/method.md, thirteenth pass).
    raised = null_mixture_cut(delta0, delta0[null], overwrite_null=True)[0]  # its gather sorted in place
    if raised is None or raised <= cut:
        return alpha, cut
    return float(np.count_nonzero(delta0 > raised)) / max(int(delta0.size), 1), raised


def selection(work: np.ndarray, normals: np.ndarray, weight: np.ndarray, indptr, indices, delta0: np.ndarray,
              base_delta: np.ndarray, resolved: ResolvedParams, stats: CloudStats, stages: Stages,
              null: np.ndarray | None = None):
    """The cut, then Algorithm 1's rounds. ``null``: ``declined_cut='faces'``'s face points (:func:`auto_cut`).

    Returns
    -------
    feature : ndarray of bool, shape (N,)
    saliency : ndarray of float64, shape (N,)
    resolved : ResolvedParams
        With α used (and the threshold, in auto mode).
    """
    n_pts = work.shape[0]
    if resolved.alpha_mode == "auto":
        alpha, threshold = auto_cut(delta0, base_delta, resolved, stats, null)
        targets = completed_schedule(n_pts, alpha, resolved.rounds)
        resolved = dataclasses.replace(resolved, alpha_used=alpha, saliency_threshold_abs=threshold)
    else:
        targets = feature_schedule(n_pts, resolved.alpha, resolved.rounds)
        resolved = dataclasses.replace(resolved, alpha_used=resolved.alpha)
    feature, saliency = structure_to_detail(
        work, normals, weight, indptr, indices, resolved, stages, targets=targets, delta0=delta0
    )
    return feature, saliency, resolved


def creases(work: np.ndarray, normals: np.ndarray, delta0: np.ndarray, feature: np.ndarray,
            resolved: ResolvedParams, stats: CloudStats, tree=None, face_code=None):
    """``crease_band`` (a point near the cut on a two-plane crease is a feature iff near its line;
    with ``crease_floor``, also a crease's point below the window) and ``smooth_residual`` (none on
    a smooth patch): :func:`featdet.levers.creases.crease_bands`; ``crease_faces`` (the lines of the
    whole cloud's faces, not on a filtered cloud: :func:`featdet.levers.face_creases.face_line_features`);
    then ``feature_support`` (none
    alone: :func:`featdet.levers.creases.supported_features`), on noise-free clouds. ``face_code``:
    ``crease_faces``' per-point codes when already computed (a tiled run's tiles,
    :func:`featdet.levers.face_creases.face_line_codes`). Returns the labels and ``resolved`` with
    α used = the share labelled."""
    cut = resolved.saliency_threshold_abs
    if not ((resolved.crease_band > 0 or resolved.smooth_residual > 0 or resolved.feature_support > 0)
            and cut is not None and stats.noise == 0):
        return feature, resolved
    unit = resolved.spacing if resolved.length_unit == "spacing" else 1.0
    feature = crease_bands(work, normals, delta0, feature, cut=cut, band=resolved.crease_band * unit,
                           spacing=resolved.spacing, floor=resolved.min_saliency_abs,
                           smooth=resolved.smooth_residual * unit, tree=tree,
                           neighbours=resolved.crease_neighbours, low=resolved.crease_floor,
                           corners=resolved.crease_corners)
    if resolved.crease_faces and resolved.crease_band > 0 and stats.filtered_from == 0:
        # The faces of a noise-free cloud (a filtered one keeps a residual the faces' tolerances do not allow).
        feature = face_line_features(work, normals, feature, ambiguous_rows(delta0, cut, resolved.min_saliency_abs),
                                     resolved.crease_band * unit, resolved.spacing, tree,
                                     smooth=resolved.crease_faces_smooth, narrow=resolved.crease_faces_narrow,
                                     code=face_code)
    feature = supported_features(work, feature, resolved.feature_support, tree)
    return feature, dataclasses.replace(resolved, alpha_used=float(np.count_nonzero(feature)) / max(feature.size, 1))


def one_round_selection(delta0: np.ndarray, base_delta: np.ndarray, resolved: ResolvedParams,
                        stats: CloudStats):
    """:func:`selection` with ``rounds=1``, which reads no geometry: the points with the
    top δ⁰ (all those above the auto cut), e.g. over the δ⁰ of a whole cloud's tiles.

    Runs the same code as :func:`selection` (one round splits no neighbourhood), with
    empty stand-ins for the points, normals and neighbourhoods.
    """
    if resolved.rounds != 1:
        raise ValueError("one_round_selection needs rounds=1")
    n, zero = int(delta0.size), np.broadcast_to  # stand-ins that hold no memory (a tiled cloud's N)
    return selection(np.empty((n, 0)), np.empty((n, 0)), zero(1.0, (n,)), zero(np.int64(0), (n + 1,)),
                     np.zeros(0, np.int32), delta0, base_delta, resolved, stats, None)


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
        if delta is not saliency:
            saliency[candidates] = delta[candidates]
        take = min(max(0, target - int(feature.sum())), candidates.size)
        last = z + 1 == len(targets)
        if last:  # only the chosen set matters: the top `take`, without sorting them all
            chosen = top_ranked(candidates, delta[candidates], take)
        else:
            # Descending δ; ties by index so that results are reproducible.
            order = candidates[np.lexsort((candidates, -delta[candidates]))]
            drop = min(int(round(params.gamma * order.size)), order.size - take)
            chosen = order[:take]
        # Only points salient beyond the floor may become features (floor 0: the paper).
        if params.min_saliency_abs > 0:
            chosen = chosen[delta[chosen] > params.min_saliency_abs]
        feature[chosen] = True
        if last:
            candidates = candidates[:0]
        else:
            candidates = np.sort(order[take : order.size - drop])
        if z + 1 < len(targets) and candidates.size:
            mask = split(points, normals, indptr, indices, mask, candidates)
        if stages is not None:
            span = STAGE_END["rounds"] - STAGE_END["weights"]
            stages.done(f"round_{z + 1}", STAGE_END["weights"] + span * (z + 1) / len(targets))
    return feature, saliency


def thinned_band(points: np.ndarray, normals: np.ndarray, feature: np.ndarray, saliency: np.ndarray,
                 resolved: ResolvedParams, stats: CloudStats, tree=None) -> np.ndarray:
    """``ridge_band`` on a noisy cloud (σ̂ > 0): the features within ``ridge_band`` of the
    ridge of δ (:mod:`featdet.levers.ridge`; ``points`` = the input ones, not the denoised)."""
    if not (resolved.ridge_band > 0 and stats.noise > 0 and feature.any()):
        return feature
    unit = resolved.spacing if resolved.length_unit == "spacing" else 1.0
    cut = resolved.saliency_threshold_abs
    cut = float(saliency[feature].min()) if cut is None else cut
    return thin_to_ridge(points, normals, feature, saliency, resolved.ridge_band * unit,
                         RIDGE_REACH * resolved.spacing, RIDGE_FLOOR * cut, tree)


def boundary_points(points: np.ndarray, resolved: ResolvedParams, tree=None):
    """The boundary score and labels, on the input points (not the denoised ones).

    Returns
    -------
    score : ndarray, shape (N,)
    boundary : ndarray of bool, shape (N,)
    resolved : ResolvedParams
        With the boundary radius used.
    """
    unit = resolved.spacing if resolved.length_unit == "spacing" else 1.0
    rb = resolved.boundary_radius * unit if resolved.boundary_radius > 0 else 2.0 * resolved.radius_abs
    resolved = dataclasses.replace(resolved, boundary_radius_abs=rb)
    if resolved.boundary_threshold < 1.0:
        score, boundary = detect_boundary(points, rb, resolved.boundary_threshold, tree)
    else:
        n_pts = points.shape[0]
        score = np.zeros(n_pts)
        boundary = np.zeros(n_pts, dtype=bool)
    return score, boundary, resolved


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

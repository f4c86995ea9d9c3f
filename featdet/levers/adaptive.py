"""Choices made from the data: the noise level and the share α of feature points.

A user rarely knows α: with ``alpha_mode='auto'`` α is read off the
distribution of the first-round saliency δ⁰ instead of being fixed.

- :func:`estimate_noise` — σ̂, the median over the cloud of the RMS distance of a
  point's ``k`` nearest neighbours (itself included) to their least-squares plane.
  On a smooth surface sampled without noise it is ~0 (curvature contributes
  ``O(κ·h²)`` at the k-NN scale ``h``); with Gaussian noise of standard deviation σ
  along the normal it grows like ``σ·sqrt((k−3)/k)``. The median ignores the minority
  of points whose patch straddles an edge. :func:`estimate_noise_two_scale`
  (``noise_model='two_scale'``) also removes the part due to curvature, from the
  growth of the residual between 8 and 16 neighbours; :func:`estimate_noise_wide`
  (``'wide'``) repeats it on 16 and 32 neighbours, where it does not saturate when
  the noise nears the spacing.
- :func:`otsu_threshold` — Otsu's threshold (maximum between-class variance) of a
  sample, from a fixed 256-bin histogram over ``[0, q99.5]`` (deterministic, O(N)).
- :func:`auto_threshold` / :func:`auto_alpha` — features are the points with
  ``δ⁰ > max(factor · Otsu(δ⁰), floor)`` (+ ``noise_margin`` · σ̂; with ``scale_noise``
  Otsu is taken on the base scale and the cut applied to the multi-scale δ⁰). On a CAD shape δ⁰ is bimodal (≈0 on faces,
  large on edges); Otsu sits between the modes, and a factor > 1 moves the cut
  towards the edge mode, which narrows the bands (the default is 1: docs/method.md).
  The floor (``min_saliency``) keeps a shape without edges (a plane: δ⁰ ≈ 0
  everywhere, Otsu then splits round-off) free of features.

All functions are vectorised; none loops over points.
"""

from __future__ import annotations

import numpy as np

from .. import _backend


def _kernels():
    """The compiled kernels behind this module (imports Numba: numba backend only)."""
    from ..kernels import normals

    return normals


#: Neighbours used by the noise estimate (the smallest patch whose plane is stable).
NOISE_K = 8
#: Histogram bins of the Otsu threshold.
OTSU_BINS = 256
#: Upper quantile of the histogram range (a few huge corner values must not squash it).
OTSU_UPPER_QUANTILE = 99.5


def plane_residuals(points: np.ndarray, knn_idx: np.ndarray, k: int = NOISE_K) -> np.ndarray:
    """RMS distance of each point's first ``k`` neighbours to their least-squares plane.

    Parameters
    ----------
    points : ndarray, shape (N, 3)
    knn_idx : ndarray of int, shape (N, K), K >= k
        Nearest neighbours of each point (itself first), as from
        :func:`featdet.neighbors.knn`.
    k : int

    Returns
    -------
    ndarray, shape (N,)
        ``sqrt(λ_min)`` of each k-neighbourhood covariance (a length).
    """
    if _backend.use_numba():  # compiled kernel; the code below is the reference
        return _kernels().plane_residuals(points, knn_idx, k)
    return _residuals_reference(points, knn_idx, k)


def plane_residual_pair(points: np.ndarray, knn_idx: np.ndarray, ka: int = NOISE_K, kb: int = 16):
    """:func:`plane_residuals` of the first ``ka`` and of the first ``kb`` neighbours of
    every row (the same values), in one pass over the rows on the numba backend."""
    if _backend.use_numba():  # compiled kernel; the code below is the reference
        return _kernels().plane_residual_pair(points, knn_idx, ka, kb)
    return _residuals_reference(points, knn_idx, ka), _residuals_reference(points, knn_idx, kb)


def _rows_plane_residuals(points: np.ndarray, nbr: np.ndarray, k: int) -> np.ndarray:
    """:func:`plane_residuals` of the neighbourhoods listed by ``nbr`` (M, K), any rows."""
    if nbr.shape[0] == points.shape[0]:  # every point's row, itself first: no gathering
        return plane_residuals(points, nbr, k)
    if _backend.use_numba():  # compiled kernel; the code below is the reference
        return _kernels().rows_plane_residuals(points, nbr, k)
    return _residuals_reference(points, nbr, k)


def _residuals_reference(points: np.ndarray, nbr: np.ndarray, k: int) -> np.ndarray:
    k = min(k, nbr.shape[1])
    out = np.empty(nbr.shape[0])
    step = max(1, 2_000_000 // max(k, 1))
    for s in range(0, nbr.shape[0], step):
        nb = points[nbr[s : s + step, :k]]
        nb = nb - nb.mean(axis=1, keepdims=True)
        cov = np.einsum("cki,ckj->cij", nb, nb) / k
        out[s : s + step] = np.sqrt(np.maximum(np.linalg.eigvalsh(cov)[:, 0], 0.0))
    return out


def estimate_noise(points: np.ndarray, knn_idx: np.ndarray, k: int = NOISE_K) -> float:
    """σ̂: the median k-NN plane residual (a length; 0 on a clean plane).

    See the module docstring. Measured on the PCEDNet clouds (in units of the mean
    spacing r̄): clean ABC 0.00–0.02, ABC with noise 0.04 0.32–0.35, SHREC 0.03–0.10.
    """
    if knn_idx.shape[1] < 4:
        return 0.0
    return float(np.median(plane_residuals(points, knn_idx, k)))


#: Larger neighbourhood of the curvature-corrected noise estimate.
NOISE_K_WIDE = 16
#: (R_16 / R_8)² of pure Gaussian noise on a plane (measured: 1.43–1.59 for
#: σ = 0.1–0.3 spacings); a curved noise-free patch gives 4 (R_k ∝ k).
NOISE_GROWTH = 1.5


def estimate_noise_two_scale(points: np.ndarray, knn_idx: np.ndarray,
                             k: int = NOISE_K, k_wide: int = NOISE_K_WIDE, face=None,
                             residuals=None) -> float:
    """σ̂ with the curvature part of the plane residual removed (``noise_model='two_scale'``).

    The residual of a k-neighbourhood mixes noise and curvature: ``R_k² ≈ σ_k² + b²k²``,
    where the noise term barely grows with k (``σ_16² ≈ 1.5 σ_8²``) while a curved
    patch's height spread grows like its area (``R_k ∝ k``). Two scales separate
    them: per point ``b² = (R_16² − 1.5 R_8²)/(16² − 1.5·8²)`` and
    ``σ_i² = R_8² − 8² b² = 1.6 R_8² − 0.4 R_16²``, clipped to ``[0, R_8²]``; σ̂ is the
    median of σ_i. Pure noise gives ``σ̂ = median R_8`` (the ``plane`` estimate), a
    noise-free curved surface 0 (measured: SHREC 0.00–0.003 spacings instead of
    0.02–0.075; ABC with noise 0.04 0.25–0.27 instead of 0.30–0.34).

    ``residuals``: the plane residuals of ``k`` and ``k_wide`` neighbours, if computed
    already (:func:`plane_residual_pair`).
    """
    if knn_idx.shape[1] < k_wide:
        return estimate_noise(points, knn_idx, k)
    return _two_scale_noise(points, knn_idx, k, k_wide, face, residuals)


def _two_scale_noise(points: np.ndarray, nbr: np.ndarray, ka: int, kb: int, face=None, residuals=None) -> float:
    """Median over the rows of ``nbr`` of σ_i from the residuals of ka and kb neighbours:
    σ_i² = R_a² − ka² b² with b² = (R_b² − g R_a²)/(kb² − g ka²), clipped to [0, R_a²].

    ``face`` = (wall, spread) of :func:`featdet.levers.sheets.sheet_split`: a point on a thin wall
    has residuals that measure the wall's thickness, and its own face's spread measures
    noise and that face's curvature (a curved wall); both bound its noise from above, so
    it gets the smaller.
    """
    return float(np.sqrt(np.median(two_scale_variances(points, nbr, ka, kb, face, residuals))))


def two_scale_variances(points: np.ndarray, nbr: np.ndarray, ka: int, kb: int, face=None,
                        residuals=None) -> np.ndarray:
    """σ_i² of :func:`_two_scale_noise` for every row of ``nbr``, shape (M,): the median
    of these over the cloud is σ̂², so parts of a cloud (tiles) can each compute theirs."""
    ra, rb = residuals if residuals is not None else (_rows_plane_residuals(points, nbr, ka),
                                                       _rows_plane_residuals(points, nbr, kb))
    if _backend.use_numba() and ra.dtype == np.float64 and rb.dtype == np.float64:  # compiled; below: the reference
        wall, spread = face if face is not None else (np.zeros(1, dtype=bool), np.zeros(1))
        return _kernels().two_scale_sig2(np.ascontiguousarray(ra), np.ascontiguousarray(rb), float(ka), float(kb),
                                         float(NOISE_GROWTH), np.ascontiguousarray(wall, dtype=bool),
                                         np.ascontiguousarray(spread, dtype=np.float64), face is not None,
                                         np.empty(ra.size))
    ra2 = ra ** 2
    rb2 = rb ** 2
    g, ka, kb = NOISE_GROWTH, float(ka), float(kb)
    b2 = (rb2 - g * ra2) / (kb * kb - g * ka * ka)
    sig2 = np.clip(ra2 - ka * ka * b2, 0.0, ra2)
    if face is not None:
        wall, spread = face
        sig2 = np.where(wall, np.minimum(spread ** 2, sig2), sig2)
    return sig2


#: Neighbours of the wider pair of ``noise_model='wide'`` (residuals of 16 and 32 NN).
NOISE_K_WIDEST = 32
#: Two-scale σ̂ below this share of the spacing is read as no noise by ``'wide'``: the
#: estimate's own bias on noise-free shapes (measured 0.000–0.016 h on SHREC and clean
#: ABC; the noisy clouds give 0.25–0.3 h).
NOISE_GATE = 0.02
#: Points whose 33 neighbours the ``'wide'`` estimate queries, at most (an even sample of
#: a larger cloud in spatial order: the median of 50K residuals is as stable as of all).
NOISE_SAMPLE = 50_000
#: Largest ratio of the ``'wide'`` estimate to the two-scale one: the wide pair also sees
#: the shape on small models, the 8/16 pair bounds how much of it can be noise.
NOISE_WIDE_GAIN = 2.5


def estimate_noise_wide(points: np.ndarray, knn_idx: np.ndarray, spacing: float,
                        small: float | None = None) -> float:
    """σ̂ of ``noise_model='wide'``: the two-scale estimate from 16 and 32 neighbours.

    The 8-NN residual saturates once the noise σ nears the spacing: the 8 nearest
    neighbours of a point are then the ones nearest to it *across* the noisy layer, and
    the density spacing h itself grows with σ, so the two-scale σ̂/h stays at 0.25–0.29
    from σ = 0.5 h to σ = 3 h (ABC with noise 0.04, Fandisk at 0.3–2.5 %). The same
    estimate on 16 and 32 neighbours, whose balls are twice as wide, keeps growing
    (0.38–0.40 h, 0.47 h, 0.59 h) but also sees the shape of small models, so it is
    kept within ``[1, NOISE_WIDE_GAIN]`` × the 8/16 estimate ``small``, and a ``small``
    below ``NOISE_GATE`` × ``spacing`` (the estimate's bias on noise-free curved
    shapes) gives 0.

    The residuals are those of the rows of ``knn_idx``, which may list the neighbours
    of a sample of the points only (the median needs no more: the detector samples
    ``NOISE_SAMPLE`` of a large cloud); ``small`` is then required.

    Parameters
    ----------
    points : ndarray, shape (N, 3)
    knn_idx : ndarray of int, shape (M, K), K > NOISE_K_WIDEST
        Nearest neighbours (the point itself first) of M of the points, M <= N.
    spacing : float
        The spacing unit h (a length).
    small : float, optional
        :func:`estimate_noise_two_scale` of the whole cloud; computed from ``knn_idx``
        (all points) if omitted.
    """
    if small is None:
        small = estimate_noise_two_scale(points, knn_idx)
    if not small >= NOISE_GATE * spacing:
        return 0.0
    if knn_idx.shape[1] <= NOISE_K_WIDEST:
        return float(small)
    wide = _two_scale_noise(points, knn_idx, NOISE_K_WIDE, NOISE_K_WIDEST)
    return float(np.clip(wide, small, NOISE_WIDE_GAIN * small))


def otsu_threshold(values: np.ndarray, bins: int = OTSU_BINS, upper: float | None = None) -> float:
    """Otsu's threshold of ``values`` (N,) (non-negative), or 0 when undefined.

    The histogram spans ``[0, q]`` with ``q`` the 99.5th percentile (larger values
    are counted in the last bin; ``upper``: that percentile, already computed). Returns
    the centre of the bin that maximises the between-class variance
    ``w0·w1·(m0 − m1)²``; 0 when all values are equal.
    """
    values = np.asarray(values, dtype=np.float64)
    if values.size == 0:
        return 0.0
    hi = float(np.percentile(values, OTSU_UPPER_QUANTILE)) if upper is None else float(upper)
    if not hi > 0:
        return 0.0
    hist, edges = np.histogram(np.clip(values, 0.0, hi), bins=bins, range=(0.0, hi))
    centres = 0.5 * (edges[:-1] + edges[1:])
    p = hist / hist.sum()
    w0 = np.cumsum(p)
    m = np.cumsum(p * centres)
    w1 = 1.0 - w0
    valid = (w0 > 1e-12) & (w1 > 1e-12)
    if not valid.any():
        return 0.0
    between = np.zeros(bins)
    between[valid] = (m[-1] * w0[valid] - m[valid]) ** 2 / (w0[valid] * w1[valid])
    return float(centres[int(np.argmax(between))])


#: Re-splits of the upper class at most (``cut_separation``): each takes the tail's own
#: Otsu threshold; two reach from a curvature mode to the edge mode on the shapes measured.
MAX_RESPLITS = 2


def split_separation(values: np.ndarray, threshold: float) -> float:
    """Share of the variance of ``values`` (N,) that the split at ``threshold`` explains,
    ``w0·w1·(m1 − m0)² / var`` (Otsu's criterion, normalised), in [0, 1]; 0 if undefined."""
    values = np.asarray(values, dtype=np.float64)
    upper = values > threshold
    n1 = int(np.count_nonzero(upper))
    var = float(values.var()) if values.size else 0.0
    if n1 == 0 or n1 == values.size or not var > 0:
        return 0.0
    return _explained_share(values.size, n1, var, float(values[upper].mean() - values[~upper].mean()))


def _explained_share(n: int, n1: int, var: float, gap: float) -> float:
    """:func:`split_separation` from the split's counts (n1 of n above), the variance of
    all n values and the gap between the classes' means (both classes non-empty, var > 0)."""
    w1 = n1 / n
    return w1 * (1.0 - w1) * gap * gap / var


#: Pooled standard deviations between the two classes' means above which a split is a
#: valley whatever share of the variance it explains (unimodal samples: at most ~4.5).
MIN_CLASS_DISTANCE = 5.0


def class_distance(values: np.ndarray, threshold: float) -> float:
    """Distance between the means of the two classes of the split at ``threshold``, in
    pooled within-class standard deviations (Fisher's d'); inf if both are constant, 0
    if a class is empty."""
    values = np.asarray(values, dtype=np.float64)
    upper = values > threshold
    n1 = int(np.count_nonzero(upper))
    if n1 == 0 or n1 == values.size:
        return 0.0
    hi, lo = values[upper], values[~upper]
    return _fisher_distance(values.size, n1, lo.var(), hi.var(), float(hi.mean() - lo.mean()))


def _fisher_distance(n: int, n1: int, lo_var: float, hi_var: float, gap: float) -> float:
    """:func:`class_distance` from the split's counts (n1 of n above, both classes
    non-empty), the classes' variances and the gap between their means."""
    w1 = n1 / n
    pooled = (1.0 - w1) * lo_var + w1 * hi_var
    return gap / float(np.sqrt(pooled)) if pooled > 0 else float("inf")


def _var_consumed(x: np.ndarray) -> float:
    """``x.var()`` (NumPy's: the pairwise sum of the squared deviations from the mean over
    ``x.size``), computed in ``x`` itself: ``x`` is overwritten, no temporary of its size.
    ``tests/test_cut.py`` holds it equal to ``np.var``."""
    n = x.size
    mean = np.add.reduce(x) / n
    np.subtract(x, mean, out=x)
    np.square(x, out=x)
    return float(np.add.reduce(x) / n)


def separated_otsu(values: np.ndarray, min_separation: float, max_resplits: int = MAX_RESPLITS) -> float:
    """Otsu's threshold, taken again on the upper class while the split is not a valley.

    Otsu always splits a sample in two. When δ has an edge mode apart from the face and
    curvature values, the split explains most of its variance (0.7–0.9 on CAD clouds);
    a unimodal sample's best split explains much less whatever its shape (Gaussian
    2/π ≈ 0.64, exponential 0.65, half-normal 0.68, log-normal below). Then the cut may
    lie inside the curvature mode (a cylinder or fillet with few sharp edges), so while
    the split explains less than ``min_separation`` of the variance, the cut moves to the
    Otsu threshold of the values above it, at most ``max_resplits`` times. The explained
    share is ``w0·w1·gap²/var``: it shrinks with the smaller class, so a split whose
    classes lie :data:`MIN_CLASS_DISTANCE` pooled standard deviations apart is kept
    whatever it explains (sharp edges on 1 % of the points, e.g. the rims of a long
    cylinder: 11–13 apart; the best split of a unimodal sample: Gaussian 2.5,
    exponential 3.5, log-normal σ=1 4.5). Values are clipped at their 99.5th percentile
    ``hi`` first, as in :func:`otsu_threshold`.

    The value of :func:`separated_otsu_reference` (the same NumPy reductions over the same
    arrays, so the same float) in less memory: one temporary of N values at a time, then
    each class of a split once, not the clipped copy, both classes and a variance's
    temporary at once (~3 × 8 bytes a point more). A split at ``t < hi`` leaves the lower
    class unclipped, so the classes come from ``values`` itself. ``tests/test_cut.py``
    holds the two equal.
    """
    values = np.asarray(values, dtype=np.float64)
    n = values.size
    if n == 0:
        return 0.0
    hi = float(np.percentile(values, OTSU_UPPER_QUANTILE))  # once, for both (a copy and a partition of N)
    t = otsu_threshold(values, upper=hi)
    if min_separation <= 0:
        return t
    clipped = np.minimum(values, hi)
    var = _var_consumed(clipped)  # the clipped values' variance, the same for every split
    del clipped
    for _ in range(max_resplits):
        # The clipped values above t: those of values above t, when t < hi (else none).
        upper = values > t if hi > t else np.zeros(n, dtype=bool)
        n1 = int(np.count_nonzero(upper))
        up = np.minimum(values[upper], hi)  # the tail, whose own Otsu threshold a resplit takes
        if 0 < n1 < n:
            lo = values[~upper]  # at most t < hi: not clipped
            del upper
            gap = float(up.mean() - lo.mean())
            if var > 0 and _explained_share(n, n1, var, gap) >= min_separation:
                break
            if _fisher_distance(n, n1, _var_consumed(lo), up.var(), gap) >= MIN_CLASS_DISTANCE:
                break
            del lo
        t_up = otsu_threshold(up)
        if not t_up > t:
            break
        t = t_up
    return t


def separated_otsu_reference(values: np.ndarray, min_separation: float, max_resplits: int = MAX_RESPLITS) -> float:
    """:func:`separated_otsu` as the rule reads, from :func:`split_separation` and
    :func:`class_distance` on the clipped values (the reference of the lean one)."""
    values = np.asarray(values, dtype=np.float64)
    if values.size == 0:
        return 0.0
    hi = float(np.percentile(values, OTSU_UPPER_QUANTILE))  # once, for both (a copy and a partition of N)
    t = otsu_threshold(values, upper=hi)
    if min_separation <= 0:
        return t
    v = np.minimum(values, hi)
    for _ in range(max_resplits):
        if split_separation(v, t) >= min_separation or class_distance(v, t) >= MIN_CLASS_DISTANCE:
            break
        t_up = otsu_threshold(v[v > t])
        if not t_up > t:
            break
        t = t_up
    return t


def auto_threshold(delta: np.ndarray, factor: float, floor: float = 0.0, separation: float = 0.0) -> float:
    """The saliency cut of ``alpha_mode='auto'``: ``max(factor · T(δ), floor)``, with T
    :func:`separated_otsu` (plain Otsu when ``separation`` is 0)."""
    return max(float(factor) * separated_otsu(delta, separation), float(floor))


def auto_alpha(delta: np.ndarray, factor: float, floor: float = 0.0, *,
               reference: np.ndarray | None = None, margin: float = 0.0,
               separation: float = 0.0) -> tuple[float, float]:
    """α chosen from the saliency distribution.

    Parameters
    ----------
    delta : ndarray, shape (N,)
        First-round saliency δ⁰ of every point.
    factor : float
        Multiple of Otsu's threshold (``auto_alpha_factor``).
    floor : float
        Absolute saliency at or below which no point is a feature.
    reference : ndarray, shape (N,), optional
        Values whose Otsu threshold sets the cut (``delta`` when omitted); with
        ``scale_noise`` the base-scale δ, while ``delta`` is the multi-scale one.
    margin : float
        Added to the cut (``noise_margin`` × σ̂, a length).
    separation : float
        ``cut_separation``: see :func:`separated_otsu` (0 = plain Otsu).

    Returns
    -------
    alpha : float
        Share of the points with ``δ > threshold`` (may be 0).
    threshold : float
    """
    threshold = auto_threshold(delta if reference is None else reference, factor, floor,
                               separation) + float(margin)
    n = max(int(np.asarray(delta).size), 1)
    return float(np.count_nonzero(delta > threshold)) / n, threshold


def feature_schedule(n_points: int, alpha: float, rounds: int) -> list[int]:
    """Cumulative |F| targets per round: α·M/2, then +α·M/4 per round, capped at α·M."""
    target = int(round(alpha * n_points))
    cumulative, share, step = [], 0.0, 0.5
    for _ in range(rounds):
        share = min(1.0, share + step)
        step = 0.25
        cumulative.append(int(round(share * target)))
    return cumulative


def completed_schedule(n_points: int, alpha: float, rounds: int) -> list[int]:
    """Cumulative |F| targets: the paper's α·M/2, +α·M/4, ... with the last round
    completing α·M.

    For ``rounds = 3`` this equals the paper's schedule (1/2, 3/4, 1); for fewer
    rounds the last one takes the rest, so that an α chosen from the data is reached
    (``rounds = 1``: all α·M at once, i.e. a plain threshold on δ⁰).
    """
    target = int(round(alpha * n_points))
    out, share, step = [], 0.0, 0.5
    for z in range(rounds):
        share = min(1.0, share + step)
        step = 0.25
        out.append(int(round((1.0 if z == rounds - 1 else share) * target)))
    return out


#: Neighbour rank whose distance gives the density spacing.
DENSITY_K = 16


def local_spacings(points: np.ndarray, knn_idx: np.ndarray, k: int = DENSITY_K) -> np.ndarray:
    """Per-point spacing ``d_k(p_i)·sqrt(π/k)`` ≈ 1/sqrt(local density), shape (N,).

    Parameters
    ----------
    points : ndarray, shape (N, 3)
    knn_idx : ndarray of int, shape (N, K)
        Nearest neighbours, itself first; column ``min(k, K − 1)`` is used.
    """
    col = min(k, knn_idx.shape[1] - 1)
    if col < 1:
        raise ValueError("density spacing needs at least one neighbour per point")
    d = neighbour_distances(points, knn_idx, col)
    return d * np.sqrt(np.pi / col)


#: Rows of the kNN array whose distances are gathered at once (two (rows, 3) temporaries).
DISTANCE_CHUNK = 1 << 20


def neighbour_distances(points: np.ndarray, knn_idx: np.ndarray, col: int) -> np.ndarray:
    """||p_i − p_knn[i, col]|| for every row, shape (N,), computed in chunks of rows.

    The same values as one ``np.linalg.norm`` over all rows (element by element), without
    its two (N, 3) temporaries: 480 MB at 10M points, the peak of the statistics pass.
    """
    n = knn_idx.shape[0]
    out = np.empty(n)
    if _backend.use_numba() and knn_idx.dtype in (np.int32, np.int64) and knn_idx.flags.c_contiguous:  # compiled
        return _kernels().column_distances(np.ascontiguousarray(points, dtype=np.float64), knn_idx, int(col), out)
    for s in range(0, n, DISTANCE_CHUNK):
        e = min(n, s + DISTANCE_CHUNK)
        out[s:e] = np.linalg.norm(points[knn_idx[s:e, col]] - points[s:e], axis=1)
    return out


def density_spacing(points: np.ndarray, knn_idx: np.ndarray, k: int = DENSITY_K,
                    local: np.ndarray | None = None) -> float:
    """Sampling-invariant spacing h = sqrt(area per point), from k-NN distances.

    With an areal density ρ, the k-th neighbour lies at ``d_k ≈ sqrt(k / (π ρ))``, so
    ``h = median_i(d_k(p_i)) · sqrt(π / k) ≈ 1/sqrt(ρ)``. Unlike the mean
    nearest-neighbour distance r̄ (which is ≈ 0.5/sqrt(ρ) for random sampling but
    ≈ 0.93/sqrt(ρ) for blue-noise sampling), h does not depend on how regular the
    sampling is, so a radius of "c spacings" holds about the same number of points on
    any cloud (c = 2: about 4π ≈ 13).

    Parameters
    ----------
    points : ndarray, shape (N, 3)
    knn_idx : ndarray of int, shape (N, K)
        Nearest neighbours, itself first; column ``min(k, K − 1)`` is used.
    local : ndarray, shape (N,), optional
        :func:`local_spacings` if already computed.
    """
    if local is None:
        local = local_spacings(points, knn_idx, k)
    return float(np.median(local))


def top_ranked(ids: np.ndarray, values: np.ndarray, take: int) -> np.ndarray:
    """The first ``take`` of ``ids`` (ascending) ranked by descending ``values``, ties by
    id: ``ids[np.lexsort((ids, -values))][:take]`` as a set (in id order), found by a
    partition instead of a full sort (speed: O(N))."""
    size = ids.size
    if take >= size:
        return ids
    if take <= 0:
        return ids[:0]
    if np.isnan(values).any():  # NaN ranks last in the sort: keep its rule
        return np.sort(ids[np.lexsort((ids, -values))][:take])
    kth = size - take
    v = np.partition(values, kth)[kth]  # the take-th largest value
    inside = values > v
    tied = np.flatnonzero(values == v)[: take - int(np.count_nonzero(inside))]  # lowest ids first
    inside[tied] = True
    return ids[inside]


def _nearest_other_positive(points: np.ndarray, knn_idx: np.ndarray) -> bool:
    """Whether some point's nearest other point is at a distance > 0 (r̄ > 0).

    ``knn_idx`` rows are sorted by distance with the point itself among the first two
    (first unless it has a duplicate), so the distance to its nearest other point is
    the larger of the first two distances of its row.
    """
    if knn_idx.shape[1] < 2:
        return False
    head = knn_idx[: min(4096, knn_idx.shape[0])]  # settles it on nearly every cloud (speed)
    if bool((neighbour_distances(points, head, 1) > 0).any()):
        return True
    for col in (1, 0):  # column 1 settles it on any cloud with a distinct pair
        d = neighbour_distances(points, knn_idx, col)
        if bool((d > 0).any()):
            return True
    return False

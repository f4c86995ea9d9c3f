"""Noise-clipped projection: denoise a cloud without rounding its sharp edges.

The ``denoise`` lever. Each point moves along the PCA normal of its k nearest
neighbours towards their least-squares plane, by its signed height
``h_i = (p_i − c_i)·n_i`` (``c_i`` the neighbours' centroid) **clipped to**
``±limit``, with ``limit = denoise · σ̂`` (σ̂ from
:func:`featdet.levers.adaptive.estimate_noise`)::

    p_i' = p_i − clip(h_i, −limit, limit) · n_i

Why clip: the height of a point of a flat but noisy patch is the noise itself,
``|h| ≲ 3σ``, and is removed; the height of a point on a sharp edge is geometric,
``|h| ~ (k-NN radius)·sin(angle/2)``, much larger than σ, and is only reduced by
``limit`` — the edge keeps its shape instead of being rounded off as a plain
projection (``limit = ∞``) or an MLS smoothing would do. On a clean cloud σ̂ ≈ 0, so
nothing moves: the lever is inert where it is not needed.

One pass, vectorised (chunked einsum + batched 3×3 eigh), no loop over points.
"""

from __future__ import annotations

import numpy as np

from .. import _backend
from .adaptive import NOISE_SAMPLE
from .creases import CREASE_MIN_ANGLE


def _kernels():
    """The compiled kernels behind this module (imports Numba: numba backend only)."""
    from ..kernels import normals

    return normals


def local_planes(points: np.ndarray, knn_idx: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Centroid and unit PCA normal of each point's k-neighbourhood.

    Parameters
    ----------
    points : ndarray, shape (N, 3)
    knn_idx : ndarray of int, shape (N, k)

    Returns
    -------
    centroids, normals : ndarray, shape (N, 3)
    """
    if _backend.use_numba():  # compiled kernel; the code below is the reference
        return _kernels().local_planes(points, knn_idx)
    n, k = knn_idx.shape
    cen = np.empty((n, 3))
    nrm = np.empty((n, 3))
    step = max(1, 2_000_000 // max(k, 1))
    for s in range(0, n, step):
        nb = points[knn_idx[s : s + step]]
        c = nb.mean(axis=1)
        d = nb - c[:, None, :]
        cov = np.einsum("cki,ckj->cij", d, d)
        _, vecs = np.linalg.eigh(cov)
        cen[s : s + step] = c
        nrm[s : s + step] = vecs[:, :, 0]
    return cen, nrm


def clipped_projection(points: np.ndarray, knn_idx: np.ndarray, limit: float) -> np.ndarray:
    """Move each point towards its k-NN plane by at most ``limit`` (a length).

    Parameters
    ----------
    points : ndarray, shape (N, 3)
    knn_idx : ndarray of int, shape (N, k)
        Nearest neighbours (the point itself included).
    limit : float
        Largest displacement; 0 returns a copy of ``points``.

    Returns
    -------
    ndarray, shape (N, 3)
    """
    points = np.asarray(points, dtype=np.float64)
    if not limit > 0:
        return points.copy()
    cen, nrm = local_planes(points, knn_idx)
    height = np.einsum("ij,ij->i", points - cen, nrm)
    return points - np.clip(height, -limit, limit)[:, None] * nrm


# ----------------------------------------------------------------------------- normal filtering

#: Iterations of the bilateral normal filter and of the position update
#: (``denoise_mode='normal_filter'``).
NORMAL_ITERS = 10
POSITION_ITERS = 5

#: Largest normal scatter σ_r at which the filter runs: half the normal difference
#: ‖n_a − n_b‖ = 2 sin(15°) ≈ 0.52 of two faces meeting at the sharp-edge angle (30°,
#: :data:`featdet.levers.creases.CREASE_MIN_ANGLE`), i.e. such faces are two scatters
#: apart. Noisier normals cannot tell a shallow crease's faces apart (the range weight
#: then smooths across it): :func:`normal_filtered` returns None and the caller clips.
SEPARABLE_SCATTER = float(np.sin(np.radians(CREASE_MIN_ANGLE / 2.0)))


def _aligned(normals: np.ndarray, rows: np.ndarray, own: np.ndarray) -> np.ndarray:
    """The normals of ``rows`` (shape (C, k)), each flipped to agree with ``own`` (C, 3):
    PCA normals are unoriented, so a neighbour's normal counts with the sign nearer to one's own."""
    nj = normals[rows]
    sign = np.where(np.einsum("ckj,cj->ck", nj, own) < 0, -1.0, 1.0)
    return nj * sign[..., None]


def _chunks(n: int, k: int):
    step = max(1, 1_000_000 // max(k, 1))
    return range(0, n, step), step


def normal_scatter(normals: np.ndarray, knn_idx: np.ndarray) -> float:
    """σ_r: the median ‖n_i − n_j‖ over every point's neighbours (sign-aligned, itself
    excluded). Most neighbour pairs of a CAD cloud lie on one face, so the median is the
    scatter that noise gives the PCA normals of one face; a crease's two faces differ by
    far more (≥ 0.52 at the 30° of the sharp-edge rule) once the noise is averaged out.
    On a cloud of more than ``NOISE_SAMPLE`` points, over an even sample of that many
    rows (as the noise estimate: a median needs no more): every :func:`scatter_every`-th row."""
    every = scatter_every(knn_idx.shape[0])
    parts = neighbour_differences(normals, knn_idx[::every], normals[::every])
    return float(np.median(parts)) if parts.size else 0.0


def scatter_every(n: int) -> int:
    """The step of the rows :func:`normal_scatter` reads, on a cloud of ``n`` points."""
    return max(1, -(-n // NOISE_SAMPLE))


def neighbour_differences(normals: np.ndarray, rows: np.ndarray, own: np.ndarray) -> np.ndarray:
    """The ‖n_i − n_j‖ (sign-aligned) of the points ``i`` of ``rows`` (their kNN rows, the
    point itself first; ``own``: their normals) to their neighbours, flat: the values whose
    median is :func:`normal_scatter` (a tiled run gathers them from its tiles)."""
    starts, step = _chunks(rows.shape[0], rows.shape[1])
    parts = []
    for s in starts:
        o = own[s : s + step]
        parts.append(np.linalg.norm(_aligned(normals, rows[s : s + step, 1:], o) - o[:, None, :], axis=2).ravel())
    return np.concatenate(parts) if parts else np.zeros(0)


def kth_distances(points: np.ndarray, knn_idx: np.ndarray) -> np.ndarray:
    """Each point's distance to the last neighbour of its row: σ_s is their median."""
    starts, step = _chunks(points.shape[0], knn_idx.shape[1])
    parts = [np.linalg.norm(points[knn_idx[s : s + step, -1]] - points[s : s + step], axis=1) for s in starts]
    return np.concatenate(parts) if parts else np.zeros(0)


def normal_filtered(points: np.ndarray, knn_idx: np.ndarray, normal_iters: int = NORMAL_ITERS,
                    position_iters: int = POSITION_ITERS,
                    max_scatter: float | None = SEPARABLE_SCATTER) -> np.ndarray | None:
    """Feature-preserving denoising: bilateral normal filtering, then the points moved
    onto their neighbours' filtered tangent planes (the point form of Zheng et al. 2011,
    "Bilateral normal filtering for mesh denoising", and Sun et al. 2007).

    1. n_i: the PCA normal of the k-neighbourhood (``knn_idx``, the point itself first).
    2. ``normal_iters`` times, n_i ← normalize(Σ_j w_s(‖p_i − p_j‖) w_r(‖n_i − n_j‖) n_j)
       with Gaussian w_s of σ_s = the median distance to the k-th neighbour and w_r of
       σ_r = :func:`normal_scatter` of the PCA normals (the data's own normal noise): the
       neighbours on the other face of a crease count for ~nothing, so a face's normals
       are averaged and the crease stays sharp.
    3. ``position_iters`` times, p_i ← p_i + Σ_j w_r n_j n_jᵀ (p_j − p_i) / Σ_j w_r: each
       point moves to the tangent planes of the neighbours on its own face.

    Vectorised over chunks of points (no loop over points). Returns the moved points,
    in the same order (labels map back 1:1), or None when σ_r exceeds ``max_scatter``
    (:data:`SEPARABLE_SCATTER`; None = no bound): the normals are then too noisy for
    the range weight to keep a 30° crease's faces apart.
    """
    return gated_normal_filter(points, knn_idx, normal_iters, position_iters, max_scatter)[0]


def gated_normal_filter(points: np.ndarray, knn_idx: np.ndarray, normal_iters: int = NORMAL_ITERS,
                        position_iters: int = POSITION_ITERS,
                        max_scatter: float | None = SEPARABLE_SCATTER,
                        reach: float | None = None):
    """:func:`normal_filtered`, the gate's value σ_r (:func:`normal_scatter` of the PCA
    normals; None when there is nothing to filter), which the result's diagnostics report,
    and the filtered normals, shape (N, 3) (None where there are none: the points are
    None, or nothing was filtered). ``reach``: see :func:`filter_iterations`."""
    p = np.asarray(points, dtype=np.float64).copy()
    n, k = knn_idx.shape
    if k < 3 or n == 0:
        return p, None, None
    _, nrm = local_planes(p, knn_idx)
    sigma_s = float(np.median(kth_distances(p, knn_idx)))
    sigma_r = normal_scatter(nrm, knn_idx)
    if max_scatter is not None and sigma_r > max_scatter:
        return None, sigma_r, None
    p, nrm = filter_iterations(p, knn_idx, nrm, sigma_s, sigma_r, normal_iters, position_iters, reach)
    return p, sigma_r, nrm


def filter_iterations(p: np.ndarray, knn_idx: np.ndarray, nrm: np.ndarray, sigma_s: float, sigma_r: float,
                      normal_iters: int = NORMAL_ITERS, position_iters: int = POSITION_ITERS,
                      reach: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Steps 2 and 3 of :func:`normal_filtered` with its scales σ_s and σ_r given (a tiled
    run computes them over the whole cloud): the PCA normals ``nrm`` filtered, then the
    points ``p`` moved (``p`` itself is returned when a scale is 0: nothing to filter).

    ``reach`` (a length, ``filter_reach``): the position update reads only the neighbours
    within ``reach`` of the point's own filtered tangent plane. The sign-aligned normals of
    a thin wall's two faces (or of two sheets of a part a few spacings apart) agree, so the
    range weight alone lets the far sheet pull the point off its face; a neighbour on the
    point's own face lies within what noise can give it (the caller passes the clip's limit,
    ``denoise`` × σ̂). None: every neighbour (the sixth pass's filter).

    Point i's result reads the rows of the points up to ``normal_iters + position_iters``
    hops from it in the kNN graph (and the positions one hop further): a tile whose halo
    holds them, with the whole cloud's rows, gives its core points' values exactly.

    Returns the moved points and the filtered normals (which :mod:`featdet.levers.faces`
    reads), each shape (N, 3).
    """
    if not (sigma_s > 0 and sigma_r > 0):
        return p, nrm
    starts, step = _chunks(p.shape[0], knn_idx.shape[1])
    for _ in range(normal_iters):
        new = np.empty_like(nrm)
        for s in starts:  # chunks of rows: memory O(chunk x k), whatever the cloud's size
            rows = knn_idx[s : s + step]
            own = nrm[s : s + step]
            nj = _aligned(nrm, rows, own)
            d2 = ((p[rows] - p[s : s + step, None, :]) ** 2).sum(axis=2)  # the input positions
            w = np.exp(-0.5 * (d2 / sigma_s**2 + ((nj - own[:, None, :]) ** 2).sum(axis=2) / sigma_r**2))
            m = np.einsum("ck,ckj->cj", w, nj)
            new[s : s + step] = m / np.linalg.norm(m, axis=1, keepdims=True)
        nrm = new
    for _ in range(position_iters):
        new = np.empty_like(p)
        for s in starts:
            rows = knn_idx[s : s + step]
            own = nrm[s : s + step]
            nj = _aligned(nrm, rows, own)
            wr = np.exp(-0.5 * ((nj - own[:, None, :]) ** 2).sum(axis=2) / sigma_r**2)
            offset = p[rows] - p[s : s + step, None, :]
            h = np.einsum("ckj,ckj->ck", nj, offset)
            if reach is not None:  # the point itself (height 0) always stays
                wr = wr * (np.abs(np.einsum("cj,ckj->ck", own, offset)) <= reach)
            new[s : s + step] = p[s : s + step] + np.einsum("ck,ckj->cj", wr * h, nj) / wr.sum(axis=1, keepdims=True)
        p = new
    return p, nrm

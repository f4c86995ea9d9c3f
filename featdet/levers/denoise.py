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
    rows (as the noise estimate: a median needs no more)."""
    n, k = knn_idx.shape
    every = max(1, -(-n // NOISE_SAMPLE))
    sample = knn_idx[::every]
    starts, step = _chunks(sample.shape[0], k)
    parts = []
    for s in starts:
        rows = sample[s : s + step, 1:]
        own = normals[::every][s : s + step]
        parts.append(np.linalg.norm(_aligned(normals, rows, own) - own[:, None, :], axis=2).ravel())
    return float(np.median(np.concatenate(parts))) if parts else 0.0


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
    p = np.asarray(points, dtype=np.float64).copy()
    n, k = knn_idx.shape
    if k < 3 or n == 0:
        return p
    _, nrm = local_planes(p, knn_idx)
    starts, step = _chunks(n, k)
    kth = np.concatenate([np.linalg.norm(p[knn_idx[s : s + step, -1]] - p[s : s + step], axis=1) for s in starts])
    sigma_s = float(np.median(kth))
    sigma_r = normal_scatter(nrm, knn_idx)
    if max_scatter is not None and sigma_r > max_scatter:
        return None
    if not (sigma_s > 0 and sigma_r > 0):
        return p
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
            h = np.einsum("ckj,ckj->ck", nj, p[rows] - p[s : s + step, None, :])
            new[s : s + step] = p[s : s + step] + np.einsum("ck,ckj->cj", wr * h, nj) / wr.sum(axis=1, keepdims=True)
        p = new
    return p

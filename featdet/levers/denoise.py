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

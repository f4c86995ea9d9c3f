"""Boundary points from the eigenvalues of a voting tensor (Eq. 6–8).

For each p_i, over N(p_i) = {p_j : ||p_j − p_i|| < r_b} with r_b = 2r:

    T_i = Σ w_ij (p_j − p̄_i)(p_j − p̄_i)ᵀ / Σ w_ij,   w_ij = exp(−||p_i − p_j||² / r_b²),

p̄_i the plain mean of N(p_i). With eigenvalues t₁ ≥ t₂ ≥ t₃ ≥ 0,

    B_i = (t₁ − t₂)/(t₁ + t₂ + t₃) · (t₂ − 2 t₃)/t₂        (B_i = 0 when t₂ = 0, up to round-off),

and p_i is a boundary point when B_i > ε_b. B_i < 1 always (it may be negative
when t₃ > t₂/2, i.e. on a corner-like volume spread), so ε_b = 1 disables it.

The neighbourhoods are queried and reduced chunk by chunk and never kept: the
r_b ball is 4× the Ω⁰ ball in area, and storing it would dominate memory.

With the Numba backend (:mod:`featdet._backend`) one compiled pass over a grid of
cell r_b accumulates each tensor (relative to p_i, weighted sums in float64),
takes its eigenvalues (3x3 Jacobi) and scores it: O(N) memory, no neighbour lists.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from . import _backend
from .neighbors import CHUNK_ENTRIES, build_tree, radius_neighbors, row_ids
from .saliency import segment_sum


def _kernels():
    """The compiled kernels behind this module (imports Numba: numba backend only)."""
    from .kernels import boundary

    return boundary


if TYPE_CHECKING:
    from scipy.spatial import cKDTree


def voting_tensors(points, radius_b, tree: cKDTree | None = None, chunk: int | None = None):
    """The tensors T_i of Eq. 6.

    Parameters
    ----------
    points : ndarray, shape (N, 3)
    radius_b : float
        r_b, the ball radius and the Gaussian scale.
    tree : cKDTree, optional
    chunk : int, optional
        Query points per chunk (default: sized from the expected ball population).

    Returns
    -------
    ndarray, shape (N, 3, 3)
    """
    if _backend.use_numba():
        res = _kernels().boundary(points, radius_b, want_tensors=True)
        if res is not None:  # None: the grid does not fit the cloud (far outliers)
            return res[1]
    tree = tree if tree is not None else build_tree(points)
    n = points.shape[0]
    if chunk is None:
        probe = np.asarray(
            tree.query_ball_point(points[:: max(1, n // 256)], radius_b, return_length=True)
        )
        chunk = max(256, CHUNK_ENTRIES // (4 * max(1, int(probe.mean()) + 1)))
    out = np.empty((n, 3, 3))
    for start in range(0, n, chunk):
        stop = min(n, start + chunk)
        ip, nb = radius_neighbors(points, radius_b, tree, queries=points[start:stop])
        own = row_ids(ip)
        d = points[nb] - points[start:stop][own]  # relative to p_i: precise far from 0
        cnt = np.diff(ip).astype(np.float64)
        w = np.exp(-np.einsum("ij,ij->i", d, d) / radius_b**2)
        wsum = segment_sum(w, ip)
        mean = segment_sum(d, ip) / cnt[:, None]  # p̄_i − p_i
        c = d - mean[own]
        out[start:stop] = segment_sum(w[:, None, None] * np.einsum("ei,ej->eij", c, c), ip) / wsum[
            :, None, None
        ]
    return out


def boundary_scores(tensors: np.ndarray) -> np.ndarray:
    """B_i of Eq. 8 from tensors (N, 3, 3); shape (N,)."""
    if _backend.use_numba():
        return _kernels().boundary_scores3(np.ascontiguousarray(tensors, dtype=np.float64))
    t = np.linalg.eigvalsh(tensors)[:, ::-1]  # descending
    t = np.maximum(t, 0.0)  # round-off can make a PSD eigenvalue slightly negative
    t1, t2, t3 = t[:, 0], t[:, 1], t[:, 2]
    total = t1 + t2 + t3
    with np.errstate(invalid="ignore", divide="ignore"):
        score = (t1 - t2) / total * (t2 - 2.0 * t3) / t2
    # t2 = 0 up to round-off (a linear neighbourhood): B is defined as 0.
    defined = (t2 > 1e-12 * t1) & (total > 0)
    return np.where(defined, score, 0.0)


def detect_boundary(points, radius_b, threshold, tree=None):
    """Boundary scores B (N,) and the boundary mask B > threshold (N,) bool."""
    if _backend.use_numba():
        res = _kernels().boundary(points, radius_b)
        if res is not None:  # None: the grid does not fit the cloud (far outliers)
            return res[0], res[0] > threshold
    score = boundary_scores(voting_tensors(points, radius_b, tree))
    return score, score > threshold

"""The weight's statistic: mean instead of standard deviation (issue 3, ``weight_statistic``).

The paper's ρ_i and π_i (Eq. 4–5) are *standard deviations* over Ω⁰(p_i) of the
normal angles θ_ij and of the plane distances d_ij
(:func:`featdet.saliency.weight_terms`). On a thin edge this peaks *beside* the
edge: a point on the crease has a PCA normal that bisects the two faces, so every
θ_ij ≈ half the dihedral turn and their spread is small, while a point one or two
spacings away sees θ ≈ 0 on its own face and ≈ the full turn on the other — the
largest spread. ``weight_statistic='mean'`` uses the *means* instead, which are
largest on the crease and fall off monotonically away from it.

Same CSR layout and chunking as :mod:`featdet.saliency`; vectorised.
"""

from __future__ import annotations

import numpy as np

from .neighbors import row_chunks, row_ids, sub_csr
from .saliency import segment_sum, weight_terms


def weight_terms_mean(points, normals, indptr, indices):
    """ρ_i = mean θ_ij and π_i = mean d_ij over Ω⁰(p_i) (j = i included).

    θ_ij = arccos(clip(n_i·n_j, −1, 1)); d_ij the unsigned distance of p_j to the
    least-squares plane of Ω⁰(p_i).

    Returns
    -------
    rho, pi : ndarray, shape (N,)
    """
    n = indptr.size - 1
    rho = np.zeros(n)
    pi = np.zeros(n)
    for start, stop in row_chunks(indptr):
        ip, sl = sub_csr(indptr, start, stop)
        own_local = row_ids(ip)
        own = own_local + start
        nb = indices[sl]
        cnt = np.maximum(np.diff(ip).astype(np.float64), 1.0)
        cos = np.clip(np.einsum("ij,ij->i", normals[nb], normals[own]), -1.0, 1.0)
        rho[start:stop] = segment_sum(np.arccos(cos), ip) / cnt
        d = points[nb] - points[own]
        mean = segment_sum(d, ip) / cnt[:, None]
        c = d - mean[own_local]
        cov = segment_sum(np.einsum("ei,ej->eij", c, c), ip) / cnt[:, None, None]
        _, vecs = np.linalg.eigh(cov)
        dist = np.abs(np.einsum("ij,ij->i", c, vecs[:, :, 0][own_local]))
        pi[start:stop] = segment_sum(dist, ip) / cnt
    return rho, pi


def weight_statistics(points, normals, indptr, indices, statistic: str = "std"):
    """ρ and π with the chosen statistic: ``'std'`` (the paper) or ``'mean'``."""
    if statistic == "std":
        return weight_terms(points, normals, indptr, indices)
    if statistic == "mean":
        return weight_terms_mean(points, normals, indptr, indices)
    raise ValueError(f"unknown weight statistic {statistic!r}")

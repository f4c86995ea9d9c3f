"""The weighted centroid projection metric δ_i = k_i · D_i (Eq. 1–5).

All kernels work on CSR neighbourhoods (see :mod:`featdet.neighbors`) with an
optional boolean ``mask`` over the entries: the current neighbourhood Ωᶻ(p_i) is
the masked part of Ω⁰(p_i), since every split keeps a subset. Rows are processed
in chunks so that per-entry temporaries stay bounded.

With the Numba backend (:mod:`featdet._backend`) each row is reduced in a compiled
loop (same formulas, 3x3 Jacobi for the plane normal); no per-entry arrays at all.
"""

from __future__ import annotations

import numpy as np

from . import _backend
from .neighbors import row_chunks, row_ids, sub_csr


def _kernels():
    """The compiled kernels behind this module (imports Numba: numba backend only)."""
    from .kernels import saliency

    return saliency


def segment_sum(values: np.ndarray, indptr: np.ndarray) -> np.ndarray:
    """Sum of ``values`` (E, ...) over each CSR row; empty rows give 0."""
    n = indptr.size - 1
    out = np.zeros((n,) + values.shape[1:], dtype=np.float64)
    nonempty = indptr[1:] > indptr[:-1]
    if values.shape[0]:
        out[nonempty] = np.add.reduceat(values, indptr[:-1][nonempty], axis=0)
    return out


def centroid_offsets(points, indptr, indices, mask=None):
    """c_i − p_i for the (masked) neighbourhood of each row.

    Parameters
    ----------
    points : ndarray, shape (N, 3)
    indptr, indices : CSR neighbourhoods, one row per point
    mask : ndarray of bool, shape (E,), optional
        Entries of the current neighbourhood.

    Returns
    -------
    offsets : ndarray, shape (N, 3)
    counts : ndarray of int64, shape (N,)
        |Ωᶻ(p_i)|.
    """
    if _backend.use_numba():
        pts, ip, ind, m, use = _csr_args(points, indptr, indices, mask)
        off = np.empty((ip.size - 1, 3))
        counts = np.empty(ip.size - 1, dtype=np.int64)
        _kernels().centroid_offsets_csr(pts, ip, ind, m, use, off, counts)
        return off, counts
    n = indptr.size - 1
    off = np.zeros((n, 3))
    counts = np.zeros(n, dtype=np.int64)
    for start, stop in row_chunks(indptr):
        ip, sl = sub_csr(indptr, start, stop)
        own = row_ids(ip) + start
        d = points[indices[sl]] - points[own]
        if mask is None:
            cnt = np.diff(ip).astype(np.float64)
        else:
            m = mask[sl]
            d = d * m[:, None]
            cnt = segment_sum(m.astype(np.float64), ip)
        sums = segment_sum(d, ip)
        off[start:stop] = sums / np.maximum(cnt, 1.0)[:, None]
        counts[start:stop] = cnt.astype(np.int64)
    return off, counts


def centroid_projection(points, normals, indptr, indices, mask=None):
    """D_i = |(c_i − p_i)·n_i| over the current neighbourhood (Eq. 2), shape (N,)."""
    if _backend.use_numba():
        pts, ip, ind, m, use = _csr_args(points, indptr, indices, mask)
        out = np.empty(ip.size - 1)
        nrm = np.ascontiguousarray(normals, dtype=np.float64)
        _kernels().centroid_projection_csr(pts, nrm, ip, ind, m, use, out)
        return out
    off, _ = centroid_offsets(points, indptr, indices, mask)
    return np.abs(np.einsum("ij,ij->i", off, normals))


def weight_terms(points, normals, indptr, indices, statistic: str = "std"):
    """ρ_i and π_i of Eq. 4–5 over Ω⁰.

    With ``statistic="std"`` (the paper) ρ_i is the population standard deviation of
    θ_ij = arccos(n_i·n_j) (radians) and π_i that of d_ij, the unsigned distance of
    p_j to the least-squares plane of Ω⁰(p_i) (through its centroid, normal = the
    smallest-eigenvalue eigenvector). Both include j = i.

    ``statistic="mean"`` (parameter ``weight_statistic``) takes their means instead.
    On a thin edge the standard deviation peaks *beside* the edge: a point on the
    crease has a PCA normal that bisects the two faces, so every θ_ij is about half
    the dihedral turn and their spread is small, while a point one or two spacings
    away sees θ ≈ 0 on its own face and the full turn on the other, the largest
    spread. The means are largest on the crease and fall off away from it.

    Returns
    -------
    rho, pi : ndarray, shape (N,)
    """
    if statistic not in ("std", "mean"):
        raise ValueError(f"unknown weight statistic {statistic!r}; expected 'std' or 'mean'")
    if statistic == "std" and _backend.use_numba():
        pts, ip, ind, _, _ = _csr_args(points, indptr, indices, None)
        nrm = np.ascontiguousarray(normals, dtype=np.float64)
        n = ip.size - 1
        rho, pi = np.empty(n), np.empty(n)
        kmax = int(np.diff(ip).max()) if n else 0
        _kernels().weight_terms_csr(pts, nrm, ip, ind, kmax, rho, pi)
        return rho, pi
    n = indptr.size - 1
    rho = np.zeros(n)
    pi = np.zeros(n)
    for start, stop in row_chunks(indptr):
        ip, sl = sub_csr(indptr, start, stop)
        own_local = row_ids(ip)
        own = own_local + start
        nb = indices[sl]
        cnt = np.maximum(np.diff(ip).astype(np.float64), 1.0)  # j = i is always there

        def reduce(values):
            if statistic == "mean":
                return segment_sum(values, ip) / cnt
            return _segment_std(values, ip, own_local, cnt)

        cos = np.clip(np.einsum("ij,ij->i", normals[nb], normals[own]), -1.0, 1.0)
        rho[start:stop] = reduce(np.arccos(cos))

        d = points[nb] - points[own]  # relative coordinates: no cancellation far from 0
        mean = segment_sum(d, ip) / cnt[:, None]
        c = d - mean[own_local]
        cov = segment_sum(np.einsum("ei,ej->eij", c, c), ip) / cnt[:, None, None]
        _, vecs = np.linalg.eigh(cov)
        plane_n = vecs[:, :, 0]
        dist = np.abs(np.einsum("ij,ij->i", c, plane_n[own_local]))
        pi[start:stop] = reduce(dist)
    return rho, pi


_NO_MASK = np.ones(1, dtype=bool)


def _csr_args(points, indptr, indices, mask):
    """Arguments in the kernels' types (no copy when they already are)."""
    pts = np.ascontiguousarray(points, dtype=np.float64)
    ip = np.ascontiguousarray(indptr, dtype=np.int64)
    ind = np.ascontiguousarray(indices, dtype=np.int32)
    if mask is None:
        return pts, ip, ind, _NO_MASK, False
    return pts, ip, ind, np.ascontiguousarray(mask, dtype=bool), True


def _segment_std(values, ip, own_local, cnt):
    mean = segment_sum(values, ip) / cnt
    var = segment_sum((values - mean[own_local]) ** 2, ip) / cnt
    return np.sqrt(var)


def bilateral_weight(rho, pi, mu_n, mu_p, mode="bilateral"):
    """k_i = exp(ρ_i/μ_n)·exp(π_i/μ_p) (Eq. 3–5), or one factor, or 1.

    Parameters
    ----------
    rho, pi : ndarray, shape (N,)
    mu_n : float
        Scale of the normal term, radians.
    mu_p : float
        Scale of the plane-distance term, a length.
    mode : {'bilateral', 'normal', 'position', 'none'}

    Returns
    -------
    ndarray, shape (N,)
    """
    if mode not in ("bilateral", "normal", "position", "none"):
        raise ValueError(f"unknown weight mode {mode!r}")
    log_k = np.zeros_like(rho, dtype=np.float64)
    if mode in ("bilateral", "normal"):
        log_k += rho / mu_n
    if mode in ("bilateral", "position"):
        log_k += pi / mu_p
    # exp overflows past ~709: such a point is maximally salient anyway.
    return np.exp(np.minimum(log_k, 700.0))


#: Entries of one query chunk of :func:`centroid_projection_wide` (~24 bytes each).
WIDE_CHUNK_ENTRIES = 8_000_000
#: Up to this many expected entries (4 bytes each) the wide balls are built at once
#: and reduced by :func:`centroid_projection` (fused kernel with Numba).
WIDE_SINGLE_ENTRIES = 48_000_000


def centroid_projection_wide(points, normals, radius, tree=None, entries_per_row=None):
    """D_i = |(c_i − p_i)·n_i| over the plain radius ball of ``radius``, shape (N,).

    The wider scale of ``scale_noise``: the same quantity as
    :func:`centroid_projection` on Ω⁰, for a ball that may hold many more points, so
    the balls are built at once only when they are expected to hold at most
    ``WIDE_SINGLE_ENTRIES`` entries, else queried chunk by chunk and never kept (peak
    memory ~``WIDE_CHUNK_ENTRIES`` entries whatever the cloud size). With Numba one
    fused grid scan sums each ball without storing it (O(N) memory; Fandisk 200K at 0.3 %
    noise, r₂ ≈ 8.7 spacings: 0.09 s instead of 5.4 s); the NumPy code below is the reference.

    Parameters
    ----------
    points, normals : ndarray, shape (N, 3)
    radius : float
    tree : cKDTree, optional
        Over ``points`` (NumPy backend).
    entries_per_row : float, optional
        Expected ball size, to size the chunks (measured on the first chunk if omitted).
    """
    from .neighbors import radius_neighbors

    points = np.ascontiguousarray(points, dtype=np.float64)
    n = points.shape[0]
    if _backend.use_numba():  # compiled kernel; None: the grid cannot hold the cloud
        off = _kernels().ball_offsets(points, radius)
        if off is not None:
            return np.abs(np.einsum("ij,ij->i", off, normals))
    per_row = max(float(entries_per_row or 64.0), 1.0)
    if per_row * n <= WIDE_SINGLE_ENTRIES:
        ip, ind = radius_neighbors(points, radius, tree, sort=False)
        return centroid_projection(points, normals, ip, ind)
    out = np.empty(n)
    step = max(1, int(WIDE_CHUNK_ENTRIES // per_row))
    start = 0
    while start < n:
        stop = min(n, start + step)
        q = points[start:stop]
        ip, ind = radius_neighbors(points, radius, tree, queries=q, sort=False)
        cnt = np.diff(ip).astype(np.float64)
        # Relative to the query point: precise far from the origin.
        rel = points[ind] - np.repeat(q, np.diff(ip), axis=0)
        off = segment_sum(rel, ip) / np.maximum(cnt, 1.0)[:, None]
        out[start:stop] = np.abs(np.einsum("ij,ij->i", off, normals[start:stop]))
        start = stop
    return out


def multiscale_saliency(delta, delta_wide, radius, radius_wide):
    """``r · min(δ_r / r, δ_r2 / r2)``: salient at both scales (``scale_noise``).

    δ/r is dimensionless — on a sharp crease it depends on the dihedral angle only, so
    an edge point keeps its value at both scales — whereas the noise part of δ shrinks
    as the wider ball averages more points, and a point 1–2 balls beside an edge is
    salient at the wide scale only. The minimum keeps what persists across scales;
    the result is in δ_r's unit (a length), so thresholds on δ_r still apply.
    """
    if not radius_wide > radius:
        return np.asarray(delta, dtype=np.float64)
    return np.minimum(delta, delta_wide * (radius / radius_wide))

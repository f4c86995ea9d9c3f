"""Band thinning on noisy clouds: keep the feature points near the ridge of saliency.

The ``ridge_band`` lever. On a noisy cloud the saliency δ of a crease is a ridge a ball
wide: it peaks on the crease line and falls off over the radius r on both sides, and
the noise (σ̂ ≈ 0.3–0.4 spacings) spreads the points above the cut over 2–2.5 spacings
on each side, while the labelled band is the points within 0.8 spacings of the line.
The ridge itself is found much more precisely than any one point's δ: it is the
saliency-weighted mean line of the points around it.

For a feature point p with normal n, over its ball of :data:`RIDGE_REACH` spacings:

- each neighbour's offset x_j = p_j − p is projected onto p's tangent plane;
- its weight is w_j = max(δ_j − floor, 0), ``floor`` = :data:`RIDGE_FLOOR` × the cut
  (the faces' points, below half the cut, carry no weight);
- the ridge line passes through the weighted mean m = Σ w x / Σ w along the principal
  axis e of the weighted covariance of the x_j about m (the crease's direction);
- p's distance to the ridge is |m · a|, a = n × e the direction across it.

A feature point farther than ``ridge_band`` spacings from its ridge is dropped. The
default 0.8 is the labelled band's half-width (cadset: within 0.8 mean spacings of a
sharp line). The positions are the input points, not the denoised ones: the clipped
projection pulls points beside a crease towards the bisecting plane, whereas the raw
positions, noisy as they are, are unbiased across the line.

:func:`ridge_distance` is vectorised over chunks of rows (CSR balls, segment sums, a
batched 3×3 ``eigh``); :func:`ridge_distance_reference` is the plain per-point loop the
tests hold it to.
"""

from __future__ import annotations

import numpy as np

from ..neighbors import radius_neighbors, row_chunks, row_ids, sub_csr
from ..saliency import segment_sum

#: Radius of the ball the ridge is fitted in, in spacings: it must reach past the ridge
#: for a point up to a noisy ball radius (r ≈ 2.2 spacings at σ̂ ≈ 0.35) beside it, so
#: that the weighted mean is not cut short on the far side.
RIDGE_REACH = 3.0
#: Share of the saliency cut below which a neighbour carries no weight (the faces).
RIDGE_FLOOR = 0.5
#: Feature rows whose balls are queried at once (bounds the CSR arrays: ~30 entries a row).
RIDGE_QUERY_ROWS = 200_000


def ridge_distance(points: np.ndarray, normals: np.ndarray, saliency: np.ndarray, rows: np.ndarray,
                   radius: float, floor: float, tree=None) -> np.ndarray:
    """Distance of each point of ``rows`` to the ridge of ``saliency`` (a length), shape (M,).

    Parameters
    ----------
    points, normals : ndarray, shape (N, 3)
    saliency : ndarray, shape (N,)
    rows : ndarray of int, shape (M,)
        The points whose distance is wanted (the features).
    radius : float
        Ball radius (a length; :data:`RIDGE_REACH` spacings).
    floor : float
        Saliency below which a neighbour has no weight (a length).
    tree : cKDTree or TiledTree, optional
        Over ``points`` (NumPy backend); a tiled run's
        :class:`~featdet.tiling.geometry.TiledTree` on either backend (the balls one tile at a time).

    Returns
    -------
    ndarray, shape (M,)
        0 where the ball holds no weight or no direction (nothing to thin against).
    """
    points = np.ascontiguousarray(points, dtype=np.float64)
    rows = np.asarray(rows, dtype=np.int64)
    out = np.zeros(rows.size)
    for s in range(0, rows.size, RIDGE_QUERY_ROWS):
        q = rows[s : s + RIDGE_QUERY_ROWS]
        ip, ind = radius_neighbors(points, radius, tree, queries=points[q], sort=False)
        out[s : s + q.size] = _ridge_rows(points, normals, saliency, q, ip, ind, floor)
    return out


def _ridge_rows(points, normals, saliency, q, indptr, indices, floor):
    out = np.zeros(q.size)
    for start, stop in row_chunks(indptr):
        ip, sl = sub_csr(indptr, start, stop)
        own = row_ids(ip)
        qi = q[start:stop]
        nrm = normals[qi]
        x = points[indices[sl]] - points[qi][own]
        x -= np.einsum("ei,ei->e", x, nrm[own])[:, None] * nrm[own]
        w = np.maximum(saliency[indices[sl]] - floor, 0.0)
        wsum = segment_sum(w, ip)
        safe = np.where(wsum > 0, wsum, 1.0)
        m = segment_sum(w[:, None] * x, ip) / safe[:, None]
        d = x - m[own]
        cov = segment_sum(w[:, None, None] * np.einsum("ei,ej->eij", d, d), ip) / safe[:, None, None]
        e = np.linalg.eigh(cov)[1][:, :, 2]
        across = np.cross(nrm, e)
        length = np.linalg.norm(across, axis=1)
        ok = (wsum > 0) & (length > 1e-12)
        across = across / np.where(ok, length, 1.0)[:, None]
        out[start:stop] = np.where(ok, np.abs(np.einsum("ci,ci->c", m, across)), 0.0)
    return out


def ridge_distance_reference(points, normals, saliency, rows, radius, floor):
    """:func:`ridge_distance`, one point at a time with plain loops (the test reference)."""
    out = np.zeros(len(rows))
    for k, i in enumerate(rows):
        p, n = points[i], normals[i]
        xs, ws = [], []
        for j in range(points.shape[0]):
            x = points[j] - p
            if float(x @ x) < radius * radius:
                xs.append(x - (x @ n) * n)
                ws.append(max(float(saliency[j]) - floor, 0.0))
        xs, ws = np.array(xs), np.array(ws)
        if ws.sum() <= 0:
            continue
        m = (ws[:, None] * xs).sum(axis=0) / ws.sum()
        d = xs - m
        cov = (ws[:, None, None] * d[:, :, None] * d[:, None, :]).sum(axis=0) / ws.sum()
        e = np.linalg.eigh(cov)[1][:, 2]
        a = np.cross(n, e)
        if np.linalg.norm(a) <= 1e-12:
            continue
        out[k] = abs(float(m @ (a / np.linalg.norm(a))))
    return out


def thin_to_ridge(points: np.ndarray, normals: np.ndarray, feature: np.ndarray, saliency: np.ndarray,
                  band: float, radius: float, floor: float, tree=None) -> np.ndarray:
    """``feature`` without the points farther than ``band`` (a length) from their ridge."""
    rows = np.flatnonzero(feature)
    if rows.size == 0:
        return feature
    keep = ridge_distance(points, normals, saliency, rows, radius, floor, tree) <= band
    out = np.zeros_like(feature)
    out[rows[keep]] = True
    return out

"""Segmentation by region growing over the non-feature points (paper Section 5).

Feature points separate regions: regions are the connected components of the
k-nearest-neighbour graph restricted to non-feature points (optionally also cutting
edges whose normals differ by more than ``max_angle_deg``). Regions smaller than
``min_size`` are dissolved; then every unassigned point (feature points and the
dissolved ones) joins the region of its nearest assigned point.
"""

from __future__ import annotations

import numpy as np

from ..neighbors import build_tree, knn


def segment(
    points: np.ndarray,
    feature: np.ndarray,
    *,
    normals: np.ndarray | None = None,
    k: int = 8,
    min_size: int = 50,
    max_angle_deg: float | None = None,
) -> np.ndarray:
    """Region labels for every point.

    Parameters
    ----------
    points : ndarray, shape (N, 3)
    feature : ndarray of bool, shape (N,)
        Points that separate regions (e.g. ``detection.labels != 0``).
    normals : ndarray, shape (N, 3), optional
        Needed with ``max_angle_deg``.
    k : int
        Neighbours linked when growing regions.
    min_size : int
        Regions with fewer points are dissolved into their neighbours.
    max_angle_deg : float, optional
        Do not grow across neighbours whose normals differ by more than this.

    Returns
    -------
    ndarray of int64, shape (N,)
        Region ids 0..R-1, ordered by decreasing region size; -1 only when the cloud
        has no non-feature point at all.
    """
    points = np.asarray(points, dtype=np.float64)
    feature = np.asarray(feature, dtype=bool)
    n = points.shape[0]
    if feature.shape != (n,):
        raise ValueError(f"feature must have shape ({n},), got {feature.shape}")
    if max_angle_deg is not None and normals is None:
        raise ValueError("max_angle_deg needs normals")
    labels = np.full(n, -1, dtype=np.int64)
    free = np.flatnonzero(~feature)
    if free.size == 0:
        return labels

    nb = knn(points[free], min(k + 1, free.size))
    rows = np.repeat(np.arange(free.size), nb.shape[1])
    cols = nb.ravel()
    keep = rows != cols
    if max_angle_deg is not None:
        nf = normals[free]
        cos = np.abs(np.einsum("ij,ij->i", nf[rows], nf[cols]))
        keep &= cos >= np.cos(np.radians(max_angle_deg))
    from scipy.sparse import coo_matrix  # SciPy on first use: start-up time of every featdet command
    from scipy.sparse.csgraph import connected_components

    graph = coo_matrix((np.ones(keep.sum()), (rows[keep], cols[keep])), shape=(free.size,) * 2)
    _, comp = connected_components(graph, directed=False)

    sizes = np.bincount(comp)
    big = sizes >= min(min_size, sizes.max())
    # Renumber kept regions by decreasing size (ties by first appearance).
    order = np.lexsort((np.arange(sizes.size), -sizes))
    rank = np.full(sizes.size, -1)
    kept = order[big[order]]
    rank[kept] = np.arange(kept.size)
    labels[free] = rank[comp]

    # Every unassigned point joins its nearest assigned point's region.
    assigned = np.flatnonzero(labels >= 0)
    orphans = np.flatnonzero(labels < 0)
    if orphans.size:
        _, nearest = build_tree(points[assigned]).query(points[orphans], k=1, workers=-1)
        labels[orphans] = labels[assigned[nearest]]
    return labels

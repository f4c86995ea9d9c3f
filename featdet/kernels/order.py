"""The spatial order of the points (behind featdet.neighbors.spatial_order)."""

from __future__ import annotations

import math

import numpy as np

from .grid import KNN_OCCUPANCY, _bounds, _grid_for_knn, forget_kept_grids, keep_ordered_grid, morton_keys
from .sort import stable_argsort


def spatial_order(points, keep_grid=False):
    """Permutation putting points in grid order: cells of the kNN grid (about
    KNN_OCCUPANCY points each) in row-major order, int64 (N,).

    Every later grid (kNN, radius, boundary) then reads and writes the arrays in
    nearly sequential order, and CSR neighbours are close in memory. ``keep_grid``: keep
    the grid for the kNN queries on the ordered points (grid.keep_ordered_grid).
    """
    points = np.ascontiguousarray(points, dtype=np.float64)
    if points.shape[0] == 0:
        return np.zeros(0, dtype=np.int64)
    forget_kept_grids()
    # fresh: the order is the grid's, so its cell side must be the points' own, never one
    # remembered from another cloud of the same size (the labels would depend on what ran before).
    grid = _grid_for_knn(points, KNN_OCCUPANCY, fresh=True)
    if grid is None:
        return morton_order(points)
    if keep_grid:
        keep_ordered_grid(grid, KNN_OCCUPANCY)
    return grid.order


def morton_order(points):
    """Permutation putting points in Z order (Morton), int64 (N,)."""
    points = np.ascontiguousarray(points, dtype=np.float64)
    if points.shape[0] == 0:
        return np.zeros(0, dtype=np.int64)
    bounds = _bounds(points)
    lo = bounds[0]
    ext = float((bounds[1] - lo).max())
    scale = ((1 << 21) - 1) / ext if ext > 0 else 0.0
    if not math.isfinite(scale):  # subnormal extent
        scale = 0.0
    return stable_argsort(morton_keys(points, lo, scale))

"""A detection is independent of what ran before it in the process (the service promises the
same labels for the same input): no module-level state may change a result."""

import numpy as np

import featdet
from featdet.kernels import grid as kgrid
from featdet.kernels.order import spatial_order

from test_slabs import _wall


def test_spatial_order_ignores_a_remembered_cell_side():
    # The order is the kNN grid's, so its cell side must be the points' own: a side remembered
    # for another cloud of the same size and nearly the same bounds (a tiled run's moved cloud)
    # changed the order, and with it the labels.
    rng = np.random.default_rng(3)
    pts = np.c_[rng.random((8000, 2)), 0.01 * rng.random(8000)]
    kgrid._CELL_CACHE.clear()
    fresh = spatial_order(pts)
    side = kgrid._CELL_CACHE[(8000, kgrid.KNN_OCCUPANCY)][1]
    kgrid._CELL_CACHE[(8000, kgrid.KNN_OCCUPANCY)] = (kgrid._bounds(pts), 1.3 * side)
    np.testing.assert_array_equal(spatial_order(pts), fresh)
    kgrid._CELL_CACHE.clear()


def test_detection_after_a_tiled_run_of_the_same_cloud():
    # The reported case: a slab-moved cloud, detected, then tiled in-process, then again.
    noisy, *_ = _wall(2.0, 0.5, n=4000)
    kgrid._CELL_CACHE.clear()
    first = featdet.detect(noisy)
    assert first.diagnostics["denoising"] == "slabs"
    featdet.detect(noisy, {"tile_points": 2000}, map_tiles=map)
    np.testing.assert_array_equal(featdet.detect(noisy).labels, first.labels)

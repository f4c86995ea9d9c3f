"""The neighbour distances of the statistics pass, gathered in chunks, equal the plain expression."""

from __future__ import annotations

import numpy as np
import pytest

from featdet.levers import adaptive
from featdet.mesh import fandisk
from featdet.neighbors import knn, spatial_order


@pytest.mark.parametrize("noise", [0.0, 0.01])
def test_chunked_neighbour_distances_are_bit_identical(noise, monkeypatch):
    p = fandisk(30_000, seed=1, noise=noise).points
    p = p[spatial_order(p)]
    nb = knn(p, 17)
    plain = np.linalg.norm(p[nb[:, 16]] - p, axis=1)
    monkeypatch.setattr(adaptive, "DISTANCE_CHUNK", 777)  # many chunks, a ragged last one
    np.testing.assert_array_equal(adaptive.neighbour_distances(p, nb, 16), plain)

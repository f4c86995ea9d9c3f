"""The global statistics computed without (N,) temporaries equal the plain expressions."""

from __future__ import annotations

import numpy as np
import pytest

from featdet import adaptive
from featdet.mesh import fandisk
from featdet.neighbors import knn, spatial_order


def _plain_two_scale(points, nbr, ka, kb):
    ra2 = adaptive._rows_plane_residuals(points, nbr, ka) ** 2
    rb2 = adaptive._rows_plane_residuals(points, nbr, kb) ** 2
    g, ka, kb = adaptive.NOISE_GROWTH, float(ka), float(kb)
    b2 = (rb2 - g * ra2) / (kb * kb - g * ka * ka)
    return float(np.sqrt(np.median(np.clip(ra2 - ka * ka * b2, 0.0, ra2))))


@pytest.mark.parametrize("noise", [0.0, 0.003, 0.01])
def test_in_place_and_chunked_statistics_are_bit_identical(noise, monkeypatch):
    p = fandisk(30_000, seed=1, noise=noise).points
    p = p[spatial_order(p)]
    nb = knn(p, 33)
    for ka, kb in ((8, 16), (16, 32)):
        assert adaptive._two_scale_noise(p, nb, ka, kb) == _plain_two_scale(p, nb, ka, kb)
    plain = np.linalg.norm(p[nb[:, 16]] - p, axis=1)
    monkeypatch.setattr(adaptive, "DISTANCE_CHUNK", 777)  # many chunks, a ragged last one
    np.testing.assert_array_equal(adaptive.neighbour_distances(p, nb, 16), plain)
    assert adaptive.density_spacing(p, nb) == float(np.median(plain) * np.sqrt(np.pi / 16))

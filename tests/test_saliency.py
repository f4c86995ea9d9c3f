import math

import numpy as np
import pytest

from featdet.neighbors import radius_neighbors
from featdet.saliency import (
    bilateral_weight,
    centroid_offsets,
    centroid_projection,
    weight_terms,
)


def csr(rows):
    indptr = np.concatenate([[0], np.cumsum([len(r) for r in rows])])
    return indptr, np.concatenate(rows).astype(np.int32)


def test_centroid_projection_by_hand():
    # p0 at the origin, n0 = z; neighbours at heights 0, 1, 2 -> centroid height 1.
    pts = np.array([[0, 0, 0], [1, 0, 1], [-1, 0, 2.0]])
    nrm = np.tile([0, 0, 1.0], (3, 1))
    ip, ind = csr([[0, 1, 2], [1], [2]])
    assert centroid_projection(pts, nrm, ip, ind)[0] == pytest.approx(1.0)
    # Masking out the point at height 2: centroid height 0.5.
    mask = np.array([True, True, False, True, True])
    assert centroid_projection(pts, nrm, ip, ind, mask)[0] == pytest.approx(0.5)
    off, cnt = centroid_offsets(pts, ip, ind, mask)
    assert cnt.tolist() == [2, 1, 1] and np.allclose(off[0], [0.5, 0, 0.5])


def test_weight_terms_by_hand():
    # Three points on a line in z = 0 with normals at angles 0, 0.2, 0.4 rad about x.
    pts = np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0.0]])
    angles = np.array([0.0, 0.2, 0.4])
    nrm = np.c_[np.zeros(3), np.sin(angles), np.cos(angles)]
    ip, ind = csr([[0, 1, 2], [1, 0, 2], [2, 0, 1]])
    rho, pi = weight_terms(pts, nrm, ip, ind)
    # theta_0j = 0, 0.2, 0.4 -> population std = sqrt(((0.2)^2 * 2) / 3)
    assert rho[0] == pytest.approx(math.sqrt(0.08 / 3))
    # collinear points lie on their least-squares plane: pi = 0
    assert np.allclose(pi, 0, atol=1e-12)
    rho_mean, _ = weight_terms(pts, nrm, ip, ind, "mean")
    assert rho_mean[0] == pytest.approx(0.2) and rho_mean[1] == pytest.approx(0.4 / 3)


def test_plane_distance_spread_by_hand():
    # Four coplanar points and one 1 above: LS plane is z = 0.2 (through the centroid,
    # normal z since the spread in x,y dominates); distances 0.2,0.2,0.2,0.2,0.8.
    pts = np.array([[-10, 0, 0], [10, 0, 0], [0, -10, 0], [0, 10, 0], [0, 0, 1.0]])
    nrm = np.tile([0, 0, 1.0], (5, 1))
    ip, ind = csr([[0, 1, 2, 3, 4]] + [[i] for i in range(1, 5)])
    _, pi = weight_terms(pts, nrm, ip, ind)
    d = np.array([0.2, 0.2, 0.2, 0.2, 0.8])
    assert pi[0] == pytest.approx(d.std())
    assert weight_terms(pts, nrm, ip, ind, "mean")[1][0] == pytest.approx(d.mean())


def test_bilateral_weight_modes():
    rho, pi = np.array([0.3]), np.array([0.1])
    assert bilateral_weight(rho, pi, 0.15, 0.5)[0] == pytest.approx(math.exp(2) * math.exp(0.2))
    assert bilateral_weight(rho, pi, 0.15, 0.5, "normal")[0] == pytest.approx(math.exp(2))
    assert bilateral_weight(rho, pi, 0.15, 0.5, "position")[0] == pytest.approx(math.exp(0.2))
    assert bilateral_weight(rho, pi, 0.15, 0.5, "none")[0] == 1.0
    assert np.isfinite(bilateral_weight(np.array([1e6]), pi, 0.15, 0.5)).all()
    with pytest.raises(ValueError):
        bilateral_weight(rho, pi, 1, 1, "cubic")


def test_flat_and_symmetric_neighbourhoods_have_zero_saliency():
    g = np.stack(np.meshgrid(np.arange(9.0), np.arange(9.0)), -1).reshape(-1, 2)
    pts = np.c_[g, np.zeros(len(g))]
    nrm = np.tile([0, 0, 1.0], (len(pts), 1))
    ip, ind = radius_neighbors(pts, 2.5)
    assert np.allclose(centroid_projection(pts, nrm, ip, ind), 0)
    rho, pi = weight_terms(pts, nrm, ip, ind)
    assert np.allclose(rho, 0, atol=1e-6) and np.allclose(pi, 0, atol=1e-9)

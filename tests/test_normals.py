import numpy as np
import pytest

from featdet.neighbors import knn
from featdet.normals import check_normals, covariance_normals, orient_mst, orient_mst_reference


def sphere(n, seed=0):
    rng = np.random.default_rng(seed)
    p = rng.standard_normal((n, 3))
    return p / np.linalg.norm(p, axis=1)[:, None]


def test_pca_normal_of_a_plane_is_its_normal():
    rng = np.random.default_rng(0)
    pts = np.c_[rng.random((200, 2)), np.zeros(200)]
    n = covariance_normals(pts, knn(pts, 10))
    assert np.allclose(np.abs(n[:, 2]), 1.0)


def test_pca_normals_of_a_sphere_are_radial():
    pts = sphere(2000)
    n = covariance_normals(pts, knn(pts, 12))
    assert np.abs(np.einsum("ij,ij->i", n, pts)).min() > 0.98


def test_mst_orientation_is_consistent_on_a_sphere():
    pts = sphere(2000, seed=1)
    nb = knn(pts, 12)
    raw = covariance_normals(pts, nb)
    rng = np.random.default_rng(2)
    raw *= rng.choice([-1.0, 1.0], size=(len(pts), 1))
    oriented = orient_mst(pts, raw, nb)
    dots = np.einsum("ij,ij->i", oriented, pts)
    # All outward: the seed (highest point) gets +z, i.e. outward at the north pole.
    assert (dots > 0).all()


def test_fast_orientation_equals_the_reference_per_component():
    rng = np.random.default_rng(5)
    a = sphere(600, seed=3)
    b = sphere(400, seed=4) * 0.5 + np.array([5.0, 0, 0])  # a second component
    pts = np.vstack([a, b])
    nb = knn(pts, 10)
    raw = covariance_normals(pts, nb) * rng.choice([-1.0, 1.0], size=(len(pts), 1))
    assert np.array_equal(orient_mst(pts, raw, nb), orient_mst_reference(pts, raw, nb))


def test_input_normals_are_checked_and_normalised():
    n = check_normals(np.array([[0, 0, 2.0], [3.0, 0, 0]]), 2)
    assert np.allclose(np.linalg.norm(n, axis=1), 1)
    with pytest.raises(ValueError, match="first at point 1"):
        check_normals(np.array([[0, 0, 1.0], [0, 0, 0]]), 2)
    with pytest.raises(ValueError, match="shape"):
        check_normals(np.zeros((3, 3)), 2)

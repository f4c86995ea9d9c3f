"""Corners of three faces (featdet.levers.creases.three_plane_fit, ``crease_corners``): where a
third face is in the patch the two-plane test fails; three flat faces are fitted instead and a
point is a feature iff within the band of one of their edges present at the point."""

from __future__ import annotations

import numpy as np

import featdet
from featdet import synthetic
from featdet.levers.creases import CREASE_K, three_plane_fit, three_plane_fit_reference
from featdet.neighbors import knn


def _corner(size: int = 9, seed: int = 0) -> np.ndarray:
    """The three faces x = 0, y = 0, z = 0 of the octant, each a jittered unit grid of size² points
    (no two on a face's edge twice)."""
    rng = np.random.default_rng(seed)
    u, v = np.meshgrid(np.arange(size) + 0.5, np.arange(size) + 0.5)
    u, v = u.ravel(), v.ravel()
    faces = []
    for axis in range(3):
        f = np.zeros((u.size, 3))
        a, b = [i for i in range(3) if i != axis]
        f[:, a], f[:, b] = u, v
        f[:, [a, b]] += rng.uniform(-0.2, 0.2, (u.size, 2))
        faces.append(f)
    return np.concatenate(faces)


def _normals(pts):
    """Each face's own normal, into the octant (exact normals, as ``normals='input'`` gives them)."""
    return np.eye(3)[np.repeat(np.arange(3), len(pts) // 3)]


def _nearest(pts, q):
    return int(np.argmin(np.linalg.norm(pts - np.asarray(q, float), axis=1)))


def test_equals_the_reference():
    pts = _corner()
    nrm = _normals(pts)
    rows = np.arange(0, len(pts), 3)
    nbrs = knn(pts, CREASE_K, rows=rows)
    for band in (0.3, 0.6, 1.0):
        got = three_plane_fit(pts, nrm, rows, nbrs, 1.0, band)
        ref = three_plane_fit_reference(pts, nrm, rows, nbrs, 1.0, band)
        np.testing.assert_array_equal(got[0], ref[0])
        np.testing.assert_array_equal(got[1], ref[1])
    assert got[0].any() and got[1].any()


def test_a_corner_point_is_on_an_edge_only_within_the_band():
    pts = _corner()
    nrm = _normals(pts)
    on_edge = _nearest(pts, (0.0, 0.5, 1.5))  # on face x = 0, 0.5 from the edge x = y = 0
    on_face = _nearest(pts, (1.5, 1.5, 0.0))  # on face z = 0, 1.5 from both its edges
    rows = np.array([on_edge, on_face])
    corner, near = three_plane_fit(pts, nrm, rows, knn(pts, CREASE_K, rows=rows), 1.0, 0.6)
    assert corner.all()  # both patches hold the three faces
    assert near[0] and not near[1]


def test_a_flat_patch_is_no_corner():
    rng = np.random.default_rng(3)
    u, v = np.meshgrid(np.arange(12.0), np.arange(12.0))
    pts = np.column_stack([u.ravel(), v.ravel(), np.zeros(u.size)]) + rng.uniform(-0.2, 0.2, (u.size, 3)) * [1, 1, 0]
    nrm = np.tile([0.0, 0.0, 1.0], (len(pts), 1))
    rows = np.arange(0, len(pts), 5)
    corner, near = three_plane_fit(pts, nrm, rows, knn(pts, CREASE_K, rows=rows), 1.0, 0.6)
    assert not corner.any() and not near.any()  # no two faces meet at 30 degrees


def test_on_by_default_off_in_the_paper_preset():
    assert featdet.parse_params({}).crease_corners is True
    assert featdet.parse_params({"preset": "paper"}).crease_corners is False


def test_on_a_cube_it_adds_edge_points_and_drops_those_off_the_edges():
    # Near the cube's corners the two-plane test fails and the cut decided; with the rule a point the
    # corner test adds lies within the band (0.6 h) of a true edge, one it drops beyond it.
    added, dropped = [], []
    for seed in (1, 2):
        c = synthetic.cube(30000, seed=seed)
        on, off = featdet.detect(c.points), featdet.detect(c.points, {"crease_corners": False})
        edge = (0.5 - np.sort(np.abs(c.points), axis=1)[:, 1]) / on.params.spacing  # distance to the nearest edge
        a, b = on.labels != 0, off.labels != 0
        added += list(edge[a & ~b])
        dropped += list(edge[b & ~a])
    assert added and dropped
    assert max(added) < 0.6 and min(dropped) > 0.6


def test_equals_the_reference_with_estimated_normals():
    # blended PCA normals near the edges, oriented by the detector: the groups are less clear-cut
    c = synthetic.cube(8000, seed=4)
    det = featdet.detect(c.points)
    rows = np.flatnonzero(np.sort(0.5 - np.abs(c.points), axis=1)[:, 1] < 4 * det.params.spacing)[::4]
    nbrs = knn(c.points, CREASE_K, rows=rows)
    h = det.params.spacing
    got = three_plane_fit(c.points, det.normals, rows, nbrs, h, 0.6 * h)
    ref = three_plane_fit_reference(c.points, det.normals, rows, nbrs, h, 0.6 * h)
    np.testing.assert_array_equal(got[0], ref[0])
    np.testing.assert_array_equal(got[1], ref[1])
    assert got[0].any()

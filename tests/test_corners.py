"""Corners of three faces (featdet.levers.creases.three_plane_fit, ``crease_corners``): where a
third face is in the patch the two-plane test fails; three flat faces are fitted instead and a
point is a feature iff within the band of one of their edges present at the point."""

from __future__ import annotations

import numpy as np
import pytest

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
        # The corner rule alone (crease_faces decides a cube's corners too: tests/test_face_creases.py).
        on = featdet.detect(c.points, {"crease_faces": False})
        off = featdet.detect(c.points, {"crease_corners": False, "crease_faces": False})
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


needs_numba = pytest.mark.skipif(not featdet._backend.HAVE_NUMBA, reason="numba is not installed")


def _sheared_corner(seed: int, size: int = 8, jitter: float = 0.2):
    """The octant's three faces under a random linear map (a trihedral corner of any angles,
    rotated), with their exact normals."""
    rng = np.random.default_rng(seed)
    pts = _corner(size, seed) if jitter else _grid_corner(size)
    a = np.linalg.qr(rng.normal(size=(3, 3)))[0] @ (np.eye(3) + rng.uniform(-0.4, 0.4, (3, 3)))
    nrm = _normals(pts) @ np.linalg.inv(a)  # normals map by the inverse transpose
    return pts @ a.T, nrm / np.linalg.norm(nrm, axis=1, keepdims=True)


def _grid_corner(size: int) -> np.ndarray:
    """The octant's faces on an exact (unjittered) grid: many equal distances and products."""
    u, v = np.meshgrid(np.arange(size) + 0.5, np.arange(size) + 0.5)
    faces = []
    for axis in range(3):
        f = np.zeros((u.size, 3))
        a, b = [i for i in range(3) if i != axis]
        f[:, a], f[:, b] = u.ravel(), v.ravel()
        faces.append(f)
    return np.concatenate(faces)


def _estimated(c, stride):
    """A synthetic cloud's detected normals and spacing, and every ``stride``-th point as rows."""
    det = featdet.detect(c.points)
    return c.points, det.normals, np.arange(0, len(c.points), stride), det.params.spacing


def _patches():
    """(name, points, normals, rows, spacing) of corner patches of every kind the fit meets."""
    out = []
    for seed in range(6):  # trihedral corners, exact normals, jittered; and on exact grids (ties)
        pts, nrm = _sheared_corner(seed)
        out.append((f"corner{seed}", pts, nrm, np.arange(0, len(pts), 2), 1.0))
        pts, nrm = _sheared_corner(seed, jitter=0.0)
        out.append((f"grid{seed}", pts, nrm, np.arange(0, len(pts), 2), 1.0))
    grid = _grid_corner(8)
    out.append(("axis-grid", grid, _normals(grid), np.arange(len(grid)), 1.0))  # equal values everywhere
    dup = np.concatenate([_corner(8, 5)] * 2)  # every point twice
    out.append(("duplicates", dup, np.concatenate([_normals(dup[: len(dup) // 2])] * 2), np.arange(0, len(dup), 3),
                1.0))
    pts, nrm = _corner(8, 6), _normals(_corner(8, 6))
    for keep in (2, 3, 5):  # a third face of a few points only (fewer than CREASE_MIN_POINTS)
        few = np.flatnonzero(nrm[:, 2] == 1.0)[:keep]
        sel = np.concatenate([np.flatnonzero(nrm[:, 2] != 1.0), few])
        out.append((f"few{keep}", pts[sel], nrm[sel], np.arange(0, len(sel), 2), 1.0))
    for name, c, stride in (("cube", synthetic.cube(6000, seed=7), 7), ("pyramid", synthetic.pyramid(6000, seed=8), 7),
                            ("cylinder", synthetic.cylinder(6000, seed=9), 11)):
        out.append((name,) + _estimated(c, stride))  # estimated normals; four faces at the apex; curved
    return out


@needs_numba
def test_the_kernel_decides_as_the_reference_on_every_kind_of_patch(monkeypatch):
    """featdet.kernels.creases.three_plane_rows: where it is sure, the reference's decisions;
    with the LAPACK planes of two-point faces and the reference where unsure, three_plane_fit
    on the numba backend gives the NumPy backend's on every row."""
    from featdet.kernels import creases as kernel
    from featdet.levers import creases as C

    monkeypatch.setattr(featdet._backend, "BACKEND", "numba")
    statuses = {}
    for name, pts, nrm, rows, h in _patches():
        nbrs = knn(pts, CREASE_K, rows=rows)
        for band in (0.6 * h, 1.2 * h):
            ref = C._three_plane_fit_numpy(pts, nrm, rows, nbrs, h, band)
            got = three_plane_fit(pts, nrm, rows, nbrs, h, band)
            np.testing.assert_array_equal(got[0], ref[0], err_msg=name)
            np.testing.assert_array_equal(got[1], ref[1], err_msg=name)
        m = rows.size
        corner, near, status = np.zeros(m, bool), np.zeros(m, bool), np.ones(m, np.int8)
        kernel.three_plane_rows(pts, nrm, rows.astype(np.int64), nbrs, h, 0.6 * h, float(np.cos(C.CREASE_PURITY)),
                                C.CREASE_ITERATIONS, C.CREASE_REFITS, C.CREASE_MIN_POINTS, C.CREASE_FLATNESS,
                                C.CREASE_OFF_PLANE, C.CREASE_MIN_ANGLE, C.CREASE_MIN_WIDTH, C.CORNER_PRESENCE,
                                np.zeros((m, 0, kernel.KNOWN_WIDTH)), np.zeros(m, np.int64), corner, near, status,
                                np.zeros((m, 6)))
        sure = status == 0
        ref6 = C._three_plane_fit_numpy(pts, nrm, rows, nbrs, h, 0.6 * h)
        np.testing.assert_array_equal(corner[sure], ref6[0][sure], err_msg=name)
        np.testing.assert_array_equal(near[sure], ref6[1][sure], err_msg=name)
        statuses[name] = np.bincount(status, minlength=3), int(ref6[0].sum())
    # The kernel itself decides most rows of generic corners, finds corners there, and the
    # other paths (two-point faces from LAPACK, the reference) are exercised too.
    generic = sum(statuses[f"corner{s}"][0] for s in range(6))
    assert generic[0] > 0.8 * generic.sum()
    assert all(statuses[f"corner{s}"][1] > 0 for s in range(6))
    total = sum(s for s, _ in statuses.values())
    assert total[1] > 0 and total[2] > 0


@needs_numba
@pytest.mark.parametrize("name", ["prusa_Einsy-base", "abc_00000050_000", "abc_00009999_000"])
def test_detect_labels_alike_with_the_kernel_and_the_numpy_fit(monkeypatch, name):
    """On real parts (cadset clean), the detector's labels with the compiled corner fit are
    those with the NumPy one."""
    from featdet.io import read_cloud
    from featdet.levers import creases as C
    from featdet.mesh import shared_data_root  # not conftest's: tests/service has a conftest too

    path = shared_data_root() / "cadset" / "clean" / f"{name}.ply"
    if not path.exists():
        pytest.skip(f"{path} is absent")
    cloud = read_cloud(path)
    monkeypatch.setattr(featdet._backend, "BACKEND", "numba")
    calls = []
    kernel_fit = C._three_plane_fit_numba

    def counted(*args):
        calls.append(len(args[2]))
        return kernel_fit(*args)

    monkeypatch.setattr(C, "_three_plane_fit_numba", counted)
    fast = featdet.detect(cloud)
    monkeypatch.setattr(C, "_three_plane_fit_numba", C._three_plane_fit_numpy)
    slow = featdet.detect(cloud)
    assert calls and sum(calls) > 100  # the corner fit ran on many rows
    np.testing.assert_array_equal(fast.labels, slow.labels)
    np.testing.assert_array_equal(fast.feature, slow.feature)

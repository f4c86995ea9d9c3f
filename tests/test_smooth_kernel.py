"""crease_faces_smooth's compiled smooth test (featdet.kernels.facelines.smooth_rows) against the NumPy
function (featdet.levers.face_creases.smooth_rows_numpy): the same answers where it is sure, its ties left
to the NumPy function, so both backends answer alike."""

from __future__ import annotations

import numpy as np
import pytest

import featdet
from featdet import synthetic
from featdet.levers import face_creases
from featdet.levers.creases import CREASE_MIN_ANGLE
from featdet.levers.face_creases import FACE_K, FACE_ROW_K, noise_free_faces, smooth_rows
from featdet.levers.facelines import FACE_PRESENCE, LINE_REFITS
from featdet.neighbors import knn
from featdet.normals import covariance_normals
from face_support import exact_faces_of

needs_numba = pytest.mark.skipif(not featdet._backend.HAVE_NUMBA, reason="numba is not installed")


def _smooth_kernel(pts, face, cen, frm, coef, ids, rows, spacing):
    """featdet.kernels.facelines.smooth_rows as the numba backend calls it: (answers, unsure)."""
    from featdet.kernels import facelines as kernel
    from featdet.levers.facelines import coordinate_scale

    out, unsure = np.empty(len(ids), bool), np.empty(len(ids), bool)
    kernel.smooth_rows(pts, face, cen, frm, coef, np.asarray(ids, dtype=np.int64), rows, FACE_PRESENCE * spacing,
                       CREASE_MIN_ANGLE, LINE_REFITS, coordinate_scale(pts, cen, spacing), out, unsure)
    return out, unsure


def _smooth_both(monkeypatch, pts, face, cen, frm, coef, ids, rows, spacing):
    """smooth_rows on the numba backend, asserted equal to the NumPy function; the answers."""
    monkeypatch.setattr(featdet._backend, "BACKEND", "numba")
    got = smooth_rows(pts, face, cen, frm, coef, ids, rows, spacing)
    np.testing.assert_array_equal(got, face_creases.smooth_rows_numpy(pts, face, cen, frm, coef, ids, rows, spacing))
    return got


@needs_numba
def test_smooth_kernel_equals_the_numpy_function_on_random_rows(monkeypatch):
    """featdet.kernels.facelines.smooth_rows: where it is sure, the NumPy function's answers, on Fandisk's
    faces and on rows of 32 points drawn at random among each query's 96 nearest (in random order: rows
    of four faces and more among them, fillets' folds and continuations, sharp pairs), int32 and int64 rows; with
    the NumPy answer on its unsure rows, the same answers."""
    from featdet.mesh import fandisk
    from featdet.neighbors import mean_spacing

    pts = fandisk(20_000, seed=2).points
    h = mean_spacing(pts)
    normals = covariance_normals(pts, knn(pts, 11))
    face, cen, frm, coef = noise_free_faces(pts, normals, knn(pts, FACE_ROW_K), h)
    rng = np.random.default_rng(7)
    ids = np.sort(rng.choice(pts.shape[0], 6_000, replace=False))
    wide = knn(pts, 96, rows=ids)
    rows = np.take_along_axis(wide, np.argsort(rng.random(wide.shape), axis=1)[:, :FACE_K], axis=1)
    rows[:, 0] = ids  # the point itself first, as the detector's rows
    for r in (rows, knn(pts, FACE_K, rows=ids)):
        for dtype in (np.int32, np.int64):
            r = np.ascontiguousarray(r, dtype=dtype)
            ref = face_creases.smooth_rows_numpy(pts, face, cen, frm, coef, ids, r, h)
            out, unsure = _smooth_kernel(pts, face, cen, frm, coef, ids, r, h)
            np.testing.assert_array_equal(out[~unsure], ref[~unsure])
            assert unsure.mean() < 0.05 and (~unsure & ref).sum() > 100 and (~unsure & ~ref).sum() > 100
            assert not out[unsure].any()  # an unsure row is answered by the reference alone
            _smooth_both(monkeypatch, pts, face, cen, frm, coef, ids, r, h)
    fr = face[rows]
    assert (np.sort(fr, axis=1)[:, 1:] != np.sort(fr, axis=1)[:, :-1]).sum(axis=1).max() >= 3  # rows of 4+ faces


def _exact_wedge_row(dihedral_deg, across, h):
    """One query row at the origin on two exact planes through the y axis (the line): face 0 z = 0, face 1
    turned by ``dihedral_deg`` about y (their normals 180 - dihedral apart); face 0's points at x = ``across``
    (each at four y), face 1's at x = 0.5 h .. 2 h along its own plane. Returns points, face, centroids,
    frames, coefs, ids, rows."""
    phi = np.radians(dihedral_deg)
    ys = np.array([-1.0, -0.5, 0.5, 1.0]) * h
    a = [(x, y, 0.0) for x in across for y in ys]
    b = [(t * np.cos(phi), y, t * np.sin(phi)) for t in np.array([0.5, 1.0, 1.5, 2.0]) * h for y in ys]
    pts = np.array([(0.0, 0.0, 0.0)] + a + b)
    face = np.array([0] * (1 + len(a)) + [1] * len(b), dtype=np.int64)
    n_b = np.array([-np.sin(phi), 0.0, np.cos(phi)])
    frames = np.array([np.eye(3), [[np.cos(phi), 0.0, np.sin(phi)], [0.0, 1.0, 0.0], n_b]])
    return pts, face, np.zeros((2, 3)), frames, np.zeros((2, 6)), np.array([0]), np.arange(pts.shape[0])[None]


@needs_numba
def test_smooth_kernel_leaves_its_ties_to_the_numpy_function(monkeypatch):
    """The kernel's unsure rows, each answered by the NumPy function (the numba backend's answers equal the
    numpy backend's): two exact planes whose normals lie 30 degrees apart (the angle test's cut) or 1e-6
    radians apart (the cut between meeting and parallel); a presence limit equal to a face's nearest gap
    to the line's foot; a fold test's product at zero (one face's points symmetric about the line). Away
    from the ties the kernel is sure."""
    from featdet.levers.facelines import _pair_lines

    for dihedral, cut in ((150.0, True), (180.0 - np.degrees(1e-6), True), (160.0, False), (20.0, False)):
        cloud = synthetic.two_planes(6_000, seed=3, dihedral_deg=dihedral)
        pts, (face, cen, frm, coef) = exact_faces_of(cloud, dihedral)
        ids = np.arange(pts.shape[0])
        rows = knn(pts, FACE_K)
        mixed = (face[rows] != face[:, None]).any(axis=1)
        out, unsure = _smooth_kernel(pts, face, cen, frm, coef, ids, rows, cloud.spacing)
        assert mixed.any() and not unsure[~mixed].any()
        assert unsure[mixed].all() if cut else not unsure.any()
        got = _smooth_both(monkeypatch, pts, face, cen, frm, coef, ids, rows, cloud.spacing)
        if dihedral != 20.0:
            continue
        # A 20-degree wedge's fold rows (both faces near the line's foot, on one side of it): the presence
        # limit at one such row's farther face's nearest gap to the foot.
        fold = np.flatnonzero(mixed & ~got)
        assert fold.size
        at = fold[0]
        foot = _pair_lines(pts[ids[at]][None], np.array([1]), np.array([0]), cen, frm, coef)[0][0]
        row = rows[at]
        gap = max(np.linalg.norm(pts[row][face[row] == f] - foot, axis=1).min() for f in (0, 1))
        out, unsure = _smooth_kernel(pts, face, cen, frm, coef, ids, rows, gap / FACE_PRESENCE)
        assert unsure[at] and not unsure.all()
        _smooth_both(monkeypatch, pts, face, cen, frm, coef, ids, rows, gap / FACE_PRESENCE)
    # The fold product at zero: face 0's points at x = ±h sum to nothing across the line.
    h = 0.01
    for across, tie in (((-h, h), True), ((h, 2 * h), False), ((-h, -2 * h), False)):
        args = _exact_wedge_row(160.0, across, h)
        out, unsure = _smooth_kernel(*args, h)
        assert unsure[0] == tie
        got = _smooth_both(monkeypatch, *args, h)
        if not tie:  # face 0 across the line from face 1 (a 160-degree fillet) or beside it (a 20-degree wedge)
            assert got[0] == (across[0] > 0)


@needs_numba
@pytest.mark.parametrize("offset", [1e6, 5e6])
def test_kernels_equal_the_numpy_functions_far_from_the_origin(monkeypatch, offset):
    """The kernels called far from the origin (featdet.detect no longer does: see the next test): Fandisk's
    faces and rows moved by ``offset`` along every axis (the feet's round-off grows with the coordinates, and
    the normals at the feet turn with it at the faces' curvature). The numba backend's smooth rows and face
    lines equal the NumPy functions'; the kernels' sure rows too."""
    from featdet.levers.facelines import face_line_distance, face_line_distance_numpy
    from featdet.mesh import fandisk
    from featdet.neighbors import mean_spacing

    pts = fandisk(20_000, seed=2).points
    h = mean_spacing(pts)
    normals = covariance_normals(pts, knn(pts, 11))
    face, cen, frm, coef = noise_free_faces(pts, normals, knn(pts, FACE_ROW_K), h)
    ids = np.arange(0, pts.shape[0], 4)
    rows = knn(pts, FACE_K, rows=ids)
    pts, cen = pts + offset, cen + offset  # the same faces, far away
    ref = face_creases.smooth_rows_numpy(pts, face, cen, frm, coef, ids, rows, h)
    out, unsure = _smooth_kernel(pts, face, cen, frm, coef, ids, rows, h)
    np.testing.assert_array_equal(out[~unsure], ref[~unsure])
    assert (~unsure & ref).any()
    _smooth_both(monkeypatch, pts, face, cen, frm, coef, ids, rows, h)
    e_ref, d_ref = face_line_distance_numpy(pts, face, cen, frm, coef, ids, rows, h)
    assert e_ref.sum() > 100
    band = 0.6 * h
    e_nb, d_nb = face_line_distance(pts, face, cen, frm, coef, ids, rows, h, band=band)
    np.testing.assert_array_equal(e_nb, e_ref)
    np.testing.assert_array_equal(d_nb <= band, d_ref <= band)
    # The angle test's cut 1e-6 degrees from a row's angle (NumPy-vs-NumPy differences reach 3.6e-6 degrees
    # at 1e6): within round-off at this size, so the kernel leaves the row to the NumPy function.
    from featdet.kernels import facelines as kernel
    from featdet.levers.facelines import _pair_lines, coordinate_scale

    fr = np.sort(face[rows], axis=1)
    two = np.flatnonzero(e_ref & ((fr[:, 1:] != fr[:, :-1]).sum(axis=1) == 1))  # rows of two faces
    at = two[0]
    fb, fa = np.unique(face[rows[at]])
    angle = _pair_lines(pts[ids[at]][None], np.array([fa]), np.array([fb]), cen, frm, coef)[1][0]
    for cut in (angle - 1e-6, angle + 1e-6):
        edge, dist, unsure = np.empty(1, bool), np.empty(1), np.empty(1, bool)
        kernel.line_rows(pts, face, cen, frm, coef, ids[at:at + 1], rows[at:at + 1], FACE_PRESENCE * h, cut,
                         LINE_REFITS, np.inf, coordinate_scale(pts, cen, h), edge, dist, unsure)
        assert unsure[0]


@pytest.mark.parametrize("offset", [1e6, 5e6])
def test_detect_runs_the_kernels_in_the_local_frame(monkeypatch, offset):
    """featdet.detect translates a cloud to an origin near its middle first (featdet.stages.local_frame):
    on Fandisk moved by ``offset`` the smooth test's kernel reads the coordinates and round-off scale it
    reads at the origin, so it leaves the NumPy reference the same few rows (at 1e6 it left 26.6 % before),
    and each backend gives the moved cloud the labels it gives it at the origin."""
    from featdet.kernels import facelines as kernel
    from featdet.mesh import fandisk

    pts = np.round(fandisk(8000, seed=2).points * 2.0**24) / 2.0**24  # moved exactly (ulp 2^-30 at 5e6)
    backends = ["numpy"] + (["numba"] if featdet._backend.HAVE_NUMBA else [])
    for backend in backends:
        monkeypatch.setattr(featdet._backend, "BACKEND", backend)
        calls = []
        if backend == "numba":
            real = kernel.smooth_rows
            monkeypatch.setattr(kernel, "smooth_rows", lambda *a: calls.append(
                (float(np.abs(a[0]).max()), a[-3], a[-1])) or real(*a))
        base = featdet.detect(pts)
        at_origin, calls[:] = list(calls), []
        moved = featdet.detect(pts + offset)
        np.testing.assert_array_equal(moved.labels, base.labels)
        if backend == "numba":
            assert at_origin and len(calls) == len(at_origin)
            for (largest, scale, unsure), (largest0, scale0, unsure0) in zip(calls, at_origin):
                assert largest == largest0 <= np.ptp(pts, axis=0).max() and scale == scale0
                np.testing.assert_array_equal(unsure, unsure0)
                assert unsure.mean() < 0.05

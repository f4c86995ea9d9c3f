"""Creases from the faces of a noise-free cloud (featdet.levers.face_creases, ``crease_faces``): regions
grown over the whole cloud, quadric faces, and a point's distance to the line where two of its row's
faces meet at >= 30 degrees."""

from __future__ import annotations

import numpy as np
import pytest

import featdet
from featdet import synthetic
from featdet.levers import face_creases
from featdet.levers.creases import CREASE_MIN_ANGLE
from featdet.levers.face_creases import (CODE_EDGE, CODE_NEAR, CODE_SMOOTH, FACE_K, FACE_ROW_K, face_line_codes,
                                        face_line_rule, narrow_faces, noise_free_faces, smooth_rows)
from featdet.levers.facelines import (FACE_PRESENCE, LINE_REFITS, face_line_distance, face_line_distance_numpy,
                                      face_line_distance_reference, pair_line_reference, surface_reference)
from featdet.neighbors import knn
from featdet.normals import covariance_normals
from face_support import exact_faces_of as _exact_faces_of


def _faces_of(cloud):
    pts = cloud.points
    rows = knn(pts, FACE_ROW_K)
    normals = covariance_normals(pts, knn(pts, 11))
    return pts, noise_free_faces(pts, normals, rows, cloud.spacing)


def test_cube_faces_and_lines():
    c = synthetic.cube(12_000, seed=2)
    pts, (face, cen, frm, coef) = _faces_of(c)
    h = c.spacing
    assert cen.shape[0] == 6  # one face each, none split, none merged
    assert (face >= 0).mean() > 0.99  # the strips along the edges joined their faces
    ids = np.arange(pts.shape[0])
    edge, dist = face_line_distance(pts, face, cen, frm, coef, ids, knn(pts, FACE_K), h)
    # The distance to the nearest edge: the second largest |coordinate| is 0.5 minus it, on the surface.
    truth = 0.5 - np.sort(np.abs(pts), axis=1)[:, 1]
    near = edge & (truth < 0.6 * h)
    assert near.sum() > 0.9 * (truth < 0.6 * h).sum()  # edges found, corners included
    err = np.abs(dist[near] - truth[near]) / h
    # The faces are fitted to what their regions hold (a region takes the other face's points within
    # 0.15 h of its plane), so the lines are off by a little; a few corner rows see the nearer edge's
    # second face only beyond the presence distance and read another edge.
    assert np.median(err) < 0.01 and (err < 0.05).mean() > 0.97
    far = truth > 4.0 * h  # beyond a 32-row's reach (~3.2 h)
    assert not edge[far].any()  # no line inside a face: one face in the row


def test_reference_agrees_on_cube_and_cylinder():
    for cloud in (synthetic.cube(6_000, seed=1), synthetic.cylinder(6_000, seed=3)):
        pts, (face, cen, frm, coef) = _faces_of(cloud)
        rng = np.random.default_rng(0)
        ids = np.sort(rng.choice(pts.shape[0], 1_500, replace=False))
        rows = knn(pts, FACE_K, rows=ids)
        e1, d1 = face_line_distance(pts, face, cen, frm, coef, ids, rows, cloud.spacing)
        e2, d2 = face_line_distance_reference(pts, face, cen, frm, coef, ids, rows, cloud.spacing)
        assert e1.any()
        np.testing.assert_array_equal(e1, e2)
        np.testing.assert_allclose(d1[e1], d2[e2], rtol=1e-9, atol=1e-12)


needs_numba = pytest.mark.skipif(not featdet._backend.HAVE_NUMBA, reason="numba is not installed")


@needs_numba
def test_kernel_equals_the_numpy_function_with_ties(monkeypatch):
    """featdet.kernels.facelines.line_rows: where it is sure, the NumPy function's edges and distances
    (to round-off); on the numba backend, with the NumPy answer on its unsure rows, the same edges and
    the same comparisons with the band, at ties too: two exact planes at a 150-degree dihedral (their
    normals 30 degrees apart: the angle test's cut, within round-off) and a band equal to one of the
    distances."""
    from featdet.kernels import facelines as kernel

    monkeypatch.setattr(featdet._backend, "BACKEND", "numba")
    cases = [(synthetic.cube(8_000, seed=1), None), (synthetic.two_planes(8_000, seed=2), None),
             (synthetic.two_planes(8_000, seed=3, dihedral_deg=150.0), 150.0)]
    for cloud, exact in cases:
        pts, (face, cen, frm, coef) = _faces_of(cloud) if exact is None else _exact_faces_of(cloud, exact)
        h = cloud.spacing
        ids = np.arange(pts.shape[0])
        rows = knn(pts, FACE_K)
        e_ref, d_ref = face_line_distance_numpy(pts, face, cen, frm, coef, ids, rows, h)
        mixed = (face[rows] != face[:, None]).any(axis=1)
        tie = float(np.median(d_ref[e_ref])) if e_ref.any() else 0.6 * h
        for band in (0.6 * h, tie):
            m = ids.size
            edge, dist, unsure = np.empty(m, bool), np.empty(m), np.empty(m, bool)
            kernel.line_rows(pts, face, cen, frm, coef, ids, rows, 1.5 * h, CREASE_MIN_ANGLE, LINE_REFITS, band,
                             float(np.abs(pts).max()), edge, dist, unsure)
            sure = ~unsure
            np.testing.assert_array_equal(edge[sure], e_ref[sure])
            np.testing.assert_allclose(dist[sure & edge], d_ref[sure & edge], rtol=1e-9, atol=1e-12)
            if exact is not None:
                assert unsure[mixed].all()  # every pair's angle is at the cut: the NumPy function decides
            elif band == tie:
                assert unsure[e_ref & (d_ref == tie)].all()
            e_nb, d_nb = face_line_distance(pts, face, cen, frm, coef, ids, rows, h, band=band)
            np.testing.assert_array_equal(e_nb, e_ref)
            np.testing.assert_array_equal(d_nb <= band, d_ref <= band)


def test_smooth_tube_has_no_line_but_its_rims_do():
    c = synthetic.cylinder(12_000, seed=4)
    pts, (face, cen, frm, coef) = _faces_of(c)
    h = c.spacing
    ids = np.arange(pts.shape[0])
    edge, dist = face_line_distance(pts, face, cen, frm, coef, ids, knn(pts, FACE_K), h)
    r = np.hypot(pts[:, 0], pts[:, 1])
    rim = np.minimum(np.hypot(r - 0.5, pts[:, 2] - 0.5), np.hypot(r - 0.5, pts[:, 2] + 0.5))
    tube = (np.abs(pts[:, 2]) < 0.5 - 4 * h) & (r > 0.5 - 1e-6)
    # The tube is grown in strips (heights within 0.15 h of a plane) whose quadrics meet at < 30 degrees.
    assert not (edge[tube] & (dist[tube] <= 0.6 * h)).any()
    on_rim = rim < 0.5 * h
    assert (edge[on_rim] & (dist[on_rim] <= 0.6 * h)).mean() > 0.8


def test_labels_decide_in_the_window_and_add_anywhere():
    feature = np.array([True, True, False, False, True])
    window = np.array([0, 1])
    # 0: window, edge, far -> off; 1: window, no edge -> kept; 2: near an edge -> on; 3: outside the
    # window, edge, far -> unchanged; 4: not asked (no code).
    code = np.array([CODE_EDGE, 0, CODE_EDGE | CODE_NEAR, CODE_EDGE, 0], dtype=np.uint8)
    np.testing.assert_array_equal(face_line_rule(feature, window, code), [False, True, True, False, True])


def _old_face_line_features(points, normals, feature, window, band, spacing, smooth, narrow):
    """The rule as main applied it before the codes (a reference): the edges and distances of the
    candidate rows, the window's decisions and the band's additions, then the smooth test asked of
    the features with no edge only."""
    rows = knn(points, FACE_K)
    face, cen, frm, coef = noise_free_faces(points, normals, rows, spacing, FACE_ROW_K)
    first = (face, cen, frm, coef)
    if narrow:
        face, cen, frm, coef = narrow_faces(points, rows, spacing, face, cen, frm, coef, FACE_ROW_K)
    ids = np.flatnonzero((face[rows[:, :FACE_ROW_K]] >= 0).all(axis=1))
    edge, distance = face_line_distance(points, face, cen, frm, coef, ids, rows[ids], spacing, band=band)
    out = feature.copy()
    in_window = np.zeros(feature.shape[0], dtype=bool)
    in_window[window] = True
    decide = edge & in_window[ids]
    out[ids[decide]] = distance[decide] <= band
    out[ids[edge & (distance <= band)]] = True
    if smooth:
        ask = np.flatnonzero(~edge & feature[ids])
        out[ids[ask][smooth_rows(points, *first, ids[ask], rows[ids[ask]], spacing)]] = False
    return out


@pytest.mark.parametrize("backend", ["numpy", "numba"])
def test_the_codes_and_the_rule_are_the_edges_window_and_smooth_test(monkeypatch, backend):
    """face_line_features (the codes of every point, then the rule) labels as the edges and distances
    decided in the window and the smooth test of the features with no edge (the rule before the
    codes); a subset's codes (a tile's core) are the whole cloud's for those points."""
    if backend == "numba":
        pytest.importorskip("numba")
    monkeypatch.setattr(featdet._backend, "BACKEND", backend)
    for c in (synthetic.cylinder(6_000, seed=4), synthetic.cube(6_000, seed=2)):
        pts = c.points
        normals = covariance_normals(pts, knn(pts, 11))
        rng = np.random.default_rng(3)
        feature = rng.random(pts.shape[0]) < 0.3
        window = np.flatnonzero(rng.random(pts.shape[0]) < 0.5)
        band = 0.6 * c.spacing
        for smooth, narrow in ((True, True), (False, True), (True, False)):
            got = face_creases.face_line_features(pts, normals, feature, window, band, c.spacing,
                                                  smooth=smooth, narrow=narrow)
            want = _old_face_line_features(pts, normals, feature, window, band, c.spacing, smooth, narrow)
            assert (got != feature).any()  # the faces decide something
            np.testing.assert_array_equal(got, want)
        rows = knn(pts, FACE_K)
        code = face_line_codes(pts, normals, rows, band, c.spacing, smooth=True, narrow=True)
        assert (code & CODE_EDGE).any() and (c.name != "cylinder" or (code & CODE_SMOOTH).any())
        assert not ((code & CODE_SMOOTH).astype(bool) & (code & CODE_EDGE).astype(bool)).any()
        assert not ((code & CODE_NEAR).astype(bool) & ~(code & CODE_EDGE).astype(bool)).any()
        part = np.sort(rng.choice(pts.shape[0], 2_000, replace=False))
        np.testing.assert_array_equal(face_line_codes(pts, normals, rows, band, c.spacing, query=part, smooth=True,
                                                      narrow=True), code[part])


def test_option_on_by_default_off_in_paper():
    assert featdet.parse_params({}).crease_faces is True
    assert featdet.parse_params({"preset": "paper"}).crease_faces is False
    assert featdet.parse_params({}).crease_faces_smooth is True
    assert featdet.parse_params({"preset": "paper"}).crease_faces_smooth is False


def _smooth_rows_reference(points, face, cen, frm, coef, ids, rows, spacing):
    """smooth_rows one point and one pair at a time: the normals' turn across each pair's line."""
    out = np.zeros(len(ids), dtype=bool)
    for t, (i, row) in enumerate(zip(ids, rows)):
        fr = face[row]
        faces = sorted(set(fr.tolist()), reverse=True)
        if (fr < 0).any() or len(faces) < 2:
            continue
        smooth = True
        for p in range(len(faces)):
            for q in range(p + 1, len(faces)):
                fa, fb = faces[p], faces[q]
                foot, na, nb, meet = pair_line_reference(points[i], fa, fb, cen, frm, coef)
                if not meet:
                    continue  # parallel faces: no line, no junction
                if np.degrees(np.arccos(min(abs(float(na @ nb)), 1.0))) >= CREASE_MIN_ANGLE:
                    smooth = False
                    continue
                line = np.cross(surface_reference(fa, foot, cen, frm, coef)[1],
                                surface_reference(fb, foot, cen, frm, coef)[1])
                line /= np.linalg.norm(line)
                sides, near = [], []
                for f in (fa, fb):
                    r = points[row[fr == f]] - foot
                    near.append(np.linalg.norm(r, axis=1).min() <= FACE_PRESENCE * spacing)
                    r = r.sum(axis=0)
                    sides.append(r - (r @ line) * line)
                if sides[0] @ sides[1] >= 0 and all(near):
                    smooth = False  # both faces on one side of a line at the point: a wedge sharper than 150 degrees
        out[t] = smooth
    return out


@pytest.mark.parametrize("make, some", [(lambda: synthetic.cylinder(6_000, seed=4), True),  # the tube's strips
                                        (lambda: synthetic.cube(6_000, seed=2), False),
                                        # a 20-degree wedge: its two sheets' rows beyond the apex's reach
                                        (lambda: synthetic.two_planes(6_000, seed=3, dihedral_deg=20.0), True),
                                        (lambda: synthetic.two_planes(6_000, seed=3, dihedral_deg=160.0), True)])
@pytest.mark.parametrize("backend", ["numpy", pytest.param("numba", marks=needs_numba)])
def test_smooth_rows_agree_with_reference(monkeypatch, make, some, backend):
    monkeypatch.setattr(featdet._backend, "BACKEND", backend)
    c = make()
    pts, (face, cen, frm, coef) = _faces_of(c)
    ids = np.arange(0, pts.shape[0], 3)
    rows = knn(pts, FACE_K, rows=ids)
    got = smooth_rows(pts, face, cen, frm, coef, ids, rows, c.spacing)
    np.testing.assert_array_equal(got, _smooth_rows_reference(pts, face, cen, frm, coef, ids, rows, c.spacing))
    assert got.any() == some



@pytest.mark.parametrize("backend", ["numpy", pytest.param("numba", marks=needs_numba)])
def test_smooth_rows_on_fandisk_agree_with_reference_in_any_batch(monkeypatch, backend):
    # Fandisk's rows of three faces and more, its fillets (folds and continuations) and sharp pairs: the
    # reference's answers, and each row's answer the same asked alone or with others (the pairs' loop
    # drops the rows already cleared and sums the sides of the rows near both faces only).
    from featdet.mesh import fandisk
    from featdet.neighbors import mean_spacing

    monkeypatch.setattr(featdet._backend, "BACKEND", backend)
    pts = fandisk(12_000, seed=1).points
    c = type("C", (), {"points": pts, "spacing": mean_spacing(pts)})()
    pts, (face, cen, frm, coef) = _faces_of(c)
    ids = np.arange(0, pts.shape[0], 5)
    rows = knn(pts, FACE_K, rows=ids)
    got = smooth_rows(pts, face, cen, frm, coef, ids, rows, c.spacing)
    np.testing.assert_array_equal(got, _smooth_rows_reference(pts, face, cen, frm, coef, ids, rows, c.spacing))
    fr = face[rows]
    assert got.any() and not got.all() and (np.sort(fr, axis=1)[:, 1:] != np.sort(fr, axis=1)[:, :-1]).sum(1).max() >= 2
    half = np.arange(1, ids.size, 2)
    np.testing.assert_array_equal(smooth_rows(pts, face, cen, frm, coef, ids[half], rows[half], c.spacing), got[half])


@pytest.mark.parametrize("backend", ["numpy", "numba"])
def test_face_line_features_same_labels_in_any_chunks(monkeypatch, backend):
    """The smooth test asked for several chunks' rows at once (_mark_smooth) gives the labels of one
    chunk: a cylinder's strips (smooth rows) and a cube's edges (lines), in chunks of 50K, 997 and 400."""
    from featdet.levers import face_creases as fc

    if backend == "numba":
        pytest.importorskip("numba")
    monkeypatch.setattr(featdet._backend, "BACKEND", backend)
    for c in (synthetic.cylinder(6_000, seed=4), synthetic.cube(6_000, seed=2)):
        pts = c.points
        normals = covariance_normals(pts, knn(pts, 11))
        feature = np.zeros(pts.shape[0], dtype=bool)
        feature[::2] = True
        window = np.arange(0, pts.shape[0], 3)
        got = {}
        for chunk in (50_000, 997, 400):
            monkeypatch.setattr(fc, "FACE_CHUNK", chunk)
            got[chunk] = fc.face_line_features(pts, normals, feature, window, 0.6 * c.spacing, c.spacing,
                                               smooth=True, narrow=True)
        assert (got[50_000] != feature).any()  # the test decides something
        assert all(np.array_equal(got[50_000], g) for g in got.values())


def test_face_line_features_with_no_face_keeps_the_labels():
    """Normals at random: no region grows to a face; the labels come back as they were (both backends)."""
    from featdet.levers import face_creases as fc

    rng = np.random.default_rng(1)
    pts = rng.random((400, 3))
    normals = rng.normal(size=(400, 3))
    normals /= np.linalg.norm(normals, axis=1)[:, None]
    assert fc.noise_free_faces(pts, normals, knn(pts, FACE_K), 0.01, FACE_ROW_K)[1].shape[0] == 0
    feature = np.zeros(400, dtype=bool)
    feature[:50] = True
    out = fc.face_line_features(pts, normals, feature, np.arange(400), 0.02, 0.01, smooth=True)
    np.testing.assert_array_equal(out, feature)

def test_smooth_faces_drop_a_shallow_crease_keep_a_sharp_wedge():
    # Normals turning by 20 degrees (dihedral 160): no sharp edge by the dihedral rule; the local rules
    # label the crease, the faces see two faces meeting at < 30 degrees and drop it. A 20-degree wedge
    # (normals turning by 160) reads as < 30 degrees on unoriented normals too: its faces lie on one side
    # of the line, and it keeps its labels along the apex (the two sheets' rows beyond the line's reach,
    # 1.5 spacings, are a thin wall's: they lose theirs).
    for dihedral, sharp in ((160.0, False), (20.0, True)):
        c = synthetic.two_planes(20_000, seed=7, dihedral_deg=dihedral)
        on = featdet.detect(c.points, {"crease_faces": True})
        off = featdet.detect(c.points, {"crease_faces": True, "crease_faces_smooth": False})
        assert c.feature.any() == sharp
        assert off.feature.any()
        if sharp:
            t = c.feature
            assert (on.feature & t).sum() >= 0.9 * (off.feature & t).sum()
            assert 2 * (on.feature & t).sum() / (on.feature.sum() + t.sum()) > 2 * (off.feature & t).sum() / (off.feature.sum() + t.sum())
        else:
            assert not on.feature.any()


def test_labels_smooth_rows_are_no_features():
    feature = np.array([True, True, True, False])
    # 0: smooth -> off; 1: on its edge -> on; 2: neither -> kept; 3: smooth, no feature -> off.
    code = np.array([CODE_SMOOTH, CODE_EDGE | CODE_NEAR, 0, CODE_SMOOTH], dtype=np.uint8)
    np.testing.assert_array_equal(face_line_rule(feature, np.array([1]), code), [False, True, True, False])


def test_detect_fills_a_cube_corner():
    c = synthetic.cube(20_000, seed=5)
    on, off = featdet.detect(c.points, {"crease_faces": True}), featdet.detect(c.points)
    h = on.params.spacing
    truth = 0.5 - np.sort(np.abs(c.points), axis=1)[:, 1]
    band = truth < 0.6 * h
    # Within the defaults' band of the edges the faces label at least what the local fits did.
    assert (on.feature & band).sum() >= (off.feature & band).sum()
    assert (on.feature & band).mean() / band.mean() > 0.9
    assert not (on.feature & (truth > 2.0 * h)).any()


def test_two_planes_changes_agree_with_the_band():
    # A 90-degree crease: what the faces change (against the local rules alone) is a point within the
    # band (0.6 h) of the line made a feature, or a window point beyond it made none.
    c = synthetic.two_planes(20_000, seed=7, dihedral_deg=90.0)
    p = c.points
    on, off = featdet.detect(p), featdet.detect(p, {"crease_faces": False})
    h = on.params.spacing
    line = np.hypot(p[:, 0], p[:, 2])
    inner = (p[:, 1] > 0.1) & (p[:, 1] < 0.9) & (line < 0.9)
    ch = np.flatnonzero((on.feature != off.feature) & inner)
    assert ch.size > 0
    # (within 0.1 h of round-off of the fitted faces' line)
    assert (line[ch][on.feature[ch]] <= 0.7 * h).all() and (line[ch][~on.feature[ch]] >= 0.5 * h).all()
    band = inner & (line <= 0.6 * h)
    assert on.feature[band].mean() >= off.feature[band].mean()


def _chamfer(n, width, seed):
    """A unit-long step: the plane z = 0 (x < 0), a 45-degree chamfer ``width`` wide, the plane on top;
    noise-free, uniform. Returns the points (n, 3), which lie on the chamfer (n,) and its two edges'
    distance (n,)."""
    rng = np.random.default_rng(seed)
    s, y = rng.uniform(0.0, 1.0 + width, n), rng.uniform(0.0, 1.0, n)
    r = np.sqrt(0.5)
    x = np.where(s < 0.5, s - 0.5, np.where(s < 0.5 + width, (s - 0.5) * r, width * r + (s - 0.5 - width)))
    z = np.where(s < 0.5, 0.0, np.minimum(s - 0.5, width) * r)
    lines = np.minimum(np.hypot(x, z), np.hypot(x - width * r, z - width * r))
    return np.stack([x, y, z], axis=1), (s >= 0.5) & (s < 0.5 + width), lines


def test_narrow_faces_find_a_chamfer_and_its_edges():
    # A chamfer 1.5 spacings wide: its PCA normals are blended across it, so about half its points are
    # on no face; among the loose points alone it grows a face, and both its edges are read.
    n = 30_000
    pts, on, lines = _chamfer(n, 1.5 / np.sqrt(n), seed=1)
    off = featdet.detect(pts, {"crease_faces": True, "crease_faces_narrow": False, "crease_faces_smooth": False})
    with_narrow = featdet.detect(pts, {"crease_faces": True, "crease_faces_smooth": False})
    h = off.params.spacing
    rows = knn(pts, FACE_ROW_K)
    first = noise_free_faces(pts, covariance_normals(pts, knn(pts, 11)), rows, h)
    face, cen, frm, coef = narrow_faces(pts, rows, h, *first)
    assert (first[0][on] >= 0).mean() < 0.7
    assert (face[on] >= 0).mean() > 0.95
    assert cen.shape[0] > first[1].shape[0]
    np.testing.assert_array_equal(face[first[0] >= 0], first[0][first[0] >= 0])  # the first faces kept
    inner = (pts[:, 1] > 0.1) & (pts[:, 1] < 0.9)
    band = inner & (lines < 0.6 * h)
    assert with_narrow.feature[band].mean() > off.feature[band].mean() + 0.03
    assert with_narrow.feature[band].mean() > 0.95
    assert not (with_narrow.feature & inner & (lines > 1.5 * h)).any()

@needs_numba
def test_seed_order_kernel_equals_lexsort_with_ties():
    """featdet.kernels.faces.key_position_order is np.lexsort((z, y, x, -key)): keys with many ties,
    positions with ties on x and y and duplicate points (then by index: the sort is stable)."""
    from featdet.levers import faces

    rng = np.random.default_rng(4)
    pts = rng.integers(0, 4, size=(3_000, 3)).astype(np.float64)
    pts[rng.random(3_000) < 0.1] *= -1.0  # -0.0 ties 0.0, as in lexsort
    narrow = rng.integers(-3, 3, size=3_000).astype(np.int64)  # few values: the counting sort
    wide = rng.choice(np.array([-2**50, 7, 2**45]), size=3_000)  # a wide span: the merge sort
    for key in (narrow, wide):
        np.testing.assert_array_equal(faces._kernels().key_position_order(key, pts),
                                      np.lexsort((pts[:, 2], pts[:, 1], pts[:, 0], -key)))


@needs_numba
@pytest.mark.parametrize("coords", ["uniform", "rounded", "signed_zeros", "huge"])
def test_seed_order_kernel_equals_lexsort_on_long_runs(coords):
    """Runs of equal keys long enough for the radix sort of the coordinates (RUN_RADIX_MIN), short
    ones (the insertion sort) and those between (the merge sort); floats of both signs, -0.0 and
    0.0, ties, and a span no int64 key holds (1e300 and -1e300: the merge sort again)."""
    from featdet.kernels import faces as kernels

    rng = np.random.default_rng({"uniform": 1, "rounded": 2, "signed_zeros": 3, "huge": 4}[coords])
    n = 3 * kernels.RUN_RADIX_MIN
    pts = {"uniform": rng.random((n, 3)) - 0.5,
           "rounded": np.round(rng.normal(size=(n, 3)), 2),
           "signed_zeros": rng.choice(np.array([-0.0, 0.0, -1.5, 2.0, 5e-324, -5e-324]), size=(n, 3)),
           "huge": rng.choice(np.array([1e300, -1e300, 0.25, -0.0]), size=(n, 3))}[coords]
    key = np.zeros(n, dtype=np.int64)  # one run of 2/3 of the points, runs of ~40 and of 1 to 3 points
    key[n * 2 // 3 :] = rng.integers(1, 100, n - n * 2 // 3)
    key[-500:] = rng.integers(1000, 2000, 500)
    np.testing.assert_array_equal(kernels.key_position_order(key, pts),
                                  np.lexsort((pts[:, 2], pts[:, 1], pts[:, 0], -key)))


def _joined_on_both_backends(monkeypatch, pts, rows, loose, cen, frm, coef, tol):
    """``_join_loose`` of a copy of ``loose`` on each backend, asserted equal: {backend: faces}."""
    got = {}
    for backend in ("numba", "numpy"):
        monkeypatch.setattr(featdet._backend, "BACKEND", backend)
        got[backend] = loose.copy()
        face_creases._join_loose(pts, rows, got[backend], cen, frm, coef, tol, FACE_ROW_K)
    np.testing.assert_array_equal(got["numba"], got["numpy"])
    return got


@needs_numba
def test_compiled_joins_equal_the_reference(monkeypatch):
    """_join_loose's kernel (nearest_row_faces, rows read in place) against the NumPy reference
    (nearest_row_face on the gathered row faces): the same faces joined; a limit equal to a point's
    nearest gap, or two faces at the same gap, is left to the reference (unsure)."""
    from featdet import _backend
    from featdet.kernels import faces as kernels
    from featdet.levers import faces

    for cloud in (synthetic.cube(8_000, seed=3), synthetic.cylinder(8_000, seed=5)):
        pts, (face, cen, frm, coef) = _faces_of(cloud)
        rows = knn(pts, FACE_K)
        loose = face.copy()
        loose[np.random.default_rng(1).random(face.size) < 0.2] = -1
        tol = face_creases.FACE_RESIDUAL * cloud.spacing
        got = _joined_on_both_backends(monkeypatch, pts, rows, loose, cen, frm, coef, tol)
        assert (got["numba"] >= 0).sum() > (loose >= 0).sum()
        ids = np.flatnonzero(loose < 0)
        ref = faces.nearest_row_face(pts[ids], loose[rows[ids, :FACE_ROW_K]], cen, frm, coef, tol)
        out, unsure = np.empty(ids.size, np.int64), np.empty(ids.size, bool)
        kernels.nearest_row_faces(pts, ids, rows, FACE_ROW_K, loose, cen, frm, coef, tol, 1e-12, out, unsure)
        np.testing.assert_array_equal(out[~unsure], ref[~unsure])
        # The limit at a point's nearest gap: unsure there.
        c, k = ids.size, FACE_ROW_K
        cand = loose[rows[ids, :k]]
        cc = np.maximum(cand, 0).ravel()
        h_, q_ = faces.surface_heights(np.repeat(pts[ids], k, axis=0), cen[cc], frm[cc], coef[cc])
        gap = np.where(cand >= 0, np.abs(h_ - q_).reshape(c, k), np.inf).min(axis=1)
        at = int(np.flatnonzero(np.isfinite(gap))[0])
        kernels.nearest_row_faces(pts, ids, rows, FACE_ROW_K, loose, cen, frm, coef, float(gap[at]), 1e-12, out,
                                  unsure)
        assert unsure[at]


@needs_numba
def test_compiled_faces_equal_the_reference(monkeypatch):
    """noise_free_faces on both backends (the seed order, the growth over int32 rows, the fits, the joins):
    the same order, the same faces and labels, the fits to round-off; 32-NN rows read to their 17th column
    give what 17-NN rows give."""
    from featdet.levers import faces

    for cloud in (synthetic.cube(6_000, seed=1), synthetic.cylinder(6_000, seed=3)):
        pts = cloud.points
        normals = covariance_normals(pts, knn(pts, 11))
        rows = knn(pts, FACE_K)
        assert rows.dtype == np.int32
        got = {}
        for backend in ("numba", "numpy"):
            monkeypatch.setattr(featdet._backend, "BACKEND", backend)
            order = faces.flatness_order(normals, rows, pts, FACE_ROW_K)
            got[backend] = order, noise_free_faces(pts, normals, rows, cloud.spacing, FACE_ROW_K)
            narrow = noise_free_faces(pts, normals, np.ascontiguousarray(rows[:, :FACE_ROW_K]), cloud.spacing)
            for a, b in zip(got[backend][1], narrow):
                np.testing.assert_array_equal(a, b)
        (o1, f1), (o2, f2) = got["numba"], got["numpy"]
        np.testing.assert_array_equal(o1, o2)
        np.testing.assert_array_equal(f1[0], f2[0])
        assert f1[1].shape[0] >= 3
        for a, b in zip(f1[1:], f2[1:]):
            np.testing.assert_allclose(a, b, rtol=0, atol=1e-9)


@needs_numba
def test_compiled_fits_take_the_reference_where_unsure(monkeypatch):
    """featdet.levers.faces.face_planes on the numba backend: a region whose design is rank-deficient (a
    curve: v a function of u) and one whose RMS equals the tolerance are fitted by the reference; the rest by
    the kernel; the result is the reference's (the same faces, fits to round-off)."""
    from featdet.levers import faces

    rng = np.random.default_rng(5)
    plane = np.c_[rng.random((200, 2)), np.zeros(200)]
    t = np.linspace(2.0, 3.0, 12)
    curve = np.c_[t, t, 0.01 * (t - 2.5) ** 2]
    bowl = np.c_[rng.random((100, 2)) + 5.0, np.zeros(100)]
    bowl[:, 2] = 0.3 * (bowl[:, 0] - 5.5) ** 3  # a cubic: the quadric leaves a residual
    pts = np.vstack([plane, curve, bowl])
    label = np.repeat([0, 1, 2], [200, 12, 100])
    sign = faces.FACE_SIGN
    tol = faces._fit_region(bowl, 0.5, 1.0, 8, sign)[4]  # the bowl's RMS: its decision is a tie
    calls = []
    fit = faces._fit_region
    monkeypatch.setattr(faces, "_fit_region", lambda *a: calls.append(1) or fit(*a))
    monkeypatch.setattr(featdet._backend, "BACKEND", "numpy")
    ref = faces.face_planes(pts, label, 0.5, tol, 8, sign)
    assert ref[1].shape[0] == 3
    calls.clear()
    monkeypatch.setattr(featdet._backend, "BACKEND", "numba")
    fast = faces.face_planes(pts, label, 0.5, tol, 8, sign)
    assert len(calls) == 2  # the curve and the bowl
    np.testing.assert_array_equal(ref[0], fast[0])
    for a, b in zip(ref[1:], fast[1:]):
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-9)


@needs_numba
def test_compiled_joins_tie_of_a_duplicated_face(monkeypatch):
    """nearest_row_faces' tie branch (``second - best <= tie``): a face duplicated under a new id (the same
    fit) in a loose point's row puts two faces at the same gap: that row is unsure, and _join_loose (the
    reference on the unsure rows) joins as the NumPy backend does."""
    from featdet import _backend
    from featdet.kernels import faces as kernels
    from featdet.levers import faces

    cloud = synthetic.cube(8_000, seed=3)
    pts, (face, cen, frm, coef) = _faces_of(cloud)
    rows = knn(pts, FACE_K)
    loose = face.copy()
    loose[np.random.default_rng(1).random(face.size) < 0.2] = -1
    tol = face_creases.FACE_RESIDUAL * cloud.spacing
    ids = np.flatnonzero(loose < 0)
    ref = faces.nearest_row_face(pts[ids], loose[rows[ids, :FACE_ROW_K]], cen, frm, coef, tol)
    # A loose point joined to a face f0 held by two or more of its row's points: one of them moves to a copy of f0.
    at = next(r for r in range(ids.size) if ref[r] >= 0 and (loose[rows[ids[r], :FACE_ROW_K]] == ref[r]).sum() >= 2)
    f0 = int(ref[at])
    cols = np.flatnonzero(loose[rows[ids[at], :FACE_ROW_K]] == f0)
    dup = cen.shape[0]
    loose[rows[ids[at], cols[-1]]] = dup
    cen, frm, coef = np.vstack([cen, cen[f0:f0 + 1]]), np.concatenate([frm, frm[f0:f0 + 1]]), np.vstack([coef, coef[f0:f0 + 1]])
    out, unsure = np.empty(ids.size, np.int64), np.empty(ids.size, bool)
    kernels.nearest_row_faces(pts, ids, rows, FACE_ROW_K, loose, cen, frm, coef, tol, 1e-12, out, unsure)
    assert unsure[at] and out[at] in (f0, dup)
    assert not unsure.all()  # the tie is the duplicate's, not every row's
    ref = faces.nearest_row_face(pts[ids], loose[rows[ids, :FACE_ROW_K]], cen, frm, coef, tol)
    np.testing.assert_array_equal(out[~unsure], ref[~unsure])
    got = _joined_on_both_backends(monkeypatch, pts, rows, loose, cen, frm, coef, tol)
    assert got["numba"][ids[at]] == ref[at] in (f0, dup)  # the reference's pick at the tie (argmin's first)


@needs_numba
@pytest.mark.parametrize("high", [50, 2_000_000])
def test_region_order_radix_path_is_the_stable_argsort(monkeypatch, high):
    """featdet.levers.faces._region_order on the numba backend from RADIX_MIN labels (the radix kernel's
    path, asserted taken): np.argsort(label, kind="stable") exactly, on labels >= -1 with many -1s and
    long runs of equal labels (a stable sort keeps each run in input order), few or many digits."""
    from featdet import _backend
    from featdet.kernels import sort
    from featdet.levers import faces

    rng = np.random.default_rng(high)
    runs = rng.integers(-1, high, 40_000)
    runs[rng.random(runs.size) < 0.3] = -1
    label = np.repeat(runs, rng.integers(1, 30, runs.size))
    label = np.concatenate([label, rng.integers(-1, high, 20_000), np.full(5_000, -1)])
    assert label.size >= sort.RADIX_MIN and label.min() == -1
    calls = []
    radix = sort._radix_argsort
    monkeypatch.setattr(sort, "_radix_argsort", lambda keys: calls.append(keys.size) or radix(keys))
    monkeypatch.setattr(_backend, "BACKEND", "numba")
    got = faces._region_order(label)
    assert calls == [label.size]
    np.testing.assert_array_equal(got, np.argsort(label, kind="stable"))
    monkeypatch.setattr(_backend, "BACKEND", "numpy")
    np.testing.assert_array_equal(faces._region_order(label), got)

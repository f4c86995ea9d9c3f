# Long file: the crease rules (two planes, three planes at a corner, the quadric, the support) share their plane fits, constants and one neighbour query; each keeps its reference beside it
"""Creases located by two planes: the band of a sharp edge measured from its line.

The saliency δ ranks points by how far their ball's centroid lies off their tangent
plane, and the cut on δ sets the width of every band at once. But δ beside a crease
depends on the crease's angle as much as on the distance to its line: a 90° crease's δ
stays above the cut further from its line than a 35° one's, so one cut makes the sharp
bands too wide and the shallow ones too narrow, and the points whose δ lies near the
cut are the ones the ranking is least sure of.

For those points (δ within a factor :data:`CREASE_WINDOW` of the cut) the geometry is
asked directly. A crease is two planes meeting along a line, so the point's
``crease_neighbours`` nearest neighbours (20 by default; :data:`CREASE_K` = 32 before the
sixth pass, when a patch that wide often held a third face near corners and close
creases) are split in two by their normals (two-means on
the unit normals); the neighbours whose normal lies within :data:`CREASE_PURITY` of
their group's mean are the faces' own points (those near the line have blended PCA
normals and are left out); a least-squares plane is fitted to each face. When both
faces hold at least :data:`CREASE_MIN_POINTS` points, are flat (RMS at most
:data:`CREASE_FLATNESS` spacings) and meet at :data:`CREASE_MIN_ANGLE` or more, the
point is on a crease when moreover every neighbour lies within :data:`CREASE_OFF_PLANE`
of one of the two planes (a third face, as the far side of a thin rib, does not): it is
a feature iff its distance to the planes' intersection line is at most ``crease_band``
spacings. Anywhere else (one curved surface, a corner of three planes, a crease
shallower than 30°) the cut decides, as without the rule.

:func:`two_plane_fit` is vectorised over points; :func:`two_plane_fit_reference` is the
plain per-point loop it is tested against. On the numba backend both tests run as
compiled kernels (featdet.kernels.creases), the NumPy code kept as their reference.

``crease_floor``: the window's lower end moves down to ``crease_floor`` × the cut for the points
whose two planes are a crease as a V of their angle is one: their :data:`CREASE_K` neighbours leave
their best quadric between half and twice the residual a V crease of the fitted angle leaves
(:func:`like_a_crease`; :data:`CREASE_V_RESIDUAL`, measured on sampled V creases, so the test is
calibrated by the geometry, not by a labelled set): less is a smooth bend read as two planes,
more a corner or a third face. Such a point is a feature iff within ``crease_band`` of the line:
a crease whose δ the ball underrates (detail 2-3 spacings apart cancels part of the centroid's
offset).

``crease_corners``: near a corner the two-plane test fails (a third face is in the patch) and the cut
decided; a window point with no two-plane fit is asked whether its :data:`CREASE_K` neighbours are
three flat faces (:func:`three_plane_fit`; the same two-means, purity and position refits, on three
groups). Where they are, each pair of faces meeting at 30 degrees or more whose line is present at the
point (both faces hold a neighbour within :data:`CORNER_PRESENCE` spacings of the line's foot: the
line of two faces extends past the corner, the edge does not) is an edge, and the point is a feature
iff within ``crease_band`` of one of them. On the numba backend a compiled kernel decides, with the
NumPy code's decisions wherever round-off could tip one (:func:`_three_plane_fit_numba`).

``smooth_residual``: a feature point whose neighbours lie on one smooth surface (their
best quadric height field leaves less than a 20° crease would, :func:`quadric_residuals`)
is no feature: the sharp-edge labels exclude smooth curvature, which δ and the cut
cannot tell from a crease (holes and fillets of a few spacings' radius).

``feature_support``: a sharp edge is a curve, so each of its points has other feature points
beside it along the line (~6 among its :data:`SUPPORT_K` nearest neighbours on a band one
point wide, ~3 at its end). A feature point with fewer than ``feature_support`` (3) is a blip of δ
on a smooth or thin-walled surface, alone or in a clump of two or three (:func:`supported_features`),
and no feature.
"""

from __future__ import annotations

import numpy as np

from .. import _backend
from ..neighbors import kernel_ids, knn


def _kernels():
    """The compiled kernels behind this module (imports Numba: numba backend only)."""
    from ..kernels import creases

    return creases


#: Neighbours of the quadric test of ``smooth_residual`` (the point itself included), and
#: the default size of the two-plane fit when ``crease_bands`` is not given one (the
#: detector passes ``crease_neighbours``, 20): a patch of about 3 spacings' radius.
CREASE_K = 32
#: Largest angle between a face point's normal and its group's mean normal.
CREASE_PURITY = np.radians(10.0)
#: Fewest points on each face.
CREASE_MIN_POINTS = 4
#: Largest RMS distance of a face's points to its plane, in spacings (flat faces of a
#: noise-free part: ~0; a face curved enough to matter, or a third face mixed in: more).
CREASE_FLATNESS = 0.15
#: Smallest RMS spread of a face's points across its widest direction but one, in spacings:
#: a face's own points span a strip ~2 spacings wide beside the line (RMS ~0.6); a few
#: points along a line leave the plane's tilt about it undetermined.
CREASE_MIN_WIDTH = 0.0
#: Largest distance of any neighbour to the nearer of the two planes, in spacings (three
#: times the faces' flatness: a third face, as the far side of a thin rib, lies further).
CREASE_OFF_PLANE = 0.45
#: Smallest angle between the two faces' normals for a crease (the dihedral rule of
#: sharp edges: the cadset truth and Fandisk's use 30°).
CREASE_MIN_ANGLE = 30.0
#: δ within [cut / CREASE_WINDOW, cut · CREASE_WINDOW] is decided by the two planes.
CREASE_WINDOW = 1.5
#: RMS residual of the best quadric through a V crease's CREASE_K neighbours, in spacings per
#: sin(θ/2) (θ the angle between its faces' normals): 0.19-0.23 for points within 0.6 spacings
#: of the line, 20-90 degrees (jittered grids; 0.21 × sin 15° = 0.054 h at 30°, as the
#: 0.047-0.068 h measured for smooth_residual).
CREASE_V_RESIDUAL = 0.21
#: A two-plane fit is a crease when its quadric residual is within this factor of a V's, either
#: way (``crease_floor``): below, a smooth bend; above, a corner or a third face.
CREASE_SHARPNESS = 2.0
#: Two-means iterations on the normals.
CREASE_ITERATIONS = 4
#: Refits of the two planes, each neighbour assigned to the plane it is nearer to.
CREASE_REFITS = 2
#: Neighbours (the point itself excluded) among which ``feature_support`` counts the other
#: features: the quadric's patch, ~3.2 spacings, so a band one point wide holds ~6 of them
#: (3 each way), its end ~3.
SUPPORT_K = CREASE_K
#: With ``crease_corners``: an intersection line of two of three faces is an edge at the point when
#: each face holds a neighbour within this many spacings of the line's foot (the point of the line
#: nearest to the point): one spacing, the distance between neighbouring samples.
CORNER_PRESENCE = 1.0
#: Rows fitted at once (memory: a few (rows, K, 3) arrays).
CREASE_CHUNK = 20_000


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-300)


def _weighted_plane(nb: np.ndarray, w: np.ndarray, scale: float):
    """Least-squares plane of the points ``nb`` (C, k, 3) with 0/1 weights ``w`` (C, k):
    unit normal (C, 3), centroid (C, 3), RMS distance (C,), the latter inf where the
    points are too close to a line for the plane to be known (:data:`CREASE_MIN_WIDTH`
    × ``scale``, the spacing)."""
    cnt = np.maximum(w.sum(axis=1), 1.0)
    c = np.einsum("ck,cki->ci", w, nb) / cnt[:, None]
    d = nb - c[:, None, :]
    cov = np.einsum("ck,cki,ckj->cij", w, d, d) / cnt[:, None, None]
    val, vec = np.linalg.eigh(cov)
    rms = np.sqrt(np.maximum(val[:, 0], 0.0))
    # Points along a line (a strip one point wide) leave the plane's tilt about it free.
    return vec[:, :, 0], c, np.where(val[:, 1] >= CREASE_MIN_WIDTH ** 2 * scale ** 2, rms, np.inf)


def _line_foot(n1, c1, n2, c2):
    """The point of the intersection line of planes (n1, c1), (n2, c2) nearest to the origin (C, 3)
    and whether the planes meet (C,) (not parallel)."""
    u = np.cross(n1, n2)
    norm = np.linalg.norm(u, axis=1)
    ok = norm > 1e-6
    u = u / np.where(ok, norm, 1.0)[:, None]
    a = np.stack([n1, n2, u], axis=1)
    b = np.stack([np.einsum("ci,ci->c", n1, c1), np.einsum("ci,ci->c", n2, c2), np.zeros(len(n1))], axis=1)
    x0 = np.zeros_like(n1)
    if ok.any():
        x0[ok] = np.linalg.solve(a[ok], b[ok][:, :, None])[:, :, 0]
    return x0, ok


def _line_distance(n1, c1, n2, c2):
    """Distance of the origin to the intersection line of the planes (n1, c1), (n2, c2),
    each (C, 3); inf where the planes are (nearly) parallel."""
    x0, ok = _line_foot(n1, c1, n2, c2)
    return np.where(ok, np.linalg.norm(x0, axis=1), np.inf)


def two_plane_fit(points: np.ndarray, normals: np.ndarray, rows: np.ndarray, knn_rows: np.ndarray,
                  spacing: float):
    """For each row: is its neighbourhood two flat faces, their angle and the row's
    distance to their intersection line.

    Parameters
    ----------
    points, normals : ndarray, shape (N, 3)
        Points and their (oriented, unit) normals.
    rows : ndarray of int, shape (M,)
    knn_rows : ndarray of int, shape (M, K)
        The nearest neighbours of each row (itself first).
    spacing : float
        The spacing unit h.

    Returns
    -------
    crease : ndarray of bool, shape (M,)
        Two faces of at least CREASE_MIN_POINTS points each, flat to CREASE_FLATNESS h,
        meeting at CREASE_MIN_ANGLE degrees or more.
    angle : ndarray, shape (M,)
        Angle between the faces' normals, in degrees (meaningful where ``crease``).
    distance : ndarray, shape (M,)
        Distance of the row's point to the faces' intersection line (a length).
    """
    rows = np.asarray(rows, dtype=np.int64)
    m = rows.size
    if _backend.use_numba() and m:  # compiled kernel; _two_plane_fit_numpy is the reference
        crease = np.zeros(m, dtype=bool)
        angle = np.zeros(m)
        distance = np.full(m, np.inf)
        cos_pure = np.cos(CREASE_PURITY)
        unsure = np.zeros(m, dtype=bool)
        _kernels().two_plane_rows(np.ascontiguousarray(points, dtype=np.float64),
                                  np.ascontiguousarray(normals, dtype=np.float64), rows, kernel_ids(knn_rows),
                                  float(spacing), float(cos_pure), CREASE_ITERATIONS, CREASE_REFITS,
                                  CREASE_MIN_POINTS, CREASE_FLATNESS, CREASE_OFF_PLANE, CREASE_MIN_ANGLE,
                                  CREASE_MIN_WIDTH, crease, angle, distance, unsure)
        # Rows with a plane undetermined beyond round-off (one or two points on a face):
        # the reference's LAPACK picks its plane, so that both backends label alike.
        redo = np.flatnonzero(unsure)
        if redo.size:
            crease[redo], angle[redo], distance[redo] = _two_plane_fit_numpy(points, normals, rows[redo],
                                                                             knn_rows[redo], spacing)
        return crease, angle, distance
    return _two_plane_fit_numpy(points, normals, rows, knn_rows, spacing)


def _two_plane_fit_numpy(points, normals, rows, knn_rows, spacing):
    """:func:`two_plane_fit` vectorised in NumPy (the reference of the kernel)."""
    m = rows.size
    crease = np.zeros(m, dtype=bool)
    angle = np.zeros(m)
    distance = np.full(m, np.inf)
    for s in range(0, m, CREASE_CHUNK):
        r = rows[s : s + CREASE_CHUNK]
        idx = knn_rows[s : s + CREASE_CHUNK]
        nb = points[idx] - points[r][:, None, :]
        nn = normals[idx]
        planes, fitted, _, off = _planes_by_normals(nb, nn, _normal_seeds(nn, normals[r], 2), spacing)
        (n1, c1, rms1), (n2, c2, rms2) = planes
        ang = np.degrees(np.arccos(np.clip(np.abs(np.einsum("ci,ci->c", n1, n2)), 0.0, 1.0)))
        # Every neighbour lies on one of the two planes (a third face, as a rib's far side,
        # or a curved face does not): its distance to the nearer is at most CREASE_OFF_PLANE.
        # The faces' sizes are those the final planes were fitted to.
        ok = ((off.max(axis=1) <= CREASE_OFF_PLANE * spacing) & ((fitted == 0).sum(axis=1) >= CREASE_MIN_POINTS)
              & ((fitted == 1).sum(axis=1) >= CREASE_MIN_POINTS)
              & (rms1 <= CREASE_FLATNESS * spacing) & (rms2 <= CREASE_FLATNESS * spacing)
              & (ang >= CREASE_MIN_ANGLE))
        crease[s : s + CREASE_CHUNK] = ok
        angle[s : s + CREASE_CHUNK] = ang
        distance[s : s + CREASE_CHUNK] = _line_distance(n1, c1, n2, c2)
    return crease, angle, distance


def two_plane_fit_reference(points, normals, rows, knn_rows, spacing):
    """:func:`two_plane_fit`, one point at a time with plain loops (the test reference)."""
    cos_pure = float(np.cos(CREASE_PURITY))
    out = []
    for i, idx in zip(rows, knn_rows):
        nb = points[idx] - points[i]
        nn = normals[idx]
        a = nn[int(np.argmin(nn @ normals[i]))]
        b = nn[int(np.argmin(nn @ a))]
        for _ in range(CREASE_ITERATIONS):
            in_a = nn @ a >= nn @ b
            a, b = _unit(nn[in_a].sum(axis=0)), _unit(nn[~in_a].sum(axis=0))
        def plane(keep):
            pts = nb[keep] if keep.any() else np.zeros((1, 3))
            c = pts.mean(axis=0)
            val, vec = np.linalg.eigh((pts - c).T @ (pts - c) / len(pts))
            rms = float(np.sqrt(max(val[0], 0.0))) if val[1] >= (CREASE_MIN_WIDTH * spacing) ** 2 else np.inf
            return int(keep.sum()), vec[:, 0], c, rms

        da, db = nn @ a, nn @ b
        keep_a, keep_b = (da >= cos_pure) & (da >= db), (db >= cos_pure) & (db > da)
        (k1, n1, c1, r1), (k2, n2, c2, r2) = plane(keep_a), plane(keep_b)
        for _ in range(CREASE_REFITS):
            near_a = np.abs((nb - c1) @ n1) <= np.abs((nb - c2) @ n2)
            (k1, n1, c1, r1), (k2, n2, c2, r2) = plane(near_a), plane(~near_a)
        ang = float(np.degrees(np.arccos(min(abs(float(n1 @ n2)), 1.0))))
        u = np.cross(n1, n2)
        if np.linalg.norm(u) > 1e-6:
            u = u / np.linalg.norm(u)
            x0 = np.linalg.solve(np.array([n1, n2, u]), np.array([n1 @ c1, n2 @ c2, 0.0]))
            dist = float(np.linalg.norm(x0))
        else:
            dist = np.inf
        off = max(min(abs(float((q - c1) @ n1)), abs(float((q - c2) @ n2))) for q in nb)
        ok = (off <= CREASE_OFF_PLANE * spacing and k1 >= CREASE_MIN_POINTS and k2 >= CREASE_MIN_POINTS
              and r1 <= CREASE_FLATNESS * spacing
              and r2 <= CREASE_FLATNESS * spacing and ang >= CREASE_MIN_ANGLE)
        out.append((ok, ang, dist))
    crease, angle, distance = (np.array(v) for v in zip(*out)) if out else (np.zeros(0, bool), np.zeros(0),
                                                                              np.zeros(0))
    return crease.astype(bool), angle.astype(float), distance.astype(float)


def _normal_seeds(nn, normal, count):
    """Seeds of the k-means of the normals ``nn`` (C, K, 3) of rows whose own normal is ``normal``
    (C, 3): the neighbour normal furthest from the point's, the one furthest from it and, for
    ``count`` 3, the one furthest from both. A list of ``count`` (C, 3)."""
    sel = np.arange(nn.shape[0])
    a = nn[sel, np.einsum("cki,ci->ck", nn, normal).argmin(axis=1)]
    da = np.einsum("cki,ci->ck", nn, a)
    b = nn[sel, da.argmin(axis=1)]
    if count == 2:
        return [a, b]
    return [a, b, nn[sel, np.maximum(da, np.einsum("cki,ci->ck", nn, b)).argmin(axis=1)]]


def _planes_by_normals(nb, nn, seeds, spacing):
    """Faces of the neighbourhoods ``nb`` (C, K, 3; relative positions) with normals ``nn`` (C, K, 3):
    k-means of the unit normals from ``seeds`` (list of (C, 3)), a plane fitted to each group's
    pure points (normal within :data:`CREASE_PURITY` of the group's), then :data:`CREASE_REFITS`
    reassignments of every neighbour to the plane it lies nearer to.

    Returns the planes (a list of (normal, centroid, rms)), the face each neighbour was in when
    the planes were last fitted (C, K; -1: left out as impure), the plane each neighbour lies
    nearest to (C, K) and its distance to that plane (C, K)."""
    seeds = list(seeds)
    for _ in range(CREASE_ITERATIONS):
        g = np.stack([np.einsum("cki,ci->ck", nn, m) for m in seeds], -1).argmax(-1)
        seeds = [_unit(np.einsum("ck,cki->ci", (g == j).astype(np.float64), nn)) for j in range(len(seeds))]
    d = np.stack([np.einsum("cki,ci->ck", nn, m) for m in seeds], -1)
    g, pure = d.argmax(-1), d.max(-1) >= np.cos(CREASE_PURITY)
    fitted = np.where(pure, g, -1)
    planes = [_weighted_plane(nb, (fitted == j).astype(np.float64), spacing) for j in range(len(seeds))]
    for refit in range(CREASE_REFITS + 1):  # the last pass only reads the final planes' distances
        dist = np.stack([np.abs(np.einsum("cki,ci->ck", nb - c[:, None, :], n)) for n, c, _ in planes], -1)
        g = dist.argmin(-1)
        if refit < CREASE_REFITS:
            fitted = g
            planes = [_weighted_plane(nb, (g == j).astype(np.float64), spacing) for j in range(len(seeds))]
    return planes, fitted, g, dist.min(-1)


def three_plane_fit(points: np.ndarray, normals: np.ndarray, rows: np.ndarray, knn_rows: np.ndarray,
                    spacing: float, band: float):
    """For each row: are its neighbours three flat faces (a corner), and is it within ``band`` of
    one of their edges (``crease_corners``).

    Parameters
    ----------
    points, normals : ndarray, shape (N, 3)
        Points and their (oriented, unit) normals.
    rows : ndarray of int, shape (M,)
    knn_rows : ndarray of int, shape (M, K)
        The nearest neighbours of each row (itself first).
    spacing, band : float
        The spacing unit h and the band's half-width (a length).

    Returns
    -------
    corner : ndarray of bool, shape (M,)
        Three faces of at least CREASE_MIN_POINTS points, each flat to CREASE_FLATNESS h, every
        neighbour within CREASE_OFF_PLANE h of one, and at least one edge present: two of the faces
        meeting at CREASE_MIN_ANGLE degrees or more, each with a neighbour within CORNER_PRESENCE h
        of their line's foot.
    near : ndarray of bool, shape (M,)
        The row's point lies within ``band`` of such an edge.
    """
    rows = np.asarray(rows, dtype=np.int64)
    m = rows.size
    if _backend.use_numba() and m:  # compiled kernel; _three_plane_fit_numpy is the reference
        return _three_plane_fit_numba(points, normals, rows, knn_rows, spacing, band)
    return _three_plane_fit_numpy(points, normals, rows, knn_rows, spacing, band)


def _three_plane_fit_numba(points, normals, rows, knn_rows, spacing, band):
    """:func:`three_plane_fit` by the compiled kernel, with the reference's decisions where it
    is unsure (so both backends label alike)."""
    kern = _kernels()
    points = np.ascontiguousarray(points, dtype=np.float64)
    normals = np.ascontiguousarray(normals, dtype=np.float64)
    ids = kernel_ids(knn_rows)
    m = rows.size
    corner, near, status = np.zeros(m, dtype=bool), np.zeros(m, dtype=bool), np.ones(m, dtype=np.int8)
    todo = np.arange(m)
    known = np.zeros((m, 0, kern.KNOWN_WIDTH))  # no plane from LAPACK yet
    nknown = np.zeros(m, dtype=np.int64)
    while todo.size:
        c, n, st, need = (np.zeros(todo.size, dtype=bool), np.zeros(todo.size, dtype=bool),
                          np.ones(todo.size, dtype=np.int8), np.zeros((todo.size, 6)))
        # (later rounds hold a few rows: on one thread, without a parallel launch)
        run = kern.three_plane_rows if todo.size == m else kern.three_plane_rows_serial
        run(points, normals, rows[todo], ids[todo] if todo.size < m else ids, float(spacing),
            float(band), float(np.cos(CREASE_PURITY)), CREASE_ITERATIONS, CREASE_REFITS, CREASE_MIN_POINTS,
            CREASE_FLATNESS, CREASE_OFF_PLANE, CREASE_MIN_ANGLE, CREASE_MIN_WIDTH, CORNER_PRESENCE, known, nknown,
            c, n, st, need)
        corner[todo], near[todo], status[todo] = c, n, st
        # A face of two points: its plane is LAPACK's choice in the reference; ask LAPACK for it
        # (the covariance is the reference's bit for bit) and run the row again.
        ask = np.flatnonzero((st == 2) & (nknown < kern.KNOWN_SLOTS))
        status[todo[(st == 2) & (nknown >= kern.KNOWN_SLOTS)]] = 1
        if ask.size == 0:
            break
        if known.shape[1] == 0:
            known = np.zeros((todo.size, kern.KNOWN_SLOTS, kern.KNOWN_WIDTH))
        cov = need[ask][:, [0, 1, 2, 1, 3, 4, 2, 4, 5]].reshape(-1, 3, 3)
        val, vec = np.linalg.eigh(cov)
        known[ask, nknown[ask]] = np.concatenate([need[ask], vec[:, :, 0], val[:, :2]], axis=1)
        nknown[ask] += 1
        todo, known, nknown = todo[ask], known[ask], nknown[ask]
    redo = np.flatnonzero(status == 1)
    if redo.size:
        corner[redo], near[redo] = _three_plane_fit_numpy(points, normals, rows[redo], knn_rows[redo], spacing, band)
    return corner, near


def _three_plane_fit_numpy(points, normals, rows, knn_rows, spacing, band):
    """:func:`three_plane_fit` vectorised in NumPy (the reference of the kernel)."""
    m = rows.size
    corner, near = np.zeros(m, dtype=bool), np.zeros(m, dtype=bool)
    for s in range(0, m, CREASE_CHUNK):
        r, idx = rows[s : s + CREASE_CHUNK], knn_rows[s : s + CREASE_CHUNK]
        nb, nn = points[idx] - points[r][:, None, :], normals[idx]
        planes, _, g, off = _planes_by_normals(nb, nn, _normal_seeds(nn, normals[r], 3), spacing)
        ok = (off.max(axis=1) <= CREASE_OFF_PLANE * spacing)
        for j, (_, _, rms) in enumerate(planes):
            ok &= ((g == j).sum(axis=1) >= CREASE_MIN_POINTS) & (rms <= CREASE_FLATNESS * spacing)
        edge, close = np.zeros(r.size, dtype=bool), np.zeros(r.size, dtype=bool)
        for i, j in ((0, 1), (0, 2), (1, 2)):
            (n1, c1, _), (n2, c2, _) = planes[i], planes[j]
            ang = np.degrees(np.arccos(np.clip(np.abs(np.einsum("ci,ci->c", n1, n2)), 0.0, 1.0)))
            x0, meet = _line_foot(n1, c1, n2, c2)
            dd = np.linalg.norm(nb - x0[:, None, :], axis=-1)
            on_i = np.where(g == i, dd, np.inf).min(axis=1) <= CORNER_PRESENCE * spacing
            on_j = np.where(g == j, dd, np.inf).min(axis=1) <= CORNER_PRESENCE * spacing
            present = meet & (ang >= CREASE_MIN_ANGLE) & on_i & on_j
            edge |= present
            close |= present & (np.linalg.norm(x0, axis=1) <= band)
        corner[s : s + CREASE_CHUNK] = ok & edge
        near[s : s + CREASE_CHUNK] = ok & close
    return corner, near


def three_plane_fit_reference(points, normals, rows, knn_rows, spacing, band):
    """:func:`three_plane_fit`, one point at a time with plain loops (the test reference)."""
    cos_pure = float(np.cos(CREASE_PURITY))
    corner, near = np.zeros(len(rows), dtype=bool), np.zeros(len(rows), dtype=bool)

    def plane(pts):
        pts = pts if len(pts) else np.zeros((1, 3))
        c = pts.mean(axis=0)
        val, vec = np.linalg.eigh((pts - c).T @ (pts - c) / len(pts))
        rms = float(np.sqrt(max(val[0], 0.0))) if val[1] >= (CREASE_MIN_WIDTH * spacing) ** 2 else np.inf
        return vec[:, 0], c, rms

    for t, (i, idx) in enumerate(zip(rows, knn_rows)):
        nb, nn = points[idx] - points[i], normals[idx]
        a = nn[int(np.argmin(nn @ normals[i]))]
        b = nn[int(np.argmin(nn @ a))]
        c = nn[int(np.argmin(np.maximum(nn @ a, nn @ b)))]
        seeds = [a, b, c]
        for _ in range(CREASE_ITERATIONS):
            g = np.argmax(np.stack([nn @ q for q in seeds], -1), axis=-1)
            seeds = [_unit(nn[g == j].sum(axis=0)) for j in range(3)]
        d = np.stack([nn @ q for q in seeds], -1)
        g, pure = np.argmax(d, axis=-1), d.max(axis=-1) >= cos_pure
        planes = [plane(nb[(g == j) & pure]) for j in range(3)]
        for _ in range(CREASE_REFITS):
            g = np.argmin(np.stack([np.abs((nb - c) @ n) for n, c, _ in planes], -1), axis=-1)
            planes = [plane(nb[g == j]) for j in range(3)]
        dist = np.stack([np.abs((nb - c) @ n) for n, c, _ in planes], -1)
        g = np.argmin(dist, axis=-1)
        ok = dist.min(axis=-1).max() <= CREASE_OFF_PLANE * spacing and all(
            (g == j).sum() >= CREASE_MIN_POINTS and planes[j][2] <= CREASE_FLATNESS * spacing for j in range(3))
        edge = close = False
        for p, q in ((0, 1), (0, 2), (1, 2)):
            (n1, c1, _), (n2, c2, _) = planes[p], planes[q]
            u = np.cross(n1, n2)
            ang = float(np.degrees(np.arccos(min(abs(float(n1 @ n2)), 1.0))))
            if np.linalg.norm(u) <= 1e-6 or ang < CREASE_MIN_ANGLE:
                continue
            x0 = np.linalg.solve(np.array([n1, n2, u / np.linalg.norm(u)]), np.array([n1 @ c1, n2 @ c2, 0.0]))
            dd = np.linalg.norm(nb - x0, axis=1)
            if dd[g == p].min(initial=np.inf) <= CORNER_PRESENCE * spacing and \
                    dd[g == q].min(initial=np.inf) <= CORNER_PRESENCE * spacing:
                edge = True
                close = close or float(np.linalg.norm(x0)) <= band
        corner[t], near[t] = ok and edge, ok and close
    return corner, near


def ambiguous_rows(delta: np.ndarray, cut: float, floor: float = 0.0) -> np.ndarray:
    """Points whose δ lies within a factor :data:`CREASE_WINDOW` of the cut (and above
    ``floor``), indices (M,)."""
    lo = max(cut / CREASE_WINDOW, floor)
    return np.flatnonzero((delta > lo) & (delta < cut * CREASE_WINDOW))


def low_rows(delta: np.ndarray, cut: float, low: float, floor: float = 0.0) -> np.ndarray:
    """Points below the window whose δ is above ``low`` × the cut (and ``floor``), indices (M,);
    none when ``low`` is 0."""
    if low <= 0:
        return np.zeros(0, np.int64)
    return np.flatnonzero((delta > max(low * cut, floor)) & (delta <= cut / CREASE_WINDOW))


def like_a_crease(residual: np.ndarray, angle: np.ndarray, spacing: float, smooth: float = 0.0) -> np.ndarray:
    """Whether two planes meeting at ``angle`` degrees (M,) are a crease as a V of that angle is:
    the quadric residual (M,) of their neighbours lies within a factor :data:`CREASE_SHARPNESS`
    of what a V leaves (:data:`CREASE_V_RESIDUAL` × sin(θ/2) spacings), and above ``smooth``
    (a length). A smooth bend (a fillet, a tessellated hole) that a patch reads as two planes
    fits one quadric far better than a crease of its angle; a corner or a third face far worse."""
    v = CREASE_V_RESIDUAL * np.sin(np.radians(angle) / 2.0) * spacing
    return (residual > np.maximum(v / CREASE_SHARPNESS, smooth)) & (residual <= v * CREASE_SHARPNESS)


def crease_labels(feature: np.ndarray, rows: np.ndarray, crease: np.ndarray, distance: np.ndarray,
                  band: float) -> np.ndarray:
    """``feature`` (N,) with each of ``rows`` that is on a crease set to whether it lies
    within ``band`` (a length) of the crease's line."""
    out = feature.copy()
    on = rows[crease]
    out[on] = distance[crease] <= band
    return out


def quadric_residuals(points: np.ndarray, rows: np.ndarray, knn_rows: np.ndarray) -> np.ndarray:
    """RMS distance of each row's neighbours to their least-squares quadric height field
    ``w = a + b u + c v + d u² + e uv + f v²`` in the patch's PCA frame, shape (M,).

    A smooth surface (a plane, a cylinder, a fillet wider than the patch) leaves ~0; a
    crease does not: the best quadric through a V of normals 20° apart leaves 0.031–0.045
    spacings on 32 evenly spaced neighbours, of 30° 0.047–0.068 (measured on jittered
    grids; the more the further the line is from the point).
    """
    rows = np.ascontiguousarray(rows, dtype=np.int64)  # strided rows would compile a kernel of their own
    if _backend.use_numba() and rows.size:  # compiled kernel; _quadric_residuals_numpy is the reference
        out = np.empty(rows.size)
        unsure = np.zeros(rows.size, dtype=bool)
        _kernels().quadric_rows(np.ascontiguousarray(points, dtype=np.float64), rows, kernel_ids(knn_rows), out, unsure)
        redo = np.flatnonzero(unsure)  # the patch's normal undetermined: as the reference
        if redo.size:
            out[redo] = _quadric_residuals_numpy(points, rows[redo], knn_rows[redo])
        return out
    return _quadric_residuals_numpy(points, rows, knn_rows)


def _quadric_residuals_numpy(points, rows, knn_rows):
    """:func:`quadric_residuals` vectorised in NumPy (the reference of the kernel)."""
    out = np.empty(rows.size)
    for s in range(0, rows.size, CREASE_CHUNK):
        nb = points[knn_rows[s : s + CREASE_CHUNK]] - points[rows[s : s + CREASE_CHUNK]][:, None, :]
        d = nb - nb.mean(axis=1, keepdims=True)
        frame = np.linalg.eigh(np.einsum("cki,ckj->cij", d, d))[1]
        u, v, w = (np.einsum("cki,ci->ck", nb, frame[:, :, j]) for j in (2, 1, 0))
        a = np.stack([np.ones_like(u), u, v, u * u, u * v, v * v], axis=-1)
        ata = np.einsum("ckp,ckq->cpq", a, a)
        scale = np.trace(ata, axis1=1, axis2=2)[:, None, None] * 1e-12 + 1e-300
        coef = np.linalg.solve(ata + scale * np.eye(6), np.einsum("ckp,ck->cp", a, w)[:, :, None])[:, :, 0]
        out[s : s + CREASE_CHUNK] = np.sqrt(((w - np.einsum("ckp,cp->ck", a, coef)) ** 2).mean(axis=1))
    return out


def quadric_residuals_reference(points, rows, knn_rows):
    """:func:`quadric_residuals`, one point at a time (``np.linalg.lstsq``; the test reference)."""
    out = []
    for i, idx in zip(rows, knn_rows):
        nb = points[idx] - points[i]
        d = nb - nb.mean(axis=0)
        frame = np.linalg.eigh(d.T @ d)[1]
        u, v, w = nb @ frame[:, 2], nb @ frame[:, 1], nb @ frame[:, 0]
        a = np.stack([np.ones_like(u), u, v, u * u, u * v, v * v], axis=-1)
        coef = np.linalg.lstsq(a, w, rcond=None)[0]
        out.append(float(np.sqrt(np.mean((w - a @ coef) ** 2))))
    return np.array(out)


def crease_bands(points: np.ndarray, normals: np.ndarray, delta: np.ndarray, feature: np.ndarray, *,
                 cut: float, band: float, spacing: float, floor: float = 0.0, smooth: float = 0.0,
                 tree=None, neighbours: int = CREASE_K, low: float = 0.0, corners: bool = False) -> np.ndarray:
    """The labels ``feature`` (N,) with the points near the cut re-decided by the two planes.

    Parameters
    ----------
    points, normals : ndarray, shape (N, 3)
    delta : ndarray, shape (N,)
        The saliency the cut was applied to.
    feature : ndarray of bool, shape (N,)
    cut, band, spacing, floor : float
        The saliency cut, the band's half-width (0: no two-plane test), the spacing unit h
        and the saliency floor (``min_saliency``), all lengths.
    smooth : float
        ``smooth_residual`` (a length): a feature whose CREASE_K neighbours lie within this
        RMS of one quadric height field is on a smooth surface and is no feature (0: off).
    tree : cKDTree, optional
        Of ``points`` (built when needed if not given).
    neighbours : int
        ``crease_neighbours``: the two faces are fitted to this many nearest neighbours (the
        point included); the quadric of ``smooth`` always reads CREASE_K.
    low : float
        ``crease_floor``: the points with δ in (``low`` × cut, cut / CREASE_WINDOW] are
        features when their two planes are a crease as a V of their angle is
        (:func:`like_a_crease`) and they lie within ``band`` of its line (0: off).
    corners : bool
        ``crease_corners``: a window point with no two-plane fit whose CREASE_K neighbours are three
        flat faces (:func:`three_plane_fit`) is a feature iff within ``band`` of one of their edges.
    """

    below = low_rows(delta, cut, low, floor) if band > 0 else np.zeros(0, np.int64)
    corners = corners and band > 0
    k = max(CREASE_K if (smooth > 0 or below.size or corners) else 0, neighbours if band > 0 else 0)
    if points.shape[0] < max(k, CREASE_K):
        return feature
    window = ambiguous_rows(delta, cut, floor) if band > 0 else np.zeros(0, np.int64)
    rows = np.union1d(window, np.flatnonzero(feature)) if smooth > 0 else window
    rows = np.union1d(rows, below)
    if rows.size == 0:
        return feature
    nbrs = knn(points, k, tree, rows=rows)  # one query serves both tests (sorted by distance)
    out = feature
    if window.size:
        at = np.searchsorted(rows, window)
        crease, _, distance = two_plane_fit(points, normals, window, np.ascontiguousarray(nbrs[at, :neighbours]),
                                            spacing)
        out = crease_labels(out, window, crease, distance, band)
        if corners and not crease.all():
            rest = np.flatnonzero(~crease)
            corner, near = three_plane_fit(points, normals, window[rest], nbrs[at[rest], :CREASE_K], spacing, band)
            out[window[rest][corner]] = near[corner]  # out: crease_labels' own copy
    if below.size:
        at = np.searchsorted(rows, below)
        crease, angle, distance = two_plane_fit(points, normals, below, np.ascontiguousarray(nbrs[at, :neighbours]),
                                                spacing)
        near = np.flatnonzero(crease & (distance <= band))
        if near.size:
            sharp = like_a_crease(quadric_residuals(points, below[near], nbrs[at[near], :CREASE_K]),
                                  angle[near], spacing, smooth)
            out = out.copy()
            out[below[near][sharp]] = True
    if smooth > 0:
        cand = np.flatnonzero(out[rows])
        if cand.size:
            flat = quadric_residuals(points, rows[cand], nbrs[cand, :CREASE_K]) <= smooth
            out = out.copy()
            out[rows[cand][flat]] = False
    return out


def supported_features(points: np.ndarray, feature: np.ndarray, support: int, tree=None) -> np.ndarray:
    """``feature`` (N,) without the points that have fewer than ``support`` other features among
    their :data:`SUPPORT_K` nearest neighbours (``feature_support``; 0: unchanged).

    One pass, every point counted against the labels as given (a point removed here still
    counts for its neighbours). ``tree``: of ``points`` (built when needed on the NumPy backend).
    """
    if support <= 0 or points.shape[0] <= SUPPORT_K:
        return feature
    rows = np.flatnonzero(feature)
    if rows.size == 0:
        return feature
    # SUPPORT_K + 1 nearest: the point itself and SUPPORT_K others (a duplicate of the point
    # may stand first; the point itself is what is left out, by id).
    nbrs = knn(points, SUPPORT_K + 1, tree, rows=rows)
    others = feature[nbrs] & (nbrs != rows[:, None])
    count = others.sum(axis=1) - np.where((nbrs == rows[:, None]).any(axis=1), 0, others[:, -1])
    out = feature.copy()
    out[rows[count < support]] = False
    return out


def supported_features_reference(points, feature, support):
    """:func:`supported_features`, one point at a time with a plain distance sort (the test
    reference)."""
    out = feature.copy()
    if support <= 0 or points.shape[0] <= SUPPORT_K:
        return out
    for i in np.flatnonzero(feature):
        d = np.linalg.norm(points - points[i], axis=1)
        d[i] = -1.0  # the point itself first, whatever its duplicates
        others = np.argsort(d, kind="stable")[1 : SUPPORT_K + 1]
        if int(feature[others].sum()) < support:
            out[i] = False
    return out

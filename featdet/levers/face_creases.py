"""Creases read off the faces of a noise-free cloud: the band of an edge from the line where two
whole faces meet (``crease_faces``).

The local crease tests (:mod:`featdet.levers.creases`) fit two or three planes to a point's 20-32
nearest neighbours; near a corner, a small boss or pocket that patch holds four faces or too few
points of each, and the cut decides (docs/method.md, ninth pass: the misses are where edges meet).
A noise-free CAD cloud is its faces, sampled exactly, so they can be grown over the whole cloud
instead (:func:`noise_free_faces`, the regions and quadric faces of :mod:`featdet.levers.faces`):

1. **Regions** over the 17-NN rows (:func:`featdet.levers.faces.grow_regions`): a neighbour joins
   when its height over the region's plane is at most :data:`FACE_HEIGHT` spacings (the crease
   test's flatness, ``CREASE_FLATNESS``); no normal test: with no noise a point a distance d past a
   crease of angle θ lies d·sin θ off the plane, so the height alone stops a region at the line
   (within ~0.3 spacings at 30°), and the blended PCA normals of the strips along edges would keep
   them, and every face narrower than a normal's patch, out of every region.
2. **Faces**: each region of at least :data:`FACE_MIN_POINTS` points gets the quadric height field of
   :func:`featdet.levers.faces.face_planes`, accepted when its residual RMS is at most what a 30°
   V crease leaves (``CREASE_V_RESIDUAL`` × sin 15° spacings, :data:`FACE_RESIDUAL`): a smooth face
   (a plane, a cylinder's strip) passes, a region over a crease would not.
3. **Joins**: a point of no face (a region too small or too curved) joins the face, among those of
   its row's points, whose surface it lies nearest, within :data:`FACE_RESIDUAL` spacings (twice:
   the strips along edges are two or three points deep).

:func:`featdet.levers.facelines.face_line_distance` is the geometric core: for each query point whose :data:`FACE_K` nearest
neighbours all lie on faces, every pair of the row's faces is intersected near the point (their
tangent planes at the point's feet on the two surfaces, refitted twice at the line's foot: exact for
planes) and is an edge at the point when the two surfaces' normals there meet at ≥ 30° (the dihedral
rule of sharp edges) and both faces hold a row point within ``FACE_PRESENCE`` spacings of the
line's foot (the line of two faces runs on past a corner, the edge does not). The point's distance
is that to its nearest edge (:func:`face_line_codes`: a code a point, what does not depend on the cut).
:func:`face_line_rule` then labels: a window point (δ within a factor
1.5 of the cut) with an edge is a feature iff within the band of it; any point within the band of an
edge is one. Fillets (faces meeting at < 30°: the normals turn continuously) and flat faces get no
label from it.

With ``crease_faces_smooth`` (:func:`smooth_rows`), a point whose :data:`FACE_K` nearest neighbours
all lie on faces, two or more, every pair of which meets at < 30° near the point (or not at all), is no
feature whatever its δ: the faces see the whole patch and no sharp edge in it, the dihedral rule's
answer (a fillet, a tessellated curved face's sub-30° facets).
"""

from __future__ import annotations

import numpy as np

from .. import _backend
from ..neighbors import knn
from ..normals import covariance_normals
from .creases import CREASE_FLATNESS, CREASE_MIN_ANGLE, CREASE_V_RESIDUAL
from .facelines import (FACE_PRESENCE, LINE_REFITS, _pair_lines, coordinate_scale, face_line_distance, row_faces,
                        surface_feet)
from .faces import (FACE_SIGN, FIT_TIE_REL, _int_rows, _kernels as _face_kernels, face_planes, flatness_order,
                    grow_regions, nearest_row_face)

#: Neighbours of the rows the regions grow over (the point itself included): the face
#: projection's rows (:mod:`featdet.levers.faces`).
FACE_ROW_K = 17
#: Neighbours (the point itself included) that must all lie on faces, and among which the two faces
#: of an edge are looked for: the quadric test's patch, ``CREASE_K``.
FACE_K = 32
#: Largest height of a region's point over the region's plane, in spacings.
FACE_HEIGHT = CREASE_FLATNESS
#: Largest residual RMS of a face's quadric, in spacings: what the best quadric through a 30° V crease
#: leaves (0.054); also the farthest a point of no face may lie from the face it joins.
FACE_RESIDUAL = CREASE_V_RESIDUAL * np.sin(np.radians(CREASE_MIN_ANGLE / 2.0))
#: Fewest points of a face: more than the quadric's six coefficients (6 points: cadset clean's
#: tuning fold +0.001, within the optimum's flatness; docs/method.md, eleventh pass).
FACE_MIN_POINTS = 8
#: Neighbours (the point itself included) of a loose point's normal among the loose points
#: (:func:`narrow_faces`): the fewest that fit a plane robustly on a strip one or two points wide.
NARROW_NORMAL_K = 8
#: Query points handled at once (memory: a few (chunk, FACE_K, 3) arrays).
FACE_CHUNK = 50_000


def noise_free_faces(points: np.ndarray, normals: np.ndarray, rows: np.ndarray, spacing: float,
                     width: int | None = None, *, extent: float | None = None):
    """The faces of a noise-free cloud: regions grown by height, quadric height fields, joins.

    Parameters
    ----------
    points, normals : ndarray, shape (N, 3)
        Normals unit length (they order the seeds only: the flattest first).
    rows : ndarray of int, shape (N, k)
        kNN rows (the point itself first), k = :data:`FACE_ROW_K` in the detector.
    spacing : float
        The spacing unit h.
    width : int, optional
        The columns of ``rows`` read (default all; the detector: the 17 nearest of 32-NN rows).
    extent : float, optional
        The largest |coordinate| of ``points`` (the joins' round-off margin; default: computed).

    Returns
    -------
    face : ndarray of int64, shape (N,)
        The point's face (index into the arrays below), -1 for none.
    centroids : ndarray, shape (F, 3)
    frames : ndarray, shape (F, 3, 3)
        Rows u, v, n of each face's frame.
    coefs : ndarray, shape (F, 6)
        The quadric height field h = a u² + b uv + c v² + d u + e v + f over the frame.
    """
    height, tol = FACE_HEIGHT * spacing, FACE_RESIDUAL * spacing
    width = rows.shape[1] if width is None else width
    # Seeds tie by position: the tiled run numbers the points otherwise (tiled labels = untiled).
    order = flatness_order(normals, rows, points, width)
    label = grow_regions(points, normals, rows, order, height, 0.0, width)
    del order
    face, cen, frm, coef, _ = face_planes(points, label, height, tol, FACE_MIN_POINTS, FACE_SIGN)
    _join_loose(points, rows, face, cen, frm, coef, tol, width, extent)
    return face, cen, frm, coef


def narrow_faces(points: np.ndarray, rows: np.ndarray, spacing: float, face: np.ndarray, centroids: np.ndarray,
                 frames: np.ndarray, coefs: np.ndarray, width: int | None = None, certify=None, *,
                 extent: float | None = None):
    """``crease_faces_narrow``: the faces among the points no face took (:func:`noise_free_faces`).

    A face narrower than a normal's patch (a chamfer, a small step: one to three spacings wide) has
    blended PCA normals everywhere, so no region seeded on it grows (a region starts as its seed's
    normal through the seed): its points stay regions of one to a few points, off every face by
    0.2-0.5 spacings, and its edges are missed (docs/method.md, twelfth pass). Among those loose points
    alone the face is what is left, so their own normals (over :data:`NARROW_NORMAL_K` loose
    neighbours) and regions (over :data:`FACE_ROW_K` loose neighbours) find it; faces are accepted
    as in :func:`noise_free_faces` (≥ :data:`FACE_MIN_POINTS`, quadric residual ≤ :data:`FACE_RESIDUAL`),
    then the points still loose join a face of their row as there.

    Parameters
    ----------
    points : ndarray, shape (N, 3)
    rows : ndarray of int, shape (N, k)
        The kNN rows of :func:`noise_free_faces`.
    spacing : float
    face, centroids, frames, coefs
        :func:`noise_free_faces`' answer.
    width : int, optional
        The columns of ``rows`` read (as :func:`noise_free_faces`).
    certify : callable(ids, rows), optional
        Called with the loose points (indices into ``points``) and their rows among the loose points
        (indices into ``points`` too) before the growth (a tile checks that they are the whole
        cloud's: :func:`featdet.tiling.tile.run_tile`; it raises to stop).
    extent : float, optional
        As :func:`noise_free_faces`.

    Returns
    -------
    face, centroids, frames, coefs
        As :func:`noise_free_faces`, with the new faces after the given ones.
    """
    height, tol = FACE_HEIGHT * spacing, FACE_RESIDUAL * spacing
    loose = np.flatnonzero(face < 0)
    if loose.size < FACE_MIN_POINTS:
        return face, centroids, frames, coefs
    sub = points[loose]
    sub_rows = knn(sub, FACE_ROW_K)
    if certify is not None:
        certify(loose, loose[sub_rows])
    sub_normals = covariance_normals(sub, knn(sub, NARROW_NORMAL_K))
    label = grow_regions(sub, sub_normals, sub_rows, flatness_order(sub_normals, sub_rows, sub), height, 0.0)
    new, cen, frm, coef, _ = face_planes(sub, label, height, tol, FACE_MIN_POINTS, FACE_SIGN)
    if cen.shape[0] == 0:
        return face, centroids, frames, coefs
    face = face.copy()
    face[loose[new >= 0]] = new[new >= 0] + centroids.shape[0]
    centroids, frames, coefs = (np.concatenate([centroids, cen]), np.concatenate([frames, frm]),
                                np.concatenate([coefs, coef]))
    _join_loose(points, rows, face, centroids, frames, coefs, tol, width, extent)
    return face, centroids, frames, coefs


def _join_loose(points, rows, face, centroids, frames, coefs, tol, width=None, extent=None):
    """Each point of no face (``face`` (N,), in place) joins the face of its row (its first ``width``
    columns) whose surface lies nearest, within ``tol``; twice (the strips along edges, a point or two
    deep), each pass reading the faces as they were before it. ``extent``: the largest |coordinate|
    of ``points`` (default: computed)."""
    width = rows.shape[1] if width is None else width
    compiled = _backend.use_numba()
    if compiled:  # the kernel's round-off margin: relative to the cloud's coordinate scale
        tie = FIT_TIE_REL * max(point_extent(points) if extent is None else extent, tol)
    for _ in range(2):
        loose = np.flatnonzero(face < 0)
        if loose.size == 0 or centroids.shape[0] == 0:
            break
        if compiled:  # the rows read in place; the reference on the rows whose answer round-off could tip
            pick = np.empty(loose.size, dtype=np.int64)
            unsure = np.empty(loose.size, dtype=bool)
            _face_kernels().nearest_row_faces(np.ascontiguousarray(points, dtype=np.float64), loose, _int_rows(rows),
                                              int(width), face, np.ascontiguousarray(centroids, dtype=np.float64),
                                              np.ascontiguousarray(frames, dtype=np.float64),
                                              np.ascontiguousarray(coefs, dtype=np.float64), float(tol), tie, pick,
                                              unsure)
            redo = np.flatnonzero(unsure)
            if redo.size:
                ids = loose[redo]
                pick[redo] = nearest_row_face(points[ids], face[rows[ids, :width]], centroids, frames, coefs, tol)
        else:  # in chunks (memory: the row's faces' fits are gathered, ~0.2 KB a neighbour)
            pick = np.concatenate([nearest_row_face(points[ids], face[rows[ids, :width]], centroids, frames, coefs,
                                                    tol)
                                   for ids in np.array_split(loose, -(-loose.size // FACE_CHUNK))])
        face[loose[pick >= 0]] = pick[pick >= 0]


def point_extent(points: np.ndarray) -> float:
    """The largest |coordinate| of ``points`` (N, 3), 0 for none."""
    return float(np.abs(points).max(initial=0.0))


def smooth_rows(points: np.ndarray, face: np.ndarray, centroids: np.ndarray, frames: np.ndarray,
                coefs: np.ndarray, ids: np.ndarray, rows: np.ndarray, spacing: float,
                scale: float | None = None) -> np.ndarray:
    """Whether each query point's row lies on faces that meet nowhere sharply near it.

    Parameters
    ----------
    points : ndarray, shape (N, 3)
    face, centroids, frames, coefs
        :func:`noise_free_faces`: (N,), (F, 3), (F, 3, 3), (F, 6).
    ids : ndarray of int, shape (M,)
        The query points.
    rows : ndarray of int, shape (M, K)
        Their K nearest neighbours (the point itself first).
    spacing : float
        The spacing unit h.

    Returns
    -------
    ndarray of bool, shape (M,)
        Every row point lies on a face, the row holds two faces or more, and every pair of them meets
        along a line (:func:`featdet.levers.facelines.face_line_distance`'s, at the point) where their
        normals turn by < 30°: the surfaces' (unoriented) normals within 30° there and the two faces'
        row points on opposite sides of the line (one side: a wedge sharper than 150°). Parallel faces
        (no line: a wall's two sides, or one plane's pieces) are not smooth.

    Other parameters
    ----------------
    scale : float, optional
        :func:`featdet.levers.facelines.coordinate_scale` of these arguments, or a larger length (numba
        backend: its round-off margins; computed when omitted).

    The numba backend runs :func:`featdet.kernels.facelines.smooth_rows` (a row at a time), and
    :func:`smooth_rows_numpy` (the numpy backend) on the rows whose answer round-off could tip: the
    same answers on both.
    """
    if _backend.use_numba() and centroids.shape[0] >= 2 and len(ids) > 0:
        from ..kernels import facelines as kernels

        points = np.ascontiguousarray(points, dtype=np.float64)
        ids = np.ascontiguousarray(ids, dtype=np.int64)
        if scale is None:
            scale = coordinate_scale(points, centroids, spacing)
        out = np.empty(ids.size, dtype=bool)
        unsure = np.empty(ids.size, dtype=bool)
        kernels.smooth_rows(points, np.ascontiguousarray(face, dtype=np.int64),
                            np.ascontiguousarray(centroids, dtype=np.float64),
                            np.ascontiguousarray(frames, dtype=np.float64),
                            np.ascontiguousarray(coefs, dtype=np.float64),
                            ids, _int_rows(rows), float(FACE_PRESENCE * spacing), float(CREASE_MIN_ANGLE),
                            int(LINE_REFITS), float(scale), out, unsure)
        redo = np.flatnonzero(unsure)
        if redo.size:
            out[redo] = smooth_rows_numpy(points, face, centroids, frames, coefs, ids[redo], rows[redo], spacing)
        return out
    return smooth_rows_numpy(points, face, centroids, frames, coefs, ids, rows, spacing)


def smooth_rows_numpy(points: np.ndarray, face: np.ndarray, centroids: np.ndarray, frames: np.ndarray,
                      coefs: np.ndarray, ids: np.ndarray, rows: np.ndarray, spacing: float) -> np.ndarray:
    """:func:`smooth_rows` vectorised over the rows, pair of faces by pair (the numpy backend, and the
    numba backend's answer on its unsure rows); arguments and returns as there."""
    fr = face[rows]
    lo = fr.min(axis=1)
    out = (lo >= 0) & (lo != fr.max(axis=1))
    reach = FACE_PRESENCE * spacing
    mixed = np.flatnonzero(out)
    if mixed.size == 0:
        return out
    uniq, width = row_faces(fr[mixed])
    for i in range(width):
        for j in range(i + 1, width):
            # A row one pair has cleared is not smooth whatever its other pairs: only the others are
            # asked (each row's answer is its own, so the same answer for fewer rows).
            sub = np.flatnonzero((uniq[:, j] >= 0) & out[mixed])
            if sub.size == 0:
                continue
            fa, fb = uniq[sub, i], uniq[sub, j]
            foot, angle, meet = _pair_lines(points[ids[mixed[sub]]], fa, fb, centroids, frames, coefs)
            out[mixed[sub[meet & (angle >= CREASE_MIN_ANGLE)]]] = False  # sharp: no fold test needed
            # The normals are unoriented: at < 30° the faces either continue each other across the line
            # (their points on opposite sides of it) or fold back into a wedge sharper than 30° (one side).
            soft = np.flatnonzero(meet & (angle < CREASE_MIN_ANGLE))
            if soft.size == 0:
                continue
            sub, fa, fb, foot = sub[soft], fa[soft], fb[soft], foot[soft]
            line = np.cross(surface_feet(foot, centroids[fa], frames[fa], coefs[fa])[1],
                            surface_feet(foot, centroids[fb], frames[fb], coefs[fb])[1])
            line /= np.linalg.norm(line, axis=1)[:, None]
            rf = fr[mixed[sub]]
            d = points[rows[mixed[sub]]] - foot[:, None, :]  # (P, K, 3): the row points from the foot
            gap = np.linalg.norm(d, axis=2)
            on_a, on_b = rf == fa[:, None], rf == fb[:, None]
            # A fold needs both faces near the foot: the sides are summed for those rows only.
            near = np.flatnonzero(_near(gap, on_a, reach) & _near(gap, on_b, reach))
            if near.size == 0:
                continue
            d, line = d[near], line[near]
            side_a, side_b = _side(d, on_a[near], line), _side(d, on_b[near], line)
            out[mixed[sub[near[np.einsum("pi,pi->p", side_a, side_b) >= 0]]]] = False
    return out


def _near(gap, on, reach):
    """Whether a row point marked ``on`` (P, K) lies within ``reach`` of the line's foot (``gap``: the
    row points' distances from it, (P, K)), shape (P,)."""
    return np.where(on, gap, np.inf).min(axis=1) <= reach


def _side(d, on, line):
    """The sum of the offsets ``d`` (P, K, 3) from the line's foot of the row points marked ``on``
    (P, K), across the line (unit direction ``line`` (P, 3)): shape (P, 3)."""
    r = np.where(on[:, :, None], d, 0.0).sum(axis=1)
    return r - np.einsum("pi,pi->p", r, line)[:, None] * line


#: The per-point codes of :func:`face_line_codes` (bits of a uint8), what the cut-dependent rule
#: (:func:`face_line_rule`) reads: the row has an edge (:func:`featdet.levers.facelines.face_line_distance`),
#: the point lies within the band of it, the row has no edge and is smooth (:func:`smooth_rows`).
CODE_EDGE, CODE_NEAR, CODE_SMOOTH = 1, 2, 4


def face_line_codes(points: np.ndarray, normals: np.ndarray, rows: np.ndarray, band: float, spacing: float,
                    query: np.ndarray | None = None, smooth: bool = False, narrow: bool = False,
                    certify=None) -> np.ndarray:
    """What the faces of ``points`` say of each query point, whatever the δ cut: a uint8 code a point.

    The faces are grown over all of ``points`` (:func:`noise_free_faces`, with ``narrow``
    :func:`narrow_faces`); each query point whose 17 nearest all lie on faces gets ``CODE_EDGE`` when its
    32-NN row has an edge, ``CODE_NEAR`` when it lies within ``band`` of it, and (``smooth``) ``CODE_SMOOTH``
    when its row has no edge and is smooth (:func:`smooth_rows` on the faces grown from the normals). A
    per-row answer: the untiled run asks it of every point of the cloud, a detection tile of its core
    points over its core and halo (:func:`featdet.tiling.tile.run_tile`); :func:`face_line_rule` then
    applies the cut.

    Parameters
    ----------
    points, normals : ndarray, shape (N, 3)
    rows : ndarray of int, shape (N, k)
        The :data:`FACE_K` nearest neighbours of every point (the point itself first; the first
        :data:`FACE_ROW_K` are the growth's rows).
    band, spacing : float
        ``crease_band`` and the spacing unit (lengths).
    query : ndarray of int, shape (M,), optional
        The points asked (default all).
    smooth, narrow : bool
        ``crease_faces_smooth``, ``crease_faces_narrow``.
    certify : callable, optional
        :func:`narrow_faces`' (a tile's check of the loose points' rows).

    Returns
    -------
    ndarray of uint8, shape (M,)
    """
    n = points.shape[0]
    query = np.arange(n) if query is None else np.asarray(query)
    code = np.zeros(query.size, dtype=np.uint8)
    if n <= FACE_K or band <= 0 or query.size == 0:
        return code
    extent = point_extent(points) if _backend.use_numba() else None  # once: both growths' compiled joins read it
    face, cen, frm, coef = noise_free_faces(points, normals, rows, spacing, FACE_ROW_K, extent=extent)
    # The smooth test reads the faces grown from the cloud's normals only: a narrow face's extent and
    # fit are less sure, enough to add its lines, not to clear a patch (with them clean ABC's 7043
    # 0.924 -> 0.914, docs/method.md, twelfth pass).
    first = (face, cen, frm, coef)
    if narrow:
        face, cen, frm, coef = narrow_faces(points, rows, spacing, face, cen, frm, coef, FACE_ROW_K, certify,
                                            extent=extent)
    # A point whose 17 nearest are not all on faces cannot have its 32 nearest on faces (in chunks:
    # face[rows] is 8 bytes a neighbour).
    on = face >= 0
    cand = np.flatnonzero(np.concatenate([on[rows[query[s : s + FACE_CHUNK], :FACE_ROW_K]].all(axis=1)
                                          for s in range(0, query.size, FACE_CHUNK)]))
    del on
    scale = coordinate_scale(points, cen, spacing)  # once, not a pass over the cloud a chunk
    asked: list[tuple[np.ndarray, np.ndarray]] = []  # smooth: (positions in query, rows), in batches
    for s in range(0, cand.size, FACE_CHUNK):
        pos = cand[s : s + FACE_CHUNK]
        ids = query[pos]
        rows32 = rows[ids]
        edge, distance = face_line_distance(points, face, cen, frm, coef, ids, rows32, spacing, band=band,
                                            scale=scale)
        code[pos] = np.where(edge, CODE_EDGE, 0) | np.where(edge & (distance <= band), CODE_NEAR, 0)
        if smooth:  # asked of the rows with no edge (a row with one has a sharp pair)
            rest = np.flatnonzero(~edge)
            asked.append((pos[rest], rows32[rest]))
            if sum(a[0].size for a in asked) >= FACE_CHUNK:
                _mark_smooth(code, points, first, query, asked, spacing, scale)
    _mark_smooth(code, points, first, query, asked, spacing, scale)
    return code


def _mark_smooth(code, points, first, query, asked, spacing, scale):
    """``CODE_SMOOTH`` set in ``code`` (in place) for the rows of ``asked`` [(positions in ``query``
    (M,), rows (M, K))] that are smooth (:func:`smooth_rows` on the faces ``first``), in one call for
    several chunks' rows (its NumPy steps cost by the call more than by the row: ~750 rows at 1M
    points; each row's answer is its own); ``asked`` emptied. ``scale``: the kernel's round-off length
    (:func:`smooth_rows`)."""
    if sum(a[0].size for a in asked):
        pos = np.concatenate([a[0] for a in asked])
        yes = smooth_rows(points, *first, query[pos], np.concatenate([a[1] for a in asked]), spacing, scale)
        code[pos[yes]] |= CODE_SMOOTH
    asked.clear()


def face_line_rule(feature: np.ndarray, window: np.ndarray, code: np.ndarray) -> np.ndarray:
    """``feature`` (N,) re-decided by the per-point codes (N,) of :func:`face_line_codes`: a point of
    ``window`` (indices: δ within a factor 1.5 of the cut) with an edge is a feature iff within the band
    of it; any point within the band of an edge is one; a point with no edge whose row is smooth is none
    (``crease_faces_smooth``). The only step that reads the cut: the untiled run and the tiled one's
    reduction (the tiles' codes of their core points) both apply it."""
    out = feature.copy()
    edge = (code & CODE_EDGE) != 0
    near = (code & CODE_NEAR) != 0
    decide = np.zeros(feature.shape[0], dtype=bool)
    decide[window] = True
    decide &= edge
    out[decide] = near[decide]
    del decide
    out[near] = True  # NEAR is set with EDGE only
    out[(code & CODE_SMOOTH) != 0] = False  # SMOOTH is set without EDGE only
    return out


def face_line_features(points: np.ndarray, normals: np.ndarray, feature: np.ndarray, window: np.ndarray,
                       band: float, spacing: float, tree=None, smooth: bool = False,
                       narrow: bool = False, code: np.ndarray | None = None) -> np.ndarray:
    """``crease_faces``: ``feature`` (N,) re-decided by the faces of the whole (noise-free) cloud.

    Parameters
    ----------
    points, normals : ndarray, shape (N, 3)
    feature : ndarray of bool, shape (N,)
    window : ndarray of int, shape (W,)
        The points whose δ lies within a factor 1.5 of the cut (:func:`featdet.levers.creases.ambiguous_rows`).
    band, spacing : float
        ``crease_band`` and the spacing unit (lengths).
    tree : optional
        The k-NN structure of ``points`` (:func:`featdet.neighbors.knn`).
    smooth : bool
        ``crease_faces_smooth``: a point whose row's faces meet at < 30° only is no feature
        (:func:`smooth_rows`).
    narrow : bool
        ``crease_faces_narrow``: the faces among the points no face took (:func:`narrow_faces`).
    code : ndarray of uint8, shape (N,), optional
        The codes of :func:`face_line_codes`, already computed (a tiled run: each tile's for its core
        points); else computed here over the whole cloud.
    """
    n = points.shape[0]
    if n <= FACE_K or band <= 0:
        return feature
    if code is None:  # one query: the 17 nearest (the growth's rows) are the first 17 of the 32 (the line test's)
        rows = knn(points, FACE_K, tree)
        code = face_line_codes(points, normals, rows, band, spacing, smooth=smooth, narrow=narrow)
        del rows
    return face_line_rule(feature, window, code)

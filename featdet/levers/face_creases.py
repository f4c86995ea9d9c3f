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
is that to its nearest edge. :func:`face_line_labels` then labels: a window point (δ within a factor
1.5 of the cut) with an edge is a feature iff within the band of it; any point within the band of an
edge is one. Fillets (faces meeting at < 30°: the normals turn continuously) and flat faces get no
label from it.
"""

from __future__ import annotations

import numpy as np

from ..neighbors import knn
from .creases import CREASE_FLATNESS, CREASE_MIN_ANGLE, CREASE_V_RESIDUAL
from .facelines import face_line_distance
from .faces import FACE_SIGN, face_planes, flatness_order, grow_regions, nearest_row_face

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
#: Query points handled at once (memory: a few (chunk, FACE_K, 3) arrays).
FACE_CHUNK = 50_000


def noise_free_faces(points: np.ndarray, normals: np.ndarray, rows: np.ndarray, spacing: float,
                     width: int | None = None):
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
    for _ in range(2):  # the strips along edges, a point or two deep
        loose = np.flatnonzero(face < 0)
        if loose.size == 0 or cen.shape[0] == 0:
            break
        # In chunks (memory: the row's faces' fits are gathered, ~0.2 KB a neighbour); each pass reads
        # the faces as they were before it.
        pick = np.concatenate([nearest_row_face(points[ids], face[rows[ids, :width]], cen, frm, coef, tol)
                               for ids in np.array_split(loose, -(-loose.size // FACE_CHUNK))])
        face[loose[pick >= 0]] = pick[pick >= 0]
    return face, cen, frm, coef


def face_line_labels(feature: np.ndarray, window: np.ndarray, ids: np.ndarray, edge: np.ndarray,
                     distance: np.ndarray, band: float) -> np.ndarray:
    """``feature`` (N,) with the face lines' decisions: a point of ``window`` (indices) among ``ids``
    (M,) with an ``edge`` (M,) is a feature iff its ``distance`` (M,) is at most ``band``; any point of
    ``ids`` within ``band`` of an edge is a feature."""
    out = feature.copy()
    in_window = np.zeros(feature.shape[0], dtype=bool)
    in_window[window] = True
    decide = edge & in_window[ids]
    out[ids[decide]] = distance[decide] <= band
    out[ids[edge & (distance <= band)]] = True
    return out


def face_line_features(points: np.ndarray, normals: np.ndarray, feature: np.ndarray, window: np.ndarray,
                       band: float, spacing: float, tree=None) -> np.ndarray:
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
    """
    n = points.shape[0]
    if n <= FACE_K or band <= 0:
        return feature
    tiled = getattr(tree, "boxes", None) is not None
    if tiled:  # a tiled run's tree (its boxes) answers the rows one tile at a time, with no grid of the whole cloud
        rows = knn(points, FACE_ROW_K, tree, rows=np.arange(n))
    else:  # one query: the 17 nearest (the growth's rows) are the first 17 of the 32 (the line test's)
        rows = knn(points, FACE_K, tree)
    face, cen, frm, coef = noise_free_faces(points, normals, rows, spacing, FACE_ROW_K)
    # A point whose 17 nearest are not all on faces cannot have its 32 nearest on faces (in chunks:
    # face[rows] is 8 bytes a neighbour).
    on = face >= 0
    cand = np.flatnonzero(np.concatenate([on[rows[s : s + FACE_CHUNK, :FACE_ROW_K]].all(axis=1)
                                          for s in range(0, n, FACE_CHUNK)]))
    if tiled:
        del rows  # memory: the 32-NN rows come one cell's points at a time
    out = feature
    # Tiled: one query per cell (each query scans the whole cloud's cell keys once), a cell's rows at a time.
    for group in (_box_groups(points, cand, tree.boxes) if tiled else [cand]):
        near = knn(points, FACE_K, tree, rows=group) if tiled else rows
        for s in range(0, group.size, FACE_CHUNK):
            ids = group[s : s + FACE_CHUNK]
            edge, distance = face_line_distance(points, face, cen, frm, coef, ids,
                                                near[s : s + FACE_CHUNK] if tiled else rows[ids], spacing, band=band)
            out = face_line_labels(out, window, ids, edge, distance, band)
        del near
    return out


def _box_groups(points: np.ndarray, ids: np.ndarray, boxes) -> list[np.ndarray]:
    """``ids`` (M,) split by the first of ``boxes`` [(lo, hi)] (closed boxes, (3,) each) that holds
    their point; those of none last. Each group keeps the ids' order."""
    owner = np.full(ids.size, len(boxes), dtype=np.int64)
    x = points[ids]
    for b, (lo, hi) in enumerate(boxes):
        owner[(owner == len(boxes)) & (x >= lo).all(axis=1) & (x <= hi).all(axis=1)] = b
    order = np.argsort(owner, kind="stable")
    return [g for g in np.split(ids[order], np.cumsum(np.bincount(owner, minlength=len(boxes) + 1))[:-1]) if g.size]

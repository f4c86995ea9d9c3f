"""The labels of a slab-moved cloud read against its walls (``slab_labels``, docs/method.md, sixteenth pass).

On a cloud ``declined_walls='slabs'`` moved (:mod:`featdet.levers.slabs`) the clean path decides the labels
on exact surfaces, which leaves two errors of the walls themselves:

- **A wall's interior labelled.** A wall 1–2 spacings thick puts both of its moved faces in one ball; where
  the moved cloud's wall split misses the two groups (tangential noise tilts its 16-NN planes) the ball's
  saliency reads the two faces as an edge (``tm_1002_tray_bottom``, ``tm_round``: their false positives are
  points of the flat / curved faces, most > 5 h from any edge). A point whose whole ball lies on one wall's
  two sides, with no point of a rim (:func:`featdet.levers.slabs.outline_points`) in it, sees no end of the
  wall and no other surface: it is no feature (:func:`wall_interior`).
- **A band thinner than the noise makes it.** The truth is a band about each edge line in the clean
  positions; the input points carry isotropic noise σ an axis, so a point at the band's edge reads
  √(band² + 2σ²) from the line (the two axes across it; ``face_edges``' rule). The labels of the moved
  cloud scatter about the line but cover its inner part only: every point within that distance of the
  labels' own line is a feature (:func:`line_band`).
"""

from __future__ import annotations

import numpy as np

#: :func:`line_band`: a label's line is read from the labels within this many ball radii of it (the
#: detection's ball decides each label, so the labels of one edge scatter over a ball's width about it;
#: two radii each side make the window a ball diameter longer than it is wide).
LINE_REACH_BALLS = 2.0

#: :func:`line_band`: the labels' covariance reads as a line when its largest eigenvalue exceeds the second
#: by at least this share of itself (half: the variance along the line at least twice the largest variance
#: across it, the spread (standard deviation) at least √2 times).
LINE_SHARE = 0.5

#: :func:`line_band`: the fewest labels (the point included) a line is fitted to (two eigenvalues and a
#: direction of 3-D points: fewer than six leave less than one point a parameter).
LINE_MIN_POINTS = 6

#: Labels whose neighbours :func:`line_band` and :func:`wall_interior` gather at a time (memory).
CHUNK = 65_536

#: :func:`line_band`: ball entries whose coordinates and outer products are summed at a time (memory:
#: 72 bytes an entry for the (E, 3, 3) products).
ENTRY_CHUNK = 1 << 20

#: :func:`line_band`: points whose nearest skeleton point is asked at a time (memory).
QUERY_CHUNK = 1 << 20


def wall_ids(face: np.ndarray, partner: np.ndarray) -> np.ndarray:
    """Each point's wall: the smaller of its surface's id and its surface's partner's (a slab's two
    sides share it), -1 for a point of no surface or of a surface with no kept partner.

    Parameters
    ----------
    face : ndarray of int, shape (N,)
        The surface each point was fitted to, -1 for none (:func:`featdet.levers.slabs.slab_projected`'s
        ``fitted``).
    partner : ndarray of int, shape (F,)
        Each surface's other side, -1 for none (:func:`featdet.levers.slabs.slab_faces`).

    Returns
    -------
    ndarray of int64, shape (N,)
    """
    face = np.asarray(face, dtype=np.int64)
    out = np.full(face.shape, -1, dtype=np.int64)
    on = face >= 0
    p = np.asarray(partner, dtype=np.int64)[face[on]]
    out[on] = np.where(p >= 0, np.minimum(face[on], p), -1)
    return out


def wall_interior_reference(points: np.ndarray, feature: np.ndarray, wall: np.ndarray, outline: np.ndarray,
                            radius: float, tree=None) -> np.ndarray:
    """:func:`wall_interior` one feature at a time (slow, obviously correct; closed balls): the same
    arguments (``tree`` a cKDTree of ``points``, optional), the same result."""
    from scipy.spatial import cKDTree

    n = points.shape[0]
    out = np.zeros(n, dtype=bool)
    cand = np.flatnonzero(np.asarray(feature, dtype=bool) & (wall >= 0))
    if cand.size == 0 or not radius > 0:
        return out
    tree = cKDTree(points) if tree is None else tree
    # A ball breaks the wall where it holds a point of another wall (or of none) or a rim point.
    for s in range(0, cand.size, CHUNK):
        ids = cand[s : s + CHUNK]
        balls = tree.query_ball_point(points[ids], radius)
        for i, b in zip(ids, balls):
            b = np.asarray(b, dtype=np.int64)
            out[i] = bool(np.all(wall[b] == wall[i]) and not outline[b].any())
    return out


def line_band_reference(points: np.ndarray, feature: np.ndarray, reach: float, width: float) -> np.ndarray:
    """:func:`line_band` one feature at a time (slow, obviously correct; closed balls): the same
    arguments, the same result."""
    from scipy.spatial import cKDTree

    feature = np.asarray(feature, dtype=bool)
    f = points[feature]
    if f.shape[0] == 0 or not width > 0:
        return feature.copy()
    skeleton = f.copy()
    tree = cKDTree(f)
    for s in range(0, f.shape[0], CHUNK):
        near = tree.query_ball_point(f[s : s + CHUNK], reach)
        for j, idx in enumerate(near):
            if len(idx) < LINE_MIN_POINTS:
                continue
            q = f[idx]
            c = q.mean(axis=0)
            w, v = np.linalg.eigh((q - c).T @ (q - c))
            if w[2] - w[1] < LINE_SHARE * w[2] or not w[2] > 0:
                continue
            e = v[:, 2]
            skeleton[s + j] = c + ((f[s + j] - c) @ e) * e
    d, _ = cKDTree(skeleton).query(points, distance_upper_bound=width)
    return feature | (d <= width)


def _closed_balls(points: np.ndarray, radius: float, tree, queries: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The closed balls ``{j : ||p_j − q|| ≤ radius}`` about ``queries`` as CSR (indptr int64 (Q + 1,),
    indices (E,)), as the references' ``query_ball_point``: the open balls of
    :func:`featdet.neighbors.radius_neighbors` (``tree``: a cKDTree, a TiledTree or None) of the next
    float above ``radius``."""
    from ..neighbors import radius_neighbors

    return radius_neighbors(points, float(np.nextafter(radius, np.inf)), tree, queries, sort=False)


def wall_interior(points: np.ndarray, feature: np.ndarray, wall: np.ndarray, outline: np.ndarray,
                  radius: float, tree=None) -> np.ndarray:
    """The features whose whole ball lies on their own wall (either side of it) with no rim point in it.

    Each ball's smallest and largest wall id (``np.minimum.reduceat`` / ``np.maximum.reduceat`` over its
    CSR row) both equal the feature's own, and no rim flag is set in it (``np.logical_or.reduceat``); a
    ball is not checked to hold both sides. Equal to :func:`wall_interior_reference`.

    Parameters
    ----------
    points : ndarray, shape (N, 3)
        The moved cloud (the one the balls were drawn on).
    feature : ndarray of bool, shape (N,)
    wall : ndarray of int, shape (N,)
        :func:`wall_ids`.
    outline : ndarray of bool, shape (N,)
        The points on a sheet's outline (:func:`featdet.levers.slabs.outline_points`).
    radius : float
        The balls' radius (a length).
    tree : cKDTree or TiledTree of ``points``, optional
        The detection's (:func:`featdet.neighbors.radius_neighbors`; None: its own search).

    Returns
    -------
    ndarray of bool, shape (N,)
        True for a feature the rule drops.
    """
    n = points.shape[0]
    out = np.zeros(n, dtype=bool)
    wall = np.asarray(wall)
    outline = np.asarray(outline, dtype=bool)
    cand = np.flatnonzero(np.asarray(feature, dtype=bool) & (wall >= 0))
    if cand.size == 0 or not radius > 0:
        return out
    # A ball breaks the wall where it holds a point of another wall (or of none) or a rim point.
    for s in range(0, cand.size, CHUNK):
        ids = cand[s : s + CHUNK]
        indptr, indices = _closed_balls(points, radius, tree, points[ids])
        full = np.diff(indptr) > 0  # every ball holds its centre; an empty one is vacuously the wall's
        starts = indptr[:-1][full]
        w = wall[indices]
        ok = np.ones(ids.size, dtype=bool)
        ok[full] = ((np.minimum.reduceat(w, starts) == wall[ids[full]])
                    & (np.maximum.reduceat(w, starts) == wall[ids[full]])
                    & ~np.logical_or.reduceat(outline[indices], starts))
        out[ids] = ok
    return out


def line_band(points: np.ndarray, feature: np.ndarray, reach: float, width: float) -> np.ndarray:
    """The points within ``width`` of the labels' own line.

    Each feature is projected onto the principal line of the features within ``reach`` of it (at least
    :data:`LINE_MIN_POINTS` of them, their covariance a line by :data:`LINE_SHARE`; otherwise it stays where
    it is: a corner, a blob); every point within ``width`` of a projected feature is one. The balls are CSR
    rows over the features; each row's mean and centred scatter come from ``np.add.reduceat`` of its
    coordinates and outer products, its line from one batched ``np.linalg.eigh`` of the (M, 3, 3) stack.
    Equal to :func:`line_band_reference` (up to round-off in the scatter's sums).

    Parameters
    ----------
    points : ndarray, shape (N, 3)
    feature : ndarray of bool, shape (N,)
    reach, width : float
        Lengths.

    Returns
    -------
    ndarray of bool, shape (N,)
        ``feature`` with the band added.
    """
    from scipy.spatial import cKDTree

    from .. import _backend
    from ..neighbors import build_tree, row_chunks, sub_csr

    feature = np.asarray(feature, dtype=bool)
    f = np.ascontiguousarray(points[feature], dtype=np.float64)
    if f.shape[0] == 0 or not width > 0:
        return feature.copy()
    skeleton = f.copy()
    tree = None if _backend.use_numba() else build_tree(f)  # numba: its own grid of the features
    for s in range(0, f.shape[0], CHUNK):
        indptr, indices = _closed_balls(f, reach, tree, f[s : s + CHUNK])
        for a, b in row_chunks(indptr, ENTRY_CHUNK):
            ip, sl = sub_csr(indptr, a, b)
            counts = np.diff(ip)
            rows = np.flatnonzero(counts >= LINE_MIN_POINTS)
            if rows.size == 0:
                continue
            # The rows of fewer than LINE_MIN_POINTS labels leave the sums: only the kept rows' entries.
            keep = np.repeat(counts >= LINE_MIN_POINTS, counts)
            q = f[indices[sl][keep]]
            n_r = counts[rows]
            starts = np.r_[0, np.cumsum(n_r)[:-1]]
            c = np.add.reduceat(q, starts, axis=0) / n_r[:, None]
            d = q - np.repeat(c, n_r, axis=0)
            scatter = np.add.reduceat(d[:, :, None] * d[:, None, :], starts, axis=0)
            del q, d
            w, v = np.linalg.eigh(scatter)
            line = (w[:, 2] - w[:, 1] >= LINE_SHARE * w[:, 2]) & (w[:, 2] > 0)
            e = v[line, :, 2]
            at = s + a + rows[line]
            skeleton[at] = c[line] + np.einsum("ij,ij->i", f[at] - c[line], e)[:, None] * e
    del f, tree  # memory: the skeleton and its tree alone from here (service/memory.py's slab_labels phase)
    out = feature.copy()
    skel = cKDTree(skeleton)
    for s in range(0, points.shape[0], QUERY_CHUNK):
        d, _ = skel.query(points[s : s + QUERY_CHUNK], distance_upper_bound=width)
        out[s : s + QUERY_CHUNK] |= d <= width
    return out

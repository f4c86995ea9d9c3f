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
#: by at least this share of itself (half: the spread along the line at least twice the spread across it).
LINE_SHARE = 0.5

#: :func:`line_band`: the fewest labels (the point included) a line is fitted to (two eigenvalues and a
#: direction of 3-D points: fewer than six leave less than one point a parameter).
LINE_MIN_POINTS = 6

#: Labels whose neighbours :func:`line_band` and :func:`wall_interior` gather at a time (memory).
CHUNK = 65_536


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


def wall_interior(points: np.ndarray, feature: np.ndarray, wall: np.ndarray, outline: np.ndarray,
                  radius: float, tree=None) -> np.ndarray:
    """The features whose whole ball lies on their own wall's two sides with no rim point in it.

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
    tree : cKDTree of ``points``, optional

    Returns
    -------
    ndarray of bool, shape (N,)
        True for a feature the rule drops.
    """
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


def line_band(points: np.ndarray, feature: np.ndarray, reach: float, width: float) -> np.ndarray:
    """The points within ``width`` of the labels' own line.

    Each feature is projected onto the principal line of the features within ``reach`` of it (at least
    :data:`LINE_MIN_POINTS` of them, their covariance a line by :data:`LINE_SHARE`; otherwise it stays where
    it is: a corner, a blob); every point within ``width`` of a projected feature is one.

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

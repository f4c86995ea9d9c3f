"""Edges from fitted faces: each point's distance to the line where two faces of its row meet.

The ``face_edges`` lever (after ``denoise_faces='planes'``). A sharp edge is where two faces
meet at ≥ 30° (:data:`featdet.levers.creases.CREASE_MIN_ANGLE`), and a face fitted to its whole
extent (:func:`featdet.levers.faces.face_planes`: hundreds of points) is off by ~σ/√n, where a
band point's own filtered position is off by 0.3–0.5 spacings (docs/method.md, tenth pass). So
the distance of a point to that line, read from the faces, decides it, rather than δ of its
displaced position.

:func:`face_pair_distances` is the geometric core, general in its inputs (points, a face id per
point, the faces' quadric fits, kNN rows), so a clean cloud's faces could use it as well.
"""

from __future__ import annotations

import numpy as np

from .creases import CREASE_MIN_ANGLE


def surface_tangents(x: np.ndarray, cen: np.ndarray, frame: np.ndarray, coef: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The tangent plane of each point's face at its foot (the face's height field below it).

    Parameters
    ----------
    x : ndarray, shape (M, 3)
    cen : ndarray, shape (M, 3)
        Each point's face's centroid (:func:`featdet.levers.faces.face_planes`).
    frame : ndarray, shape (M, 3, 3)
        Its rows u, v, n.
    coef : ndarray, shape (M, 6)
        Its quadric h = a u² + b uv + c v² + d u + e v + f.

    Returns
    -------
    normal : ndarray, shape (M, 3)
        The unit normal of the face at the foot (world axes).
    height : ndarray, shape (M,)
        The signed distance of ``x`` from that tangent plane (along ``normal``).
    """
    loc = np.einsum("mij,mj->mi", frame, x - cen)
    u, v, w = loc[:, 0], loc[:, 1], loc[:, 2]
    a, b, c, d, e, f = coef.T
    q = a * u * u + b * u * v + c * v * v + d * u + e * v + f
    nl = np.stack([-(2 * a * u + b * v + d), -(b * u + 2 * c * v + e), np.ones_like(u)], axis=1)
    scale = 1.0 / np.linalg.norm(nl, axis=1)
    nl *= scale[:, None]
    # x − foot = (0, 0, w − q) in the frame: its component along the unit normal.
    return np.einsum("mi,mij->mj", nl, frame), (w - q) * nl[:, 2]


def face_pair_distances(points: np.ndarray, face: np.ndarray, rows: np.ndarray, centroids: np.ndarray,
                        frames: np.ndarray, coefs: np.ndarray, min_angle: float = CREASE_MIN_ANGLE,
                        chunk: int = 4096) -> np.ndarray:
    """Each point's distance to the nearest line where two faces of its row meet at ≥ ``min_angle``.

    For point i, the faces are those of its row's points (``face[rows[i]]``, ids ≥ 0). For each
    of them, the tangent plane at the foot of ``points[i]`` on it (:func:`surface_tangents`);
    for each pair of distinct faces whose normals there lie ≥ ``min_angle`` apart (unoriented),
    the distance of ``points[i]`` to the two tangent planes' intersection line: with unit
    normals n₁, n₂, c = n₁·n₂ and the point's heights s₁, s₂ over the planes,
    d² = (s₁² + s₂² − 2 c s₁ s₂) / (1 − c²). The minimum over the pairs (a corner: its nearest
    edge); ∞ where the row holds no such pair.

    Parameters
    ----------
    points : ndarray, shape (N, 3)
        The positions measured (e.g. a noisy cloud's input positions).
    face : ndarray of int, shape (N,)
        Each point's face (index into the fits), or -1.
    rows : ndarray of int, shape (N, k)
        kNN rows.
    centroids, frames, coefs : ndarray, shapes (F, 3), (F, 3, 3), (F, 6)
        The faces' fits (:func:`featdet.levers.faces.face_planes`).
    min_angle : float
        Smallest angle between the two faces' normals, in degrees.
    chunk : int
        Points per vectorised block (memory: ~k² floats a point).

    Returns
    -------
    ndarray, shape (N,)
    """
    x = np.asarray(points, dtype=np.float64)
    n, k = rows.shape
    out = np.full(n, np.inf)
    if n == 0 or centroids.shape[0] < 2:
        return out
    cos_max = float(np.cos(np.radians(min_angle)))
    iu, ju = np.triu_indices(k, 1)
    for s in range(0, n, chunk):
        cand = face[rows[s : s + chunk]]  # (C, k)
        # Only rows with two distinct faces need the geometry.
        lo = np.where(cand >= 0, cand, np.iinfo(np.int64).max).min(axis=1)
        hi = cand.max(axis=1)
        sel = np.flatnonzero((lo < hi) & (hi >= 0))
        if sel.size == 0:
            continue
        cand = cand[sel]
        f = np.maximum(cand, 0).ravel()
        nrm, hgt = surface_tangents(np.repeat(x[s + sel], k, axis=0), centroids[f], frames[f], coefs[f])
        nrm = nrm.reshape(sel.size, k, 3)
        hgt = hgt.reshape(sel.size, k)
        cc = np.einsum("cid,cid->ci", nrm[:, iu], nrm[:, ju])  # (C', pairs)
        ok = (cand[:, iu] >= 0) & (cand[:, ju] >= 0) & (cand[:, iu] != cand[:, ju]) & (np.abs(cc) <= cos_max)
        s1, s2 = hgt[:, iu], hgt[:, ju]
        d2 = (s1 * s1 + s2 * s2 - 2 * cc * s1 * s2) / np.maximum(1 - cc * cc, 1e-12)
        d2 = np.where(ok, np.maximum(d2, 0.0), np.inf)
        out[s + sel] = np.sqrt(d2.min(axis=1))
    return out


def face_pair_distances_reference(points: np.ndarray, face: np.ndarray, rows: np.ndarray, centroids: np.ndarray,
                                  frames: np.ndarray, coefs: np.ndarray,
                                  min_angle: float = CREASE_MIN_ANGLE) -> np.ndarray:
    """:func:`face_pair_distances`, one point and one face pair at a time (the slow reference):
    the foot found by the face's height field, its normal by finite differences, the line as a
    point and a direction (n₁ × n₂) and the distance as the rejection from it."""
    n = points.shape[0]
    out = np.full(n, np.inf)
    cos_max = np.cos(np.radians(min_angle))

    def height(coef, u, v):
        return coef @ np.array([u * u, u * v, v * v, u, v, 1.0])

    def tangent(x, fid):
        fr, cen, coef = frames[fid], centroids[fid], coefs[fid]
        u, v, _ = fr @ (x - cen)
        foot = cen + fr.T @ np.array([u, v, height(coef, u, v)])
        eps = 1e-6 * (1.0 + abs(u) + abs(v))
        du = (height(coef, u + eps, v) - height(coef, u - eps, v)) / (2 * eps)
        dv = (height(coef, u, v + eps) - height(coef, u, v - eps)) / (2 * eps)
        tu = fr.T @ np.array([1.0, 0.0, du])
        tv = fr.T @ np.array([0.0, 1.0, dv])
        nrm = np.cross(tu, tv)
        return foot, nrm / np.linalg.norm(nrm)

    for i in range(n):
        faces = sorted({int(f) for f in face[rows[i]] if f >= 0})
        planes = [tangent(points[i], f) for f in faces]
        for a in range(len(faces)):
            for b in range(a + 1, len(faces)):
                (p1, n1), (p2, n2) = planes[a], planes[b]
                if abs(n1 @ n2) > cos_max:
                    continue
                d = np.cross(n1, n2)
                d /= np.linalg.norm(d)
                # A point of both planes: the one nearest the origin of p1 in the plane ⟂ d.
                m = np.array([n1, n2, d])
                on = np.linalg.solve(m, np.array([n1 @ p1, n2 @ p2, d @ p1]))
                r = points[i] - on
                out[i] = min(out[i], float(np.linalg.norm(r - (r @ d) * d)))
    return out

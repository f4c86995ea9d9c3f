"""Edges from fitted faces: each point's distance to the line where two faces of its row meet.

The ``face_edges`` lever (after ``denoise_faces='planes'``). A sharp edge is where two faces
meet at ≥ 30° (:data:`featdet.levers.creases.CREASE_MIN_ANGLE`), and a face fitted to its whole
extent (:func:`featdet.levers.faces.face_planes`: hundreds of points) is off by ~σ/√n, where a
band point's own filtered position is off by 0.3–0.5 spacings (docs/method.md, tenth pass). So
the distance of a point to that line, read from the faces, decides it, rather than δ of its
displaced position.

:func:`face_pair_distances` is the noisy clouds' test: the nearest line of the tangent planes at
the point's feet (with ``face_edges_support='dihedral'``, of the pairs whose angle the faces' fits
support: :func:`slope_errors`, :func:`dihedral_errors`). :func:`face_line_distance` is the noise-free clouds' (``crease_faces``,
:mod:`featdet.levers.face_creases`): the line refitted at its own foot, and an edge only where
both faces reach it.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from .. import _backend
from .creases import CREASE_MIN_ANGLE
from .facerefit import REFIT_CONDITION, height_terms


def _surface_at(x, cen, frame, coef):
    """The point's coordinates in its face's frame (M, 3), the height field below it (M,) and the
    field's unit normal there, in the frame (M, 3)."""
    loc = np.einsum("mij,mj->mi", frame, x - cen)
    u, v = loc[:, 0], loc[:, 1]
    a, b, c, d, e, f = coef.T
    q = a * u * u + b * u * v + c * v * v + d * u + e * v + f
    nl = np.stack([-(2 * a * u + b * v + d), -(b * u + 2 * c * v + e), np.ones_like(u)], axis=1)
    nl *= (1.0 / np.linalg.norm(nl, axis=1))[:, None]
    return loc, q, nl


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
    loc, q, nl = _surface_at(x, cen, frame, coef)
    # x − foot = (0, 0, w − q) in the frame: its component along the unit normal.
    return np.einsum("mi,mij->mj", nl, frame), (loc[:, 2] - q) * nl[:, 2]


def surface_feet(x: np.ndarray, cen: np.ndarray, frame: np.ndarray, coef: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Each point's foot on its face (moved along the face's plane normal onto the height field),
    shape (M, 3), and the face's unit normal there, shape (M, 3); arguments as :func:`surface_tangents`."""
    loc, q, nl = _surface_at(x, cen, frame, coef)
    foot = cen + np.einsum("mji,mj->mi", frame, np.stack([loc[:, 0], loc[:, 1], q], axis=1))
    return foot, np.einsum("mi,mij->mj", nl, frame)


def face_pair_distances(points: np.ndarray, face: np.ndarray, rows: np.ndarray, centroids: np.ndarray,
                        frames: np.ndarray, coefs: np.ndarray, min_angle: float = CREASE_MIN_ANGLE,
                        chunk: int = 4096, errors: "SlopeErrors | None" = None) -> np.ndarray:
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
    errors : SlopeErrors, optional
        ``face_edges_support='dihedral'``: a pair counts only where its angle exceeds ``min_angle`` by
        :data:`SUPPORT_Z` standard errors of the angle (:func:`slope_errors`, :func:`dihedral_errors`).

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
        xs = np.repeat(x[s + sel], k, axis=0)
        nrm, hgt = surface_tangents(xs, centroids[f], frames[f], coefs[f])
        nrm = nrm.reshape(sel.size, k, 3)
        hgt = hgt.reshape(sel.size, k)
        cc = np.einsum("cid,cid->ci", nrm[:, iu], nrm[:, ju])  # (C', pairs)
        ok = (cand[:, iu] >= 0) & (cand[:, ju] >= 0) & (cand[:, iu] != cand[:, ju]) & (np.abs(cc) <= cos_max)
        if errors is not None:  # only the pairs that pass the angle test
            r, p = np.nonzero(ok)
            se = dihedral_errors(xs, f, centroids, frames, coefs, errors, r * k + iu[p], r * k + ju[p])
            theta = np.arccos(np.clip(np.abs(cc[r, p]), 0.0, 1.0))
            ok[r, p] = theta - SUPPORT_Z * se >= np.radians(min_angle)
        s1, s2 = hgt[:, iu], hgt[:, ju]
        d2 = (s1 * s1 + s2 * s2 - 2 * cc * s1 * s2) / np.maximum(1 - cc * cc, 1e-12)
        d2 = np.where(ok, np.maximum(d2, 0.0), np.inf)
        out[s + sel] = np.sqrt(d2.min(axis=1))
    return out


#: ``face_edges_support='dihedral'``: the standard errors by which a face pair's angle must exceed the
#: crease angle (30°) for its line to count: the two-sided 95 % normal quantile, 1.96, rounded; the
#: usual level of "significant", not tuned (docs/method.md, fifteenth pass).
SUPPORT_Z = 2.0


class SlopeErrors(NamedTuple):
    """What a face's fitted plane's error is, per face: ``inverse`` (F, 3, 3), (AᵀA)⁻¹ of the
    least-squares design of the linear part of its height field, d u + e v + f, over its points' (u, v)
    in coordinates scaled by ``scale`` (F,) (u' = u / scale; ∞ where the design is singular or the face
    has fewer points than terms), and ``noise``, σ of one height (the input's, measured on the faces)."""

    inverse: np.ndarray
    scale: np.ndarray
    noise: float


def slope_errors(points: np.ndarray, face: np.ndarray, centroids: np.ndarray, frames: np.ndarray,
                 noise: float) -> SlopeErrors:
    """The faces' :class:`SlopeErrors`: each face's offset and tilt (the linear part d u + e v + f of
    its height field, what ``face_edges_fit='input'`` refits) as fitted by least squares to the positions
    ``points`` (N, 3) of its points (``face`` (N,) ≥ 0) with independent height errors of σ = ``noise``,
    over its plane (``centroids`` (F, 3), ``frames`` (F, 3, 3)); the curvature, read from the filtered
    positions with about half the input's noise (docs/method.md, fourteenth pass), is taken as known.
    A strip 1–2 spacings wide (a curved surface cut by the region growth) determines its tilt across
    its width far worse than a face hundreds of points wide: that is what the design says."""
    x = np.asarray(points, dtype=np.float64)
    nf = centroids.shape[0]
    inverse = np.full((nf, 3, 3), np.inf)
    on = np.flatnonzero(face >= 0)
    f = face[on]
    loc = np.einsum("mij,mj->mi", frames[f], x[on] - centroids[f])
    count = np.bincount(f, minlength=nf)
    scale = np.sqrt(np.bincount(f, weights=(loc[:, :2] ** 2).sum(axis=1), minlength=nf) / np.maximum(count, 1))
    scale = np.where(scale > 0, scale, 1.0)
    design = height_terms(loc[:, 0] / scale[f], loc[:, 1] / scale[f])[:, 3:]
    normal = np.zeros((nf, 3, 3))
    for i in range(3):
        for j in range(i, 3):
            normal[:, i, j] = normal[:, j, i] = np.bincount(f, weights=design[:, i] * design[:, j], minlength=nf)
    good = count >= 3
    good[good] = np.linalg.cond(normal[good]) < REFIT_CONDITION
    if good.any():
        inverse[good] = np.linalg.inv(normal[good])
    return SlopeErrors(inverse, scale, float(noise))


def dihedral_errors(xs: np.ndarray, f: np.ndarray, centroids: np.ndarray, frames: np.ndarray, coefs: np.ndarray,
                    errors: SlopeErrors, first: np.ndarray, second: np.ndarray) -> np.ndarray:
    """The standard error (radians) of the angle between two faces' tangent planes at a point's feet,
    by the delta method: θ = arccos |n₁·n₂|, each normal n = R (−g_u, −g_v, 1) / |…| of its face's
    height-field gradient g at the foot, g = (2a u + b v + d, b u + 2c v + e): its error is that of the
    tilt (d, e), whose covariance is σ² (AᵀA)⁻¹ (:class:`SlopeErrors`); the two faces' errors independent.

    Parameters
    ----------
    xs : ndarray, shape (S, 3)
        The points, one per slot (a row's point once per row slot).
    f : ndarray of int, shape (S,)
        The slot's face (≥ 0).
    centroids, frames, coefs : ndarray, shapes (F, 3), (F, 3, 3), (F, 6)
    errors : SlopeErrors
    first, second : ndarray of int, shape (P,)
        The pairs, as the two slots' indices into ``xs`` (the same point).

    Returns
    -------
    ndarray, shape (P,)
        ∞ where a face is undetermined (:func:`slope_errors`).
    """
    slots = np.unique(np.r_[first, second])
    _, _, nl = _surface_at(xs[slots], centroids[f[slots]], frames[f[slots]], coefs[f[slots]])
    where = np.empty(xs.shape[0], dtype=np.int64)
    where[slots] = np.arange(slots.size)
    fs = f[slots]
    frm = frames[fs]
    nrm = np.einsum("mi,mij->mj", nl, frm)  # world normals
    # ∂g / ∂(the scaled d', e'): h = … + d' u' + e' v' + f', u = s u': ∂g_u/∂d' = ∂g_v/∂e' = 1/s.
    s2 = errors.scale[fs] ** -2
    inv = errors.inverse[fs]
    suu, suv, svv = inv[:, 0, 0] * s2, inv[:, 0, 1] * s2, inv[:, 1, 1] * s2
    i, j = where[first], where[second]
    cpair = np.einsum("pd,pd->p", nrm[i], nrm[j])

    def part(me, other):
        # ∂(n_me · n_other)/∂g_me = (c n_loc[:2] − (R n_other)[:2]) n_loc[2], as |(−g_u, −g_v, 1)| = 1 / n_loc[2].
        qu = np.einsum("pd,pd->p", frm[me, 0], nrm[other])
        qv = np.einsum("pd,pd->p", frm[me, 1], nrm[other])
        du = (cpair * nl[me, 0] - qu) * nl[me, 2]
        dv = (cpair * nl[me, 1] - qv) * nl[me, 2]
        return du * du * suu[me] + 2 * du * dv * suv[me] + dv * dv * svv[me]

    with np.errstate(invalid="ignore"):  # an undetermined face: inf × 0
        var = (part(i, j) + part(j, i)) / np.maximum(1.0 - cpair * cpair, 1e-12)
    var = np.where(np.isnan(var), np.inf, np.maximum(var, 0.0))
    return errors.noise * np.sqrt(var)


def smooth_face_rows(distance: np.ndarray, face: np.ndarray, rows: np.ndarray) -> np.ndarray:
    """``face_edges_smooth``: whether each point's row lies wholly on faces with no sharp pair in it.

    Parameters
    ----------
    distance : ndarray, shape (M,)
        :func:`face_pair_distances` of the points (∞: the row holds no two faces meeting at ≥ 30°).
    face : ndarray of int, shape (N,)
        Each point's face, -1 for none.
    rows : ndarray of int, shape (M, k)
        The points' kNN rows (those the distances read).

    Returns
    -------
    ndarray of bool, shape (M,)
        Every row point lies on a face (one, or several that meet nowhere at ≥ 30° near the point: the
        strips of a curved face) and the row has no face-pair line: the faces see no sharp edge there,
        the dihedral rule's "no edge" (the filtered cloud's ``crease_faces_smooth``,
        :func:`featdet.levers.face_creases.smooth_rows`, without its fold test: the pair angle is
        unoriented, so a wedge sharper than 150° reads as smooth).
    """
    out = ~np.isfinite(np.asarray(distance))
    for s in range(0, out.size, SMOOTH_CHUNK):  # face[rows] is 8 bytes a neighbour
        out[s : s + SMOOTH_CHUNK] &= (face[rows[s : s + SMOOTH_CHUNK]] >= 0).all(axis=1)
    return out


#: Rows per block of :func:`smooth_face_rows` (memory).
SMOOTH_CHUNK = 262_144


def dihedral_error_reference(x: np.ndarray, fa: int, fb: int, points: np.ndarray, face: np.ndarray,
                             centroids: np.ndarray, frames: np.ndarray, coefs: np.ndarray, noise: float) -> float:
    """:func:`dihedral_errors` of one point ``x`` (3,) and faces ``fa``, ``fb`` (the slow reference): the
    angle of the two faces' tangent planes at its feet as a function of the six linear coefficients (d, e, f
    of each), its gradient by central differences, each face's covariance σ² (AᵀA)⁻¹ of the unscaled
    design (u, v, 1) of its points (∞ for a face with fewer than three points or a singular design)."""
    def angle(cf):
        _, na = surface_reference(fa, x, centroids, frames, cf)
        _, nb = surface_reference(fb, x, centroids, frames, cf)
        return float(np.arccos(min(abs(float(na @ nb)), 1.0)))

    var = 0.0
    for fid in (fa, fb):
        q = points[face == fid]
        loc = (q - centroids[fid]) @ frames[fid].T
        design = height_terms(loc[:, 0], loc[:, 1])[:, 3:]
        normal = design.T @ design
        if q.shape[0] < 3 or np.linalg.cond(normal) > 1e14:
            return np.inf
        grad = np.empty(3)
        for t in range(3, 6):
            eps = 1e-6 * max(1.0, abs(coefs[fid, t]))
            up, down = coefs.copy(), coefs.copy()
            up[fid, t] += eps
            down[fid, t] -= eps
            grad[t - 3] = (angle(up) - angle(down)) / (2 * eps)
        var += float(grad @ np.linalg.solve(normal, grad))
    return noise * np.sqrt(var)


def face_pair_distances_reference(points: np.ndarray, face: np.ndarray, rows: np.ndarray, centroids: np.ndarray,
                                  frames: np.ndarray, coefs: np.ndarray,
                                  min_angle: float = CREASE_MIN_ANGLE, noise: float | None = None) -> np.ndarray:
    """:func:`face_pair_distances`, one point and one face pair at a time (the slow reference):
    the foot found by the face's height field, its normal by finite differences, the line as a
    point and a direction (n₁ × n₂) and the distance as the rejection from it. With ``noise``, the
    ``errors`` of :func:`slope_errors` of ``points`` at that noise (:func:`dihedral_error_reference`)."""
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
                if noise is not None:
                    se = dihedral_error_reference(points[i], faces[a], faces[b], points, face, centroids, frames,
                                                  coefs, noise)
                    if np.arccos(min(abs(float(n1 @ n2)), 1.0)) - SUPPORT_Z * se < np.radians(min_angle):
                        continue
                d = np.cross(n1, n2)
                d /= np.linalg.norm(d)
                # A point of both planes: the one nearest the origin of p1 in the plane ⟂ d.
                m = np.array([n1, n2, d])
                on = np.linalg.solve(m, np.array([n1 @ p1, n2 @ p2, d @ p1]))
                r = points[i] - on
                out[i] = min(out[i], float(np.linalg.norm(r - (r @ d) * d)))
    return out


# The noise-free crease test (crease_faces, featdet/levers/face_creases.py): the line refitted at
# its foot, and present at the point.

#: An intersection line of two faces is an edge at a point when each face holds a row point within
#: this many spacings of the line's foot (chosen on cadset clean's tuning fold: 1 / 1.25 / 1.5 / 2 / 3
#: spacings: mean F1 0.795 / 0.800 / 0.799 / 0.794 / 0.780, docs/method.md, eleventh pass).
FACE_PRESENCE = 1.5
#: Tangent-plane refits of a pair of faces' line at its foot (planes: exact at once).
LINE_REFITS = 2


def _pair_lines(x, fa, fb, cen, frm, coef):
    """The line of faces ``fa``, ``fb`` (P,) near ``x`` (P, 3): its foot nearest ``x`` (P, 3), the
    angle between the surfaces' normals there (P,, degrees) and whether they meet (P,)."""
    p = x
    for _ in range(LINE_REFITS + 1):
        pa, na = surface_feet(p, cen[fa], frm[fa], coef[fa])
        pb, nb = surface_feet(p, cen[fb], frm[fb], coef[fb])
        u = np.cross(na, nb)
        norm = np.linalg.norm(u, axis=1)
        meet = norm > 1e-6
        u = u / np.where(meet, norm, 1.0)[:, None]
        a = np.stack([na, nb, u], axis=1)
        a[~meet] = np.eye(3)
        rhs = np.stack([np.einsum("pi,pi->p", na, pa), np.einsum("pi,pi->p", nb, pb),
                        np.einsum("pi,pi->p", u, x)], axis=1)
        p = np.where(meet[:, None], np.linalg.solve(a, rhs[:, :, None])[:, :, 0], x)
    angle = np.degrees(np.arccos(np.clip(np.abs(np.einsum("pi,pi->p", na, nb)), 0.0, 1.0)))
    return p, angle, meet


def face_line_distance(points: np.ndarray, face: np.ndarray, centroids: np.ndarray, frames: np.ndarray,
                       coefs: np.ndarray, ids: np.ndarray, rows: np.ndarray, spacing: float,
                       presence: float = FACE_PRESENCE, band: float = np.inf,
                       scale: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Distance of each query point to the nearest edge of two faces present in its row.

    Parameters
    ----------
    points : ndarray, shape (N, 3)
    face, centroids, frames, coefs
        :func:`featdet.levers.face_creases.noise_free_faces`: (N,), (F, 3), (F, 3, 3), (F, 6).
    ids : ndarray of int, shape (M,)
        The query points.
    rows : ndarray of int, shape (M, K)
        Their K nearest neighbours (the point itself first).
    spacing : float
        The spacing unit h.
    presence : float
        In spacings: both faces must hold a row point within this distance of the line's foot.
    band : float
        The length the caller compares ``distance`` with (numba backend: a row whose distance lies
        within round-off of it takes the NumPy path's, so that comparison is the same on both).
    scale : float, optional
        :func:`coordinate_scale` of these arguments (numba backend; computed when omitted: a caller
        that asks chunk by chunk passes it, a pass over the whole cloud each).

    Returns
    -------
    edge : ndarray of bool, shape (M,)
        Every row point lies on a face, and two of the row's faces meet at ≥ 30° along a line
        present at the point.
    distance : ndarray, shape (M,)
        Distance to the nearest such line (a length; inf where there is none).
    """
    if _backend.use_numba() and centroids.shape[0] >= 2 and len(ids) > 0:
        if scale is None:
            scale = coordinate_scale(points, centroids, spacing)
        return _face_line_distance_numba(points, face, centroids, frames, coefs, ids, rows, spacing, presence, band,
                                         scale)
    return face_line_distance_numpy(points, face, centroids, frames, coefs, ids, rows, spacing, presence)


def coordinate_scale(points: np.ndarray, centroids: np.ndarray, spacing: float) -> float:
    """The length the kernel's round-off margins scale with: the largest |coordinate| of ``points``
    (N, 3) and ``centroids`` (F, 3; none: a cloud with no face), at least ``spacing``."""
    return max(float(np.abs(points).max(initial=0.0)), float(np.abs(centroids).max(initial=0.0)), spacing)


def _face_line_distance_numba(points, face, centroids, frames, coefs, ids, rows, spacing, presence, band, scale):
    """:func:`face_line_distance` by the compiled kernel; its unsure rows by the NumPy path."""
    from ..kernels import facelines as kernels

    points = np.ascontiguousarray(points, dtype=np.float64)
    ids = np.ascontiguousarray(ids, dtype=np.int64)
    m = ids.size
    edge = np.empty(m, dtype=bool)
    distance = np.empty(m)
    unsure = np.empty(m, dtype=bool)
    kernels.line_rows(points, np.ascontiguousarray(face, dtype=np.int64), np.ascontiguousarray(centroids, dtype=np.float64),
                      np.ascontiguousarray(frames, dtype=np.float64), np.ascontiguousarray(coefs, dtype=np.float64),
                      ids, np.ascontiguousarray(rows, dtype=rows.dtype if rows.dtype in (np.int32, np.int64) else np.int64),
                      float(presence * spacing),
                      float(CREASE_MIN_ANGLE), int(LINE_REFITS), float(band), scale, edge, distance, unsure)
    redo = np.flatnonzero(unsure)
    if redo.size:
        edge[redo], distance[redo] = face_line_distance_numpy(points, face, centroids, frames, coefs, ids[redo],
                                                              rows[redo], spacing, presence)
    return edge, distance


def row_faces(fr: np.ndarray) -> tuple[np.ndarray, int]:
    """Each row's distinct faces: ``fr`` (P, K) face indices (all ≥ 0) → (P, K) with each row's
    faces first (descending), then -1, and the largest number of faces in a row."""
    s = np.sort(fr, axis=1)
    first = np.diff(s, axis=1, prepend=-2) != 0
    return -np.sort(-np.where(first, s, -1), axis=1), int(first.sum(axis=1).max(initial=0))


def face_line_distance_numpy(points: np.ndarray, face: np.ndarray, centroids: np.ndarray, frames: np.ndarray,
                             coefs: np.ndarray, ids: np.ndarray, rows: np.ndarray, spacing: float,
                             presence: float = FACE_PRESENCE) -> tuple[np.ndarray, np.ndarray]:
    """:func:`face_line_distance` vectorised over the rows, pair of faces by pair (the numpy
    backend, and the numba backend's answer on its unsure rows); arguments and returns as there."""
    ids = np.asarray(ids, dtype=np.int64)
    m = ids.size
    edge = np.zeros(m, dtype=bool)
    distance = np.full(m, np.inf)
    if m == 0 or centroids.shape[0] < 2:
        return edge, distance
    fr = face[rows]
    lo = fr.min(axis=1)
    mixed = np.flatnonzero((lo >= 0) & (lo != fr.max(axis=1)))  # all on faces, two faces or more
    if mixed.size == 0:
        return edge, distance
    uniq, width = row_faces(fr[mixed])
    reach = presence * spacing
    fmix = fr[mixed]
    nbp = points[rows[mixed]]  # (P, K, 3): gathered once for every pair
    for i in range(width):
        for j in range(i + 1, width):
            sub = np.flatnonzero(uniq[:, j] >= 0)
            if sub.size == 0:
                continue
            sel = mixed[sub]
            fa, fb = uniq[sub, i], uniq[sub, j]
            x = points[ids[sel]]
            foot, angle, meet = _pair_lines(x, fa, fb, centroids, frames, coefs)
            sharp = np.flatnonzero(meet & (angle >= CREASE_MIN_ANGLE))  # the presence test on these only
            sub, sel, fa, fb, foot, x = sub[sharp], sel[sharp], fa[sharp], fb[sharp], foot[sharp], x[sharp]
            gap = np.linalg.norm(nbp[sub] - foot[:, None, :], axis=2)
            on_a = np.where(fmix[sub] == fa[:, None], gap, np.inf).min(axis=1) <= reach
            on_b = np.where(fmix[sub] == fb[:, None], gap, np.inf).min(axis=1) <= reach
            good = on_a & on_b
            d = np.where(good, np.linalg.norm(x - foot, axis=1), np.inf)
            edge[sel] |= good
            distance[sel] = np.minimum(distance[sel], d)
    return edge, distance


def surface_reference(f: int, p: np.ndarray, centroids: np.ndarray, frames: np.ndarray,
                      coefs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The foot of the point ``p`` (3,) on face ``f``'s quadric and the surface's unit normal there
    (the test references' one-point form of :func:`surface_feet`)."""
    loc = frames[f] @ (p - centroids[f])
    a, b, c, d, e, g = coefs[f]
    u, v = loc[0], loc[1]
    grad = np.array([-(2 * a * u + b * v + d), -(b * u + 2 * c * v + e), 1.0])
    return (centroids[f] + frames[f].T @ np.array([u, v, a * u * u + b * u * v + c * v * v + d * u + e * v + g]),
            frames[f].T @ (grad / np.linalg.norm(grad)))


def pair_line_reference(x: np.ndarray, fa: int, fb: int, centroids: np.ndarray, frames: np.ndarray,
                        coefs: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, bool]:
    """One point's line of faces ``fa`` and ``fb`` (the test references' form of :func:`_pair_lines`):
    the foot nearest ``x`` (3,) after LINE_REFITS refits, the two surfaces' unit normals at the last
    foot but one, and whether the faces meet (False: parallel normals, no line)."""
    foot = x
    for _ in range(LINE_REFITS + 1):
        (pa, na), (pb, nb) = surface_reference(fa, foot, centroids, frames, coefs), \
            surface_reference(fb, foot, centroids, frames, coefs)
        u = np.cross(na, nb)
        if np.linalg.norm(u) <= 1e-6:
            return foot, na, nb, False
        u = u / np.linalg.norm(u)
        foot = np.linalg.solve(np.array([na, nb, u]), np.array([na @ pa, nb @ pb, u @ x]))
    return foot, na, nb, True


def face_line_distance_reference(points, face, centroids, frames, coefs, ids, rows, spacing,
                                 presence=FACE_PRESENCE):
    """:func:`face_line_distance`, one point and one pair of faces at a time (the test reference)."""
    edge = np.zeros(len(ids), dtype=bool)
    distance = np.full(len(ids), np.inf)

    for t, (i, row) in enumerate(zip(ids, rows)):
        fr = face[row]
        if (fr < 0).any():
            continue
        faces = sorted(set(fr.tolist()), reverse=True)
        x = points[i]
        for p in range(len(faces)):
            for q in range(p + 1, len(faces)):
                fa, fb = faces[p], faces[q]
                foot, na, nb, ok = pair_line_reference(x, fa, fb, centroids, frames, coefs)
                angle = float(np.degrees(np.arccos(min(abs(float(na @ nb)), 1.0))))
                if not ok or angle < CREASE_MIN_ANGLE:
                    continue
                near = np.linalg.norm(points[row] - foot, axis=1) <= presence * spacing
                if (near & (fr == fa)).any() and (near & (fr == fb)).any():
                    edge[t] = True
                    distance[t] = min(distance[t], float(np.linalg.norm(x - foot)))
    return edge, distance

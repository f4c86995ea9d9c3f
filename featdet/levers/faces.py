"""Face projection: the normal filter's points moved onto surfaces fitted to whole faces.

The ``denoise_faces`` lever (after ``denoise_mode='normal_filter'``). The filter leaves its
points 0.1–0.4 spacings off their true faces along the normal: each position is averaged
over a 17-neighbour row, which on a CAD part often holds another sheet or a small feature
(docs/method.md, ninth and tenth passes). A CAD part is mostly planar faces of hundreds to
thousands of points, and a plane fitted to a whole face has an error ~σ/√n. So:

1. **Regions** grow over the kNN rows (:func:`grow_regions`): from the flattest unassigned
   point, a neighbour joins when its filtered normal lies within half the crease angle
   (15°, :data:`featdet.levers.creases.CREASE_MIN_ANGLE` / 2: a 30° crease's other face is
   twice that away) of the region's plane normal and its height over the region's
   (refitted) plane is within ``height`` (the caller: ``denoise`` × σ̂ of the *input*
   cloud, what noise can give a point of the face).
2. **Faces**: each region of at least ``min_size`` points is fitted by least squares (a plane,
   refitted without its points beyond ``height``, then a quadric height field over it); it is
   a face when the fit's residual RMS is at most the input's σ̂ (:func:`face_planes`); a region
   holding two sheets or a step leaves more and keeps its filtered positions.
3. **Projection**: every point of a face moves onto it along the plane's normal; the points of
   no region (the strips along edges) join the face of their row nearest to their input
   position (:func:`face_projected`).

The faces also measure the input's noise: along their normals (:func:`face_noise`) and, from
how regular the points' nearest positions on them are, in their planes
(:func:`featdet.levers.tangential.tangential_noise`, for ``face_edges='tangential'``).

On a cloud the filter did not run on (σ̂ = 0) nothing moves: the lever is inert where
there is no noise.
"""

from __future__ import annotations

from collections import deque

import numpy as np

from .. import _backend
from ..splitting import tangent_basis
from .creases import CREASE_MIN_ANGLE
from .facelines import surface_tangents

#: Largest angle between a point's filtered normal and its region's plane normal: half the
#: sharp-edge angle, so a 30° crease's faces never share a region.
FACE_ANGLE = CREASE_MIN_ANGLE / 2.0

#: A point of no face joins its row's nearest face when its input position lies within this
#: many σ̂ of it (two-sided 95 % of a Gaussian); chosen on cadset noisy's tune fold over 4 σ̂
#: (the clip's limit ``denoise``: tune 0.421 against 0.417, docs/method.md, tenth pass).
JOIN_NOISE = 2.0


def _kernels():
    from ..kernels import faces

    return faces


#: Quantum of the seeds' flatness key with ``points`` (:func:`flatness_order`): 2⁻²⁰ of a mean |n_i·n_j|,
#: i.e. rows whose normals' mean angle to the point's differ by < ~0.1° (1 − cos θ ≈ θ²/2) tie and go by
#: position. Far above the normals' round-off (~1e-14, which differs between the backends: the plane
#: interiors of a noise-free cloud tie at 1 up to it), so both backends order alike except where a key lies
#: within round-off of a quantum's midpoint (odds ~1e-8 a point).
FLATNESS_QUANTUM = 2.0**-20


def row_agreement(normals: np.ndarray, rows: np.ndarray, width: int | None = None) -> np.ndarray:
    """Mean |n_i·n_j| over each point's row (the first ``width`` columns; all by default), shape (N,)."""
    width = rows.shape[1] if width is None else width
    agree = np.empty(rows.shape[0])
    step = max(1, 1_000_000 // max(width, 1))
    for s in range(0, rows.shape[0], step):
        r = rows[s : s + step, :width]
        agree[s : s + step] = np.abs(np.einsum("ckj,cj->ck", normals[r], normals[s : s + step])).mean(axis=1)
    return agree


def flatness_order(normals: np.ndarray, rows: np.ndarray, points: np.ndarray | None = None,
                   width: int | None = None) -> np.ndarray:
    """The seeds' order: points by decreasing mean |n_i·n_j| over their row (the flattest
    first), so regions start inside faces, not on their edges. Ties by index; or, with
    ``points``, the key rounded to :data:`FLATNESS_QUANTUM` and ties by position (x, then y,
    then z), so the order depends neither on how the points are numbered (a tiled run numbers
    them otherwise) nor on the normals' round-off (the backends').

    Parameters
    ----------
    normals : ndarray, shape (N, 3)
    rows : ndarray of int, shape (N, k)
    points : ndarray, shape (N, 3), optional
    width : int, optional
        Columns of ``rows`` read (default all: k).

    Returns
    -------
    ndarray of int64, shape (N,)
    """
    width = rows.shape[1] if width is None else width
    if points is None:  # (denoise_faces: NumPy on both backends, as its seeds always were)
        return np.argsort(-row_agreement(normals, rows, width), kind="stable").astype(np.int64)
    if _backend.use_numba():
        agree = np.empty(rows.shape[0])
        _kernels().row_agreement(np.ascontiguousarray(normals, dtype=np.float64), _int_rows(rows), int(width), agree)
    else:
        agree = row_agreement(normals, rows, width)
    key = np.floor(agree / FLATNESS_QUANTUM + 0.5).astype(np.int64)
    if _backend.use_numba():
        return _kernels().key_position_order(key, np.ascontiguousarray(points, dtype=np.float64))
    return np.lexsort((points[:, 2], points[:, 1], points[:, 0], -key)).astype(np.int64)


def _int_rows(rows: np.ndarray) -> np.ndarray:
    """``rows`` as a kernel takes them: int32 or int64 as given (no copy of a C-contiguous array)."""
    return np.ascontiguousarray(rows, dtype=rows.dtype if rows.dtype in (np.int32, np.int64) else np.int64)


def _plane_of(s1: np.ndarray, s2: np.ndarray, m: int, previous: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Centroid and unit normal (sign of ``previous``) of ``m`` points given Σq and Σqqᵀ."""
    c = s1 / m
    cov = s2 / m - np.outer(c, c)
    nrm = np.linalg.eigh(cov)[1][:, 0]
    return c, (nrm if nrm @ previous >= 0 else -nrm)


def grow_regions_reference(points: np.ndarray, normals: np.ndarray, rows: np.ndarray, order: np.ndarray,
                           height: float, cos_min: float) -> np.ndarray:
    """:func:`grow_regions`, in plain Python (the slow reference of the compiled kernel)."""
    n = points.shape[0]
    label = np.full(n, -1, dtype=np.int64)
    region = 0
    for seed in order:
        if label[seed] >= 0:
            continue
        origin = points[seed]
        nrm = normals[seed].copy()
        cen = np.zeros(3)  # relative to origin
        s1 = np.zeros(3)
        s2 = np.zeros((3, 3))
        m = 1
        fitted = 1
        label[seed] = region
        queue = deque([seed])
        while queue:
            i = queue.popleft()
            for j in rows[i]:
                if label[j] >= 0:
                    continue
                if abs(float(normals[j] @ nrm)) < cos_min:
                    continue
                q = points[j] - origin
                if abs(float((q - cen) @ nrm)) > height:
                    continue
                label[j] = region
                s1 += q
                s2 += np.outer(q, q)
                m += 1
                queue.append(j)
                if m >= 2 * fitted and m >= 8:  # refit as the region doubles
                    cen, nrm = _plane_of(s1, s2, m, nrm)
                    fitted = m
        region += 1
    return label


def grow_regions(points: np.ndarray, normals: np.ndarray, rows: np.ndarray, order: np.ndarray, height: float,
                 cos_min: float, width: int | None = None) -> np.ndarray:
    """Regions of near-coplanar points over the kNN graph.

    From each unassigned point in ``order`` (a seed), a breadth-first growth over ``rows``
    adds a neighbour when its normal satisfies |n_j·n_R| ≥ ``cos_min`` and its height over
    the region's plane is at most ``height``; the region's plane (n_R, its centroid) starts
    as the seed's normal through the seed and is refitted (least squares) each time the
    region doubles. A point belongs to the first region that reaches it.

    Parameters
    ----------
    points, normals : ndarray, shape (N, 3)
        Normals unit length, unoriented.
    rows : ndarray of int, shape (N, k)
    order : ndarray of int, shape (N,)
        The seeds, in order (:func:`flatness_order`).
    height : float
        Largest height over the region's plane (a length).
    cos_min : float
    width : int, optional
        Columns of ``rows`` the growth reads (default all: k; e.g. the 17 nearest of 32-NN rows).

    Returns
    -------
    ndarray of int64, shape (N,)
        Region ids 0..R-1 in the order their seeds were taken.
    """
    width = rows.shape[1] if width is None else width
    if _backend.use_numba():
        return _kernels().grow_regions(np.ascontiguousarray(points, dtype=np.float64),
                                       np.ascontiguousarray(normals, dtype=np.float64), _int_rows(rows), int(width),
                                       np.ascontiguousarray(order, dtype=np.int64), float(height), float(cos_min))
    return grow_regions_reference(points, normals, rows[:, :width], order, height, cos_min)


#: The side ``crease_faces``' face normals are taken on (n·FACE_SIGN ≥ 0): a fixed direction no CAD axis,
#: diagonal or common angle is perpendicular to, so that the frame does not depend on the eigen-solver's sign
#: (LAPACK's, or the compiled fits' closed form) and both backends' fits agree to round-off.
FACE_SIGN = np.array([1.0, np.e - 2.0, np.pi - 3.0])


def _least_squares_plane(q: np.ndarray, sign: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Centroid and unit normal (the scatter's smallest eigenvector; on ``sign``'s side if given) of
    ``q``, shape (M, 3)."""
    c = q.mean(axis=0)
    nrm = np.linalg.eigh(np.cov((q - c).T, bias=True))[1][:, 0]
    return c, (-nrm if sign is not None and nrm @ sign < 0 else nrm)


def _frame(nrm: np.ndarray) -> np.ndarray:
    """An orthonormal frame (rows u, v, n) whose last axis is ``nrm`` (shape (3,)): the
    splitting's tangent basis (:func:`featdet.splitting.tangent_basis`), shape (3, 3)."""
    u, v = tangent_basis(nrm[None, :])
    return np.array([u[0], v[0], nrm])


def _design(uv: np.ndarray) -> np.ndarray:
    """The quadric's terms (u², uv, v², u, v, 1) at ``uv`` (shape (M, 2)): shape (M, 6)."""
    u, v = uv[:, 0], uv[:, 1]
    return np.c_[u * u, u * v, v * v, u, v, np.ones_like(u)]


def surface_heights(x: np.ndarray, cen: np.ndarray, frame: np.ndarray, coef: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Heights of ``x`` (shape (M, 3)) along their faces' normals, and the faces' own height
    there: (h, q(u, v)), each shape (M,); ``cen``, ``frame``, ``coef`` per point (M, 3), (M, 3, 3), (M, 6)."""
    loc = np.einsum("mij,mj->mi", frame, x - cen)
    q = np.einsum("mi,mi->m", coef, _design(loc[:, :2]))
    return loc[:, 2], q


def face_planes(points: np.ndarray, label: np.ndarray, height: float, noise: float, min_size: int,
                sign: np.ndarray | None = None):
    """The smooth faces among the regions ``label``, and which points lie on them.

    Each region of at least ``min_size`` points: a least-squares plane, then a refit over its
    points within ``height`` of it; accepted when the refit's residual RMS is at most
    ``noise`` (the input's σ̂: what noise, not shape, can leave). The face is the quadric height
    field over that plane, h = a u² + b uv + c v² + d u + e v + f, fitted by least squares: a
    plane where the face is one, and no facets where it is curved (a region on a curved face
    is a cap or strip whose sag reaches ``height``; a plane would cut it into facets whose
    seams the clean path reads as creases).

    Parameters
    ----------
    points : ndarray, shape (N, 3)
    label : ndarray of int, shape (N,)
    height, noise : float
    min_size : int
    sign : ndarray, shape (3,), optional
        The side the faces' plane normals are taken on (:data:`FACE_SIGN`): then the numba backend
        fits by the compiled kernel, whose frames equal the reference's to round-off. None: the
        eigen-solver's sign, and the reference on both backends (``denoise_faces``' faces, as they were).

    Returns
    -------
    face : ndarray of int64, shape (N,)
        Index into the faces for a point on an accepted face (within ``height`` of its
        plane), else -1.
    centroids : ndarray, shape (F, 3)
    frames : ndarray, shape (F, 3, 3)
        Rows u, v, n: n the plane's normal.
    coefs : ndarray, shape (F, 6)
    rms : ndarray, shape (F,)
        The accepted faces' residual RMS.
    """
    n = points.shape[0]
    face = np.full(n, -1, dtype=np.int64)
    if n == 0 or label.max(initial=-1) < 0:
        return face, np.zeros((0, 3)), np.zeros((0, 3, 3)), np.zeros((0, 6)), np.zeros(0)
    least = max(min_size, 6)
    order = _region_order(label)
    counts = np.bincount(label[label >= 0])
    starts = np.searchsorted(label[order], np.arange(counts.size))
    fit = _compiled_fits if sign is not None and _backend.use_numba() else _reference_fits
    fits = fit(points, order, starts, counts, height, noise, least, sign)
    cens, frames, coefs, rmss = [], [], [], []
    for ids, c, frame, coef, rms in fits:  # the faces in region order
        face[ids] = len(cens)
        cens.append(c)
        frames.append(frame)
        coefs.append(coef)
        rmss.append(rms)
    return (face, np.array(cens).reshape(-1, 3), np.array(frames).reshape(-1, 3, 3), np.array(coefs).reshape(-1, 6),
            np.array(rmss))


def _region_order(label: np.ndarray) -> np.ndarray:
    """``np.argsort(label, kind="stable")`` of region labels ≥ -1 (numba backend: the radix kernel's,
    the same permutation, from its RADIX_MIN points)."""
    if _backend.use_numba():
        from ..kernels import sort

        return sort.stable_argsort(label + 1)
    return np.argsort(label, kind="stable")


def _fit_region(q: np.ndarray, height: float, noise: float, least: int, sign: np.ndarray | None = None):
    """:func:`face_planes`' fit of one region's points ``q`` (M, 3): None if no face, else (which of
    them lie on it (bool, M), centroid (3,), frame (3, 3), quadric (6,), residual RMS)."""
    c, nrm = _least_squares_plane(q)
    keep = np.abs((q - c) @ nrm) <= height
    if keep.sum() < least:
        return None
    c, nrm = _least_squares_plane(q[keep], sign)
    frame = _frame(nrm)
    coef, res = _quadric_fit(q[keep], c, frame)
    rms = float(np.sqrt(np.mean(res**2)))
    return None if rms > noise else (keep, c, frame, coef, rms)


def _reference_fits(points, order, starts, counts, height, noise, least, sign):
    """The faces among the regions (point ids ``order[starts[r]:starts[r] + counts[r]]``), one
    region at a time (the NumPy reference): (ids on the face, centroid, frame, quadric, RMS) each."""
    for r in np.flatnonzero(counts >= least):
        ids = order[starts[r] : starts[r] + counts[r]]
        fit = _fit_region(points[ids], height, noise, least, sign)
        if fit is not None:
            yield (ids[fit[0]],) + fit[1:]


#: Margin of the compiled fits' decisions (a height against ``height``, the RMS against ``noise``),
#: relative to the cloud's coordinate scale, beyond which round-off cannot tip them; a region with a
#: decision within it is fitted by the reference (so both backends decide alike).
FIT_TIE_REL = 1e-9


def _compiled_fits(points, order, starts, counts, height, noise, least, sign):
    """:func:`_reference_fits` by the kernel (all regions in one pass over the points sorted by region),
    the reference on the regions it is unsure of."""
    points = np.ascontiguousarray(points, dtype=np.float64)
    order = np.ascontiguousarray(order, dtype=np.int64)
    r = counts.size
    cen, frm, coef, rms = np.zeros((r, 3)), np.zeros((r, 3, 3)), np.zeros((r, 6)), np.zeros(r)
    status = np.zeros(r, dtype=np.int8)
    keep = np.zeros(order.size, dtype=bool)
    tie = FIT_TIE_REL * max(float(np.abs(points).max()), height)
    _kernels().fit_faces(points, order, np.ascontiguousarray(starts, dtype=np.int64),
                         np.ascontiguousarray(counts, dtype=np.int64), float(height), float(noise), int(least),
                         np.asarray(sign, dtype=np.float64), tie, cen, frm, coef, rms, status, keep)
    for g in np.flatnonzero(status > 0):
        lo, hi = starts[g], starts[g] + counts[g]
        if status[g] == 1:
            yield order[lo:hi][keep[lo:hi]], cen[g], frm[g], coef[g], float(rms[g])
            continue
        fit = _fit_region(points[order[lo:hi]], height, noise, least, sign)
        if fit is not None:
            yield (order[lo:hi][fit[0]],) + fit[1:]


def nearest_row_face(x: np.ndarray, cand: np.ndarray, cen: np.ndarray, frm: np.ndarray, coef: np.ndarray,
                     limit: float) -> np.ndarray:
    """The face, among those of a point's row, whose surface lies nearest the point (along the
    face's plane normal), if within ``limit``; -1 otherwise.

    Parameters
    ----------
    x : ndarray, shape (C, 3)
    cand : ndarray of int, shape (C, k)
        The faces of each point's row (-1: a row point on no face).
    cen, frm, coef : ndarray, shapes (F, 3), (F, 3, 3), (F, 6)
        The faces' fits (:func:`face_planes`).
    limit : float

    Returns
    -------
    ndarray of int64, shape (C,)
    """
    c, k = cand.shape
    cc = np.maximum(cand, 0).ravel()
    h, q = surface_heights(np.repeat(x, k, axis=0), cen[cc], frm[cc], coef[cc])
    gap = np.where(cand >= 0, np.abs(h - q).reshape(c, k), np.inf)
    best = np.argmin(gap, axis=1)
    return np.where(gap[np.arange(c), best] <= limit, cand[np.arange(c), best], -1).astype(np.int64)


def face_projected(noisy: np.ndarray, points: np.ndarray, normals: np.ndarray, rows: np.ndarray, noise: float,
                   height: float, join: float | None = None, min_size: int | None = None,
                   count: np.ndarray | None = None) -> tuple[np.ndarray, dict]:
    """The filtered cloud with the points of each smooth face moved onto the face fitted to it.

    Regions (:func:`grow_regions`, normals within :data:`FACE_ANGLE`, heights within
    ``height``), their faces (:func:`face_planes`, quadric height fields over the plane,
    accepted when they leave at most ``noise``), then:

    - a point of an accepted face moves onto it, along the face's plane normal;
    - any other point (of a region smaller than ``min_size``: mostly the strips along edges,
      whose normals are neither face's; or beyond ``height`` of its face's first fit) moves
      onto the face, among those of its row's points, nearest to its *input* position, if that
      is within ``join``: the likeliest face to have given it, the noise being isotropic;
    - a point of a fitted region that is no face (a curved or stepped one) keeps its position.

    Parameters
    ----------
    noisy : ndarray, shape (N, 3)
        The input positions (before the filter).
    points : ndarray, shape (N, 3)
        The normal filter's positions.
    normals : ndarray, shape (N, 3)
        Its filtered normals (unit, unoriented).
    rows : ndarray of int, shape (N, k)
        kNN rows (the point itself first).
    noise : float
        σ̂ of the input (unfiltered) cloud.
    height : float
        The growth's and the refit's height limit (the caller: ``denoise`` × σ̂).
    join : float, optional
        The largest distance from a point on no face to the face it joins; default
        :data:`JOIN_NOISE` × ``noise``.
    min_size : int, optional
        Smallest region fitted; default ``k`` (a row).
    count : ndarray of bool, shape (N,), optional
        The points whose noise is measured (a tile's core); default all. With it, ``info`` also
        holds their ``heights`` (:func:`face_heights`), for the whole cloud's median.

    Returns
    -------
    moved : ndarray, shape (N, 3)
    info : dict
        ``faces`` (faces accepted), ``share`` (points moved), ``regions``; and the faces
        themselves: ``face`` (shape (N,), the face each point moved onto, -1 for none),
        ``centroids``, ``frames``, ``coefs`` (their fits, :func:`face_planes`), and ``noise``: the
        input positions' spread about the faces of their points (:func:`face_noise`, of the
        ``count`` points; 0 without faces).
    """
    p = np.asarray(points, dtype=np.float64)
    n = p.shape[0]
    if not (noise > 0 and height > 0) or n == 0:
        return p.copy(), {"faces": 0, "share": 0.0, "regions": 0, "face": np.full(n, -1, dtype=np.int64),
                          "centroids": np.zeros((0, 3)), "frames": np.zeros((0, 3, 3)), "coefs": np.zeros((0, 6)),
                          "noise": 0.0, **({} if count is None else {"heights": np.zeros(0)})}
    min_size = rows.shape[1] if min_size is None else min_size
    join = JOIN_NOISE * noise if join is None else join
    cos_min = float(np.cos(np.radians(FACE_ANGLE)))
    label = grow_regions(p, normals, rows, flatness_order(normals, rows), height, cos_min)
    face, cen, frm, coef, _ = face_planes(p, label, height, noise, min_size)
    target = face.copy()
    region_face = np.full(label.max() + 1, -1, dtype=np.int64)
    region_face[label[face >= 0]] = face[face >= 0]
    # The points on no face, but not of a fitted region that is no face (a curved or stepped one).
    rejected = (np.bincount(label) >= min_size) & (region_face < 0)
    loose = np.flatnonzero((face < 0) & ~rejected[label])
    if loose.size and cen.shape[0]:
        x = np.asarray(noisy, dtype=np.float64)
        step = max(1, 1_000_000 // max(rows.shape[1], 1))
        for s in range(0, loose.size, step):
            ids = loose[s : s + step]
            pick = nearest_row_face(x[ids], region_face[label[rows[ids]]], cen, frm, coef, join)
            target[ids[pick >= 0]] = pick[pick >= 0]
    moved, on = moved_onto(p, target, cen, frm, coef)
    # The noise is read on the accepted faces' own points (not those that joined one).
    heights = face_heights(noisy, face, cen, frm, coef, count)
    return moved, {"faces": int(cen.shape[0]), "share": float(on.size / n), "regions": int(label.max() + 1),
                   "face": target, "centroids": cen, "frames": frm, "coefs": coef,
                   "noise": noise_of_heights(heights), **({} if count is None else {"heights": heights})}


def moved_onto(p: np.ndarray, target: np.ndarray, cen: np.ndarray, frm: np.ndarray,
               coef: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``p`` (shape (N, 3)) with each point of ``target`` ≥ 0 moved onto that face along its
    plane's normal (the tangential position kept), and the ids of the moved points."""
    on = np.flatnonzero(target >= 0)
    f = target[on]
    h, q = surface_heights(p[on], cen[f], frm[f], coef[f])
    moved = p.copy()
    moved[on] += (q - h)[:, None] * frm[f, 2]
    return moved, on


def face_heights(x: np.ndarray, face: np.ndarray, cen: np.ndarray, frm: np.ndarray, coef: np.ndarray,
                 count: np.ndarray | None = None) -> np.ndarray:
    """The distances of positions ``x`` (shape (N, 3)) from their faces' tangent planes at the
    foot, for the points with ``face`` ≥ 0 (and, with ``count``, a mask of shape (N,), among
    those): shape (M,), in point order. :func:`face_noise` is the median of them; the parts of a
    cloud (tiles' cores) give theirs, and :func:`noise_of_heights` of them all is the whole's."""
    on = np.flatnonzero(face >= 0) if count is None else np.flatnonzero((face >= 0) & count)
    if on.size == 0:
        return np.zeros(0)
    f = face[on]
    return np.abs(surface_tangents(np.asarray(x, dtype=np.float64)[on], cen[f], frm[f], coef[f])[1])


def noise_of_heights(heights: np.ndarray) -> float:
    """1.4826 × the median of ``heights`` (shape (M,), :func:`face_heights`; a Gaussian's σ from
    its median absolute deviation); 0 if empty."""
    return float(1.4826 * np.median(heights)) if heights.size else 0.0


def face_noise(x: np.ndarray, face: np.ndarray, cen: np.ndarray, frm: np.ndarray, coef: np.ndarray) -> float:
    """The noise of positions ``x`` (shape (N, 3)) measured on their faces: 1.4826 × the median
    distance from the face's tangent plane at the foot (a Gaussian's σ from its median absolute
    deviation, robust to the few points near an edge that sit on the other face) of the points
    with ``face`` ≥ 0; 0 if none. Unlike the cloud's σ̂ (two scales of local quadrics) it reads no
    curvature."""
    return noise_of_heights(face_heights(x, face, cen, frm, coef))


def _quadric_fit(q: np.ndarray, cen: np.ndarray, frame: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Least-squares quadric height field over ``frame``'s plane through ``cen`` of ``q``
    (shape (M, 3)): its coefficients (6,) and the heights' residuals (M,)."""
    loc = (q - cen) @ frame.T
    coef = np.linalg.lstsq(_design(loc[:, :2]), loc[:, 2], rcond=None)[0]
    return coef, _quadric_fit_residual(q, cen, frame, coef)


def _quadric_fit_residual(q: np.ndarray, cen: np.ndarray, frame: np.ndarray, coef: np.ndarray) -> np.ndarray:
    """The residuals (M,) of ``q`` (shape (M, 3)) about the quadric ``coef`` over ``frame``'s plane."""
    loc = (q - cen) @ frame.T
    return loc[:, 2] - _design(loc[:, :2]) @ coef

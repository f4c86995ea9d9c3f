"""Thin walls: telling the two faces of a wall apart in a point's neighbourhood.

A wall thinner than the neighbourhood (1–2 spacings on printed and sheet-metal parts)
puts points of *both* faces into every k-NN patch and radius ball near it. Its faces
are parallel, so the patch's plane is still the faces' plane, but the heights of the
neighbours above that plane fall into two tight groups, one per face, ``t`` apart.
Every quantity that assumes one surface per ball then reads the wall as shape or
noise: the plane residual (the noise estimate) reads ``t/2`` as noise, and the
centroid projection D reads ``t/2`` as saliency, on every point of the wall.

Noise and geometry of one surface give no such groups: Gaussian noise is unimodal, a
curved patch's heights spread evenly, and beside a crease the far face is tilted, so
its heights above the near face's plane spread over a good part of their distance.
:func:`sheet_split` finds, per point, the best two-group split of its k-NN heights
(Otsu's criterion on the sorted heights); the point is *on a wall* when both groups
are flat, each within :data:`SHEET_FLATNESS` of their distance (RMS), and at least
:data:`SHEET_MIN_GAP` spacings apart. Its own face is the group holding itself.

:func:`own_face_mask` then keeps, of each wall point's radius ball, the entries on its
own face; :func:`face_residuals` gives the noise estimate the spread of the own face.
On the numba backend both run as compiled kernels (featdet.kernels.sheets); the
NumPy path is vectorised over points; :func:`sheet_split_reference` is the plain
per-point loop both are tested against.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from .. import _backend
from ..neighbors import kernel_ids, knn, row_ids


def _kernels():
    """The compiled kernels behind this module (imports Numba: numba backend only)."""
    from ..kernels import sheets

    return sheets



class Walls(NamedTuple):
    """:func:`sheet_split` of a cloud: per point, shapes (N,) and (N, 3)."""

    wall: np.ndarray
    normal: np.ndarray
    cut: np.ndarray
    spread: np.ndarray

#: Largest RMS height of either face about its mean, as a share of the distance between
#: the two faces: a wall's faces are flat and parallel (a noise-free wall: ~0), whereas
#: the far face of a crease is tilted, so its heights above the near face's plane spread
#: over a good part of their distance to it (0.2–0.3 of it for the few points of the far
#: face a 16-NN patch holds beside an edge), and a noisy patch spreads everywhere.
SHEET_FLATNESS = 0.1
#: Smallest distance between the two groups' mean heights, in spacings, for a wall: two
#: groups closer than this are round-off on a flat patch (and move D by < 0.1 spacing).
SHEET_MIN_GAP = 0.2
#: Fewest points of a face: each group of a wall split holds at least this many.
SHEET_MIN_POINTS = 3
#: Refits of the plane to the point's own group before the final split.
REFITS = 2
#: Neighbours whose heights are split (the point itself included).
SHEET_K = 16


def _frames(points: np.ndarray, knn_idx: np.ndarray, k: int) -> np.ndarray:
    """PCA normal (smallest-eigenvalue eigenvector) of each k-NN patch, shape (N, 3)."""
    out = np.empty((knn_idx.shape[0], 3))
    step = 200_000
    for s in range(0, knn_idx.shape[0], step):
        nb = points[knn_idx[s : s + step, :k]]
        d = nb - nb.mean(axis=1, keepdims=True)
        cov = np.einsum("cki,ckj->cij", d, d)
        out[s : s + step] = np.linalg.eigh(cov)[1][:, :, 0]
    return out


def _pca_normal(nb: np.ndarray, weight: np.ndarray | None = None) -> np.ndarray:
    """Smallest-eigenvalue eigenvector of each (weighted) patch (C, k, 3), shape (C, 3)."""
    if weight is None:
        weight = np.ones(nb.shape[:2])
    w = weight / weight.sum(axis=1, keepdims=True)
    d = nb - np.einsum("ck,cki->ci", w, nb)[:, None, :]
    return np.linalg.eigh(np.einsum("ck,cki,ckj->cij", weight, d, d))[1][:, :, 0]


def _best_split(h: np.ndarray):
    """Otsu's two-group split of each row of heights ``h`` (C, k), the point's own at 0.

    Returns eta (explained share), gap (difference of the group means), cut (midpoint
    between the groups), the own group's and the other group's variances, each (C,).
    """
    k = h.shape[1]
    hs = np.sort(h, axis=1)
    cs = np.cumsum(hs, axis=1)
    cs2 = np.cumsum(hs * hs, axis=1)
    total = hs.var(axis=1)
    m = np.arange(1, k)  # split after m sorted heights: groups [0, m) and [m, k)
    low_mean = cs[:, :-1] / m
    high_mean = (cs[:, -1:] - cs[:, :-1]) / (k - m)
    between = (m / k) * (1 - m / k) * (high_mean - low_mean) ** 2
    # Each group must hold enough points to be a face (one stray point is no wall).
    between[:, (m < SHEET_MIN_POINTS) | (k - m < SHEET_MIN_POINTS)] = -1.0
    best = np.argmax(between, axis=1)
    r = np.arange(hs.shape[0])
    eta = np.where(total > 0, between[r, best] / np.where(total > 0, total, 1.0), 0.0)
    gap = high_mean[r, best] - low_mean[r, best]
    cut = 0.5 * (hs[r, best] + hs[r, best + 1])
    own_low = 0.0 < cut
    mm = best + 1
    cnt = np.where(own_low, mm, k - mm).astype(np.float64)
    s1 = np.where(own_low, cs[r, best], cs[:, -1] - cs[r, best])
    s2 = np.where(own_low, cs2[r, best], cs2[:, -1] - cs2[r, best])
    var_own = np.maximum(s2 / cnt - (s1 / cnt) ** 2, 0.0)
    cnt_o = k - cnt
    s1_o, s2_o = cs[:, -1] - s1, cs2[:, -1] - s2
    var_other = np.maximum(s2_o / cnt_o - (s1_o / cnt_o) ** 2, 0.0)
    return eta, gap, cut, var_own, var_other


def sheet_split(points: np.ndarray, knn_idx: np.ndarray, spacing: float, k: int = SHEET_K,
                flatness: float = SHEET_FLATNESS, min_gap: float = SHEET_MIN_GAP,
                rows: np.ndarray | None = None):
    """Per point: is its k-NN patch two parallel faces, and where is the cut between them.

    The heights are taken along the normal of the patch and of its nearest half (the
    patch's plane is tilted when it holds a second face unevenly); the frame whose
    heights split best is kept, its plane refitted :data:`REFITS` times to the point's
    own group, and the heights split again. A few wall points whose patch is too uneven
    for either frame stay undetected (they keep their whole ball, as without the rule).

    Parameters
    ----------
    points : ndarray, shape (N, 3)
    knn_idx : ndarray of int, shape (N, K), K >= k
        Nearest neighbours, the point itself first.
    spacing : float
        The spacing unit h (a length).
    k : int
        Neighbours whose heights are split.
    flatness, min_gap : float
        :data:`SHEET_FLATNESS` and :data:`SHEET_MIN_GAP` (the latter in spacings).
    rows : ndarray of int, optional
        Only these points are split (the others are no wall, with their patch's normal
        left 0 and spread 0): :func:`wall_candidates`.

    Returns
    -------
    Walls, with
    wall : ndarray of bool, shape (N,)
        The patch is two faces.
    normal : ndarray, shape (N, 3)
        The normal of the own face's plane (the frame of the heights).
    cut : ndarray, shape (N,)
        Height, relative to the point and along ``normal``, between the two faces
        (meaningful where ``wall``); the point's own face is the side of height 0.
    spread : ndarray, shape (N,)
        RMS height of the point's own group about its mean where ``wall`` (a length),
        else of the whole patch.
    """
    k = min(k, knn_idx.shape[1])
    n = points.shape[0]
    normal = np.zeros((n, 3))
    wall = np.zeros(n, dtype=bool)
    cut = np.zeros(n)
    spread = np.zeros(n)
    todo = np.arange(n) if rows is None else np.asarray(rows, dtype=np.int64)
    if _backend.use_numba():  # compiled kernel; the code below is the reference
        _kernels().sheet_split_rows(np.ascontiguousarray(points, dtype=np.float64),
                                    kernel_ids(knn_idx), todo, int(k),
                                    float(spacing), float(flatness), float(min_gap),
                                    SHEET_MIN_POINTS, REFITS, wall, normal, cut, spread)
        return Walls(wall, normal, cut, spread)
    step = 100_000
    for s in range(0, todo.size, step):
        rows = todo[s : s + step]
        nb = points[knn_idx[rows, :k]] - points[rows][:, None, :]
        # Candidate frames: the plane of the patch and that of its nearest half (mostly the
        # point's own face; the patch's plane is tilted when it holds a second face
        # unevenly); the one whose heights split best is refined.
        cands = [_pca_normal(nb), _pca_normal(nb[:, : k // 2])]
        nrm = h = c = eta = None
        for cand in cands:
            hc = np.einsum("cki,ci->ck", nb, cand)
            ec, _, cc, _, _ = _best_split(hc)
            if nrm is None:
                nrm, h, c, eta = cand, hc, cc, ec
                continue
            better = ec > eta
            nrm = np.where(better[:, None], cand, nrm)
            h = np.where(better[:, None], hc, h)
            c, eta = np.where(better, cc, c), np.where(better, ec, eta)
        for _ in range(REFITS):  # refit the plane to the own group (the side of 0), split again
            own = np.where(c[:, None] > 0, h < c[:, None], h >= c[:, None])
            own[own.sum(axis=1) < 3] = True  # too few to fit a plane: keep the patch's
            nrm = _pca_normal(nb, own.astype(np.float64))
            h = np.einsum("cki,ci->ck", nb, nrm)
            _, _, c, _, _ = _best_split(h)
        _, gap, c, var_own, var_other = _best_split(h)
        limit = (flatness * gap) ** 2
        ok = (gap >= min_gap * spacing) & (var_own <= limit) & (var_other <= limit)
        normal[rows], wall[rows], cut[rows] = nrm, ok, c
        spread[rows] = np.sqrt(np.where(ok, var_own, h.var(axis=1)))
    return Walls(wall, normal, cut, spread)


def _split_reference(h: list[float], k: int):
    """Best split of sorted heights ``h``: (explained share, gap, cut, own group, other group)."""
    total = float(np.var(h))
    best, best_m = -1.0, SHEET_MIN_POINTS
    for m in range(SHEET_MIN_POINTS, k - SHEET_MIN_POINTS + 1):
        lo, hi = np.mean(h[:m]), np.mean(h[m:])
        between = (m / k) * (1 - m / k) * (hi - lo) ** 2
        if between > best:
            best, best_m = between, m
    lo, hi = h[:best_m], h[best_m:]
    cut = 0.5 * (h[best_m - 1] + h[best_m])
    eta = best / total if total > 0 else 0.0
    own, other = (lo, hi) if 0.0 < cut else (hi, lo)
    return eta, float(np.mean(hi) - np.mean(lo)), cut, own, other


def sheet_split_reference(points, knn_idx, spacing, k=SHEET_K, flatness=SHEET_FLATNESS, min_gap=SHEET_MIN_GAP):
    """:func:`sheet_split`, one point at a time with plain loops (the test reference)."""
    k = min(k, knn_idx.shape[1])
    n = points.shape[0]
    wall = np.zeros(n, dtype=bool)
    normal = np.zeros((n, 3))
    cut = np.zeros(n)
    spread = np.zeros(n)
    for i in range(n):
        nb = points[knn_idx[i, :k]]
        best = None
        for cand in (nb, nb[: k // 2]):
            d = cand - cand.mean(axis=0)
            nrm = np.linalg.eigh(d.T @ d)[1][:, 0]
            heights = [float((q - points[i]) @ nrm) for q in nb]
            eta, _, c, _, _ = _split_reference(sorted(heights), k)
            if best is None or eta > best[0]:
                best = (eta, nrm, heights, c)
        _, nrm, heights, c = best
        for _ in range(REFITS):
            own = [q for q, hq in zip(nb, heights) if (hq < c if c > 0 else hq >= c)]
            own = np.array(own if len(own) >= 3 else nb)
            d = own - own.mean(axis=0)
            nrm = np.linalg.eigh(d.T @ d)[1][:, 0]
            heights = [float((q - points[i]) @ nrm) for q in nb]
            c = _split_reference(sorted(heights), k)[2]
        heights = sorted(heights)
        _, gap, c, own_h, other_h = _split_reference(heights, k)
        ok = (gap >= min_gap * spacing and np.std(own_h) <= flatness * gap
              and np.std(other_h) <= flatness * gap)
        wall[i], normal[i], cut[i] = ok, nrm, c
        spread[i] = np.sqrt(np.var(own_h)) if ok else np.sqrt(np.var(heights))
    return Walls(wall, normal, cut, spread)


#: A wall patch holds >= SHEET_MIN_POINTS points of each face, SHEET_MIN_GAP apart, so its
#: plane residual is at least about sqrt(3/16 · 13/16) · 0.2 ≈ 0.078 spacings; the gate
#: takes half of that (room for uneven patches). Faces of clean parts read ~0.
WALL_GATE = 0.04


def wall_candidates(r16: np.ndarray, spacing: float) -> np.ndarray:
    """Points that may be on a thin wall, indices (M,): a 16-NN plane residual ``r16``
    >= :data:`WALL_GATE` spacings (the others' patches are too flat to hold two faces)."""
    return np.flatnonzero(r16 >= WALL_GATE * spacing)


def wall_rows_only(walls: Walls) -> Walls:
    """``walls`` for :func:`own_face_mask` alone: ``normal`` and ``cut`` kept at the wall
    points only, in fresh zero arrays (pages never written take no memory: the split
    wrote every candidate's row), ``spread`` dropped (the noise estimate read it)."""
    rows = np.flatnonzero(walls.wall)
    normal = np.zeros_like(walls.normal)
    cut = np.zeros_like(walls.cut)
    normal[rows] = walls.normal[rows]
    cut[rows] = walls.cut[rows]
    return Walls(walls.wall, normal, cut, None)


def own_face_mask(points: np.ndarray, indptr: np.ndarray, indices: np.ndarray,
                  wall: np.ndarray, normal: np.ndarray, cut: np.ndarray) -> np.ndarray:
    """Entries of the CSR balls that lie on their point's own face, shape (E,) of bool.

    Rows of points not on a wall keep every entry; a wall point keeps the neighbours on
    the side of ``cut`` that holds itself (height 0).
    """
    keep = np.ones(indices.size, dtype=bool)
    rows = np.flatnonzero(wall)
    if rows.size == 0:
        return keep
    if _backend.use_numba():  # compiled kernel; the code below is the reference
        _kernels().own_face_csr(np.ascontiguousarray(points, dtype=np.float64), np.asarray(indptr, dtype=np.int64),
                                np.asarray(indices, dtype=np.int32), np.asarray(wall, dtype=bool),
                                np.ascontiguousarray(normal, dtype=np.float64),
                                np.asarray(cut, dtype=np.float64), keep)
        return keep
    own = row_ids(indptr)
    sel = wall[own]
    e = np.flatnonzero(sel)
    i = own[e]
    h = np.einsum("ij,ij->i", points[indices[e]] - points[i], normal[i])
    keep[e] = np.where(cut[i] > 0, h < cut[i], h >= cut[i])
    return keep


def keep_entries(indptr: np.ndarray, indices: np.ndarray, keep: np.ndarray,
                 in_place: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """The CSR neighbourhoods with only the entries where ``keep`` (E,) is True.

    Rows lose the entries dropped (few: those of the wall points' other faces), so the
    row of each dropped entry is found by bisection instead of counting every entry
    (memory: no int64 copy of ``keep``; speed). ``in_place`` (numba backend, int64
    ``indptr``): the kept entries are moved to the front of ``indices`` and ``indptr``
    rewritten (the caller's arrays; the returned ids are a view of the first entries),
    instead of a new CSR beside the old (memory: ~0.4 GB of fresh pages at 10M points)."""
    if (in_place and _backend.use_numba() and indptr.dtype == np.int64 and indptr.flags.c_contiguous
            and indptr.flags.writeable and indices.flags.c_contiguous and indices.flags.writeable):
        if keep.all():
            return indptr, indices
        kept = _kernels().compact_csr(indptr, indices, np.ascontiguousarray(keep, dtype=bool))
        return indptr, indices[:kept]
    drop = np.flatnonzero(~keep)
    if drop.size == 0:
        return indptr, indices
    rows = np.searchsorted(indptr, drop, side="right") - 1  # the row holding entry e
    counts = np.diff(indptr) - np.bincount(rows, minlength=indptr.size - 1)
    new_ptr = np.zeros_like(indptr)
    np.cumsum(counts, out=new_ptr[1:])
    return new_ptr, indices[keep]


#: Neighbours of the wider own-face patch of :func:`face_noise` (the point itself first):
#: a thin wall's own face holds about half of them, twice the points of its 16-NN face.
FACE_K_WIDE = 32
#: (R_wide / R_near)² of pure Gaussian noise on a plane (as ``adaptive.NOISE_GROWTH``).
FACE_NOISE_GROWTH = 1.5


def _face_residuals(nb: np.ndarray, own: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """RMS distance of the ``own`` points of each patch (C, k, 3) to their least-squares
    plane, and their count, each (C,)."""
    w = own.astype(np.float64)
    cnt = w.sum(axis=1)
    safe = np.maximum(cnt, 1.0)
    mean = np.einsum("ck,cki->ci", w, nb) / safe[:, None]
    d = nb - mean[:, None, :]
    cov = np.einsum("ck,cki,ckj->cij", w, d, d) / safe[:, None, None]
    return np.sqrt(np.maximum(np.linalg.eigvalsh(cov)[:, 0], 0.0)), cnt


def face_noise(points: np.ndarray, walls: Walls, knn_wide: np.ndarray, rows: np.ndarray,
               k: int = SHEET_K) -> np.ndarray:
    """Noise of each wall point's own face with the face's curvature removed, shape (M,).

    A curved wall's own face is not flat: the spread of its heights (``walls.spread``)
    grows with the face's curvature, which the noise estimate then reads as noise
    (``tm_round``, a ring 1.4 spacings thick: 0.12 spacings of "noise" on a noise-free
    cloud). The cure is the two-scale estimate of :func:`featdet.levers.adaptive.estimate_noise_two_scale`
    on the own face alone: the residual R_a of the own-face points among the ``k``
    nearest and R_b of those among the ``FACE_K_WIDE`` nearest (``n_a``, ``n_b`` points);
    noise barely grows between the two (``R_b² ≈ 1.5 R_a²``), a curved face's residual
    grows like its area (``R ∝ n``), so ``b² = (R_b² − 1.5 R_a²)/(n_b² − 1.5 n_a²)`` and
    ``σ² = R_a² − n_a² b²``, clipped to ``[0, R_a²]``.

    Parameters
    ----------
    points : ndarray, shape (N, 3)
    walls : Walls
        :func:`sheet_split` of the cloud (its ``normal`` and ``cut`` give the own face).
    knn_wide : ndarray of int, shape (M, K), K > k
        Nearest neighbours of the points ``rows`` (each itself first).
    rows : ndarray of int, shape (M,)
        The wall points.

    Returns
    -------
    ndarray, shape (M,)
        σ of each row (a length).
    """
    rows = np.asarray(rows, dtype=np.int64)
    out = np.empty(rows.size)
    step = 50_000
    for s in range(0, rows.size, step):
        r = rows[s : s + step]
        nb = points[knn_wide[s : s + step]] - points[r][:, None, :]
        h = np.einsum("cki,ci->ck", nb, walls.normal[r])
        c = walls.cut[r][:, None]
        own = np.where(c > 0, h < c, h >= c)
        ra, na = _face_residuals(nb[:, :k], own[:, :k])
        rb, nb_cnt = _face_residuals(nb, own)
        ra2, rb2, g = ra * ra, rb * rb, FACE_NOISE_GROWTH
        denom = nb_cnt * nb_cnt - g * na * na
        b2 = np.where(denom > 0, (rb2 - g * ra2) / np.where(denom > 0, denom, 1.0), 0.0)
        out[s : s + step] = np.sqrt(np.clip(ra2 - na * na * b2, 0.0, ra2))
    return out


def face_noise_reference(points, walls, knn_wide, rows, k=SHEET_K):
    """:func:`face_noise`, one point at a time with plain loops (the test reference)."""
    out = []
    for row, i in zip(knn_wide, rows):
        faces = []
        for kk in (k, len(row)):
            nb = points[row[:kk]] - points[i]
            h = nb @ walls.normal[i]
            own = nb[h < walls.cut[i]] if walls.cut[i] > 0 else nb[h >= walls.cut[i]]
            d = own - own.mean(axis=0)
            lam = max(float(np.linalg.eigvalsh(d.T @ d / len(own))[0]), 0.0)
            faces.append((lam, float(len(own))))
        (ra2, na), (rb2, nb_) = faces
        denom = nb_ * nb_ - FACE_NOISE_GROWTH * na * na
        b2 = (rb2 - FACE_NOISE_GROWTH * ra2) / denom if denom > 0 else 0.0
        out.append(np.sqrt(min(max(ra2 - na * na * b2, 0.0), ra2)))
    return np.array(out)


def face_noise_bound(points: np.ndarray, walls: Walls, mode: str, tree=None) -> np.ndarray:
    """Per point, shape (N,): what bounds a thin-wall point's noise from its own face alone
    (``wall_noise``): its face's spread (``'spread'``), or that spread with the face's
    curvature removed (``'two_scale'``, :func:`face_noise`: a curved wall's face is not
    flat). Only wall points' values are read; the 33 neighbours are queried for them only."""
    if mode != "two_scale" or not walls.wall.any():
        return walls.spread
    rows = np.flatnonzero(walls.wall)
    out = walls.spread.copy()
    out[rows] = face_noise(points, walls, knn(points, FACE_K_WIDE + 1, tree, rows=rows), rows)
    return out

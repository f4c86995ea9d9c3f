"""Whole-region slabs: a noisy cloud the normal filter declines, its thin walls' two faces kept apart.

The ``declined_walls='slabs'`` lever (docs/method.md, twelfth pass). On a wall 1–3 spacings thick
the 17-NN PCA normals straddle both faces, so the normal filter's gate declines the cloud and the
clip projects both faces towards the mid-plane. A patch wider than the wall is thick (65 neighbours)
still reads the wall's normal (its faces are parallel): regions grown with those normals
(:func:`featdet.levers.faces.grow_regions`) hold both faces of a wall, and the heights of a whole
region tell two surfaces from one noisy face where 17 or 65 heights cannot (:func:`slab_faces`).
Every point then moves onto its own surface (:func:`slab_projected`).

The points no region surface took (edge strips, ribs, bosses) get a second, smaller-scale pass
of planes (:func:`strip_surfaces`); a point on a sheet's outline (a thin wall's rim, which the
65-NN regions take in) keeps its input position (:func:`outline_points`); and the
surfaces give ``face_edges``' face-pair lines (:func:`featdet.stages.declined_slabs`).
"""

from __future__ import annotations

import numpy as np

from .faces import (FACE_ANGLE, JOIN_NOISE, _design, _frame, _least_squares_plane, _quadric_fit,
                    _quadric_fit_residual, flatness_order, grow_regions, moved_onto, nearest_row_face)
#: ``declined_walls='slabs'``: the nearest neighbours whose PCA normal grows the slabs. On a wall
#: 1–3 spacings thick a patch wider than the wall is thick holds both faces, whose planes are
#: parallel: its PCA normal is the wall's (the seventh pass's 65-NN scale, docs/method.md).
SLAB_NEIGHBOURS = 65

#: Otsu's explained share of a region's heights (about its least-squares quadric) above which
#: they are read as two surfaces: one Gaussian face split at its optimum explains 2/π ≈ 0.64 of
#: its variance, 0.702 at its 90th percentile for 65 heights (eleventh pass); two faces 3σ apart
#: ~0.75. A region is at least :data:`SLAB_NEIGHBOURS` points, so the bound is conservative.
SLAB_SHARE = 0.70

#: The second, smaller-scale pass over the points no region surface took (edge strips, ribs and
#: bosses smaller than :data:`SLAB_NEIGHBOURS` points, and their noise tails; see docs/method.md,
#: thirteenth pass): the neighbours of its normals and growth among those points alone, and its
#: smallest face (one row of the detection's ``k_normals`` + 1 = 17 points: a plane has 3
#: parameters, so 17 heights leave 14 to test its RMS against √2 σ_f).
STRIP_NEIGHBOURS = 17

#: A point whose rows are at least this one-sided keeps its input position (:func:`outline_points`):
#: the centroid of points filling a half-disk of radius r lies 4r/(3π) from its centre, so on a
#: straight outline the centroid of the wide row lies 4/(3π)·(r_wide − r_row) beyond the row's.
OUTLINE_SHARE = 4.0 / (3.0 * np.pi)

#: The slabs replace the clipped projection only when two-surface regions hold at least this
#: share of the points: then the walls are what the normals' scatter declined (docs/method.md,
#: twelfth pass: the parts with walls hold 0.43–1.0 of their points on them, the others ≤ 0.09,
#: noisy ABC none, Fandisk ≤ 0.21).
SLAB_WALL_SHARE = 0.25

#: Row entries (points x row width) whose faces :func:`slab_moved` reads at a time: each costs ~230 B
#: of gathered fits and heights, so a chunk holds ~60 MB whatever the cloud's size (a slab tile's
#: memory is otherwise linear in its points, ``service.memory.SLAB_TILE_PER_POINT``).
JOIN_CHUNK_ENTRIES = 250_000


def otsu_share(values: np.ndarray) -> tuple[float, float]:
    """Otsu's two-group split of 1-D ``values`` (shape (M,), M ≥ 2), exact over every cut:
    the share of the variance the split explains (0 for constant values) and the cut."""
    s = np.sort(np.asarray(values, dtype=np.float64))
    n = s.size
    c = np.cumsum(s)
    k = np.arange(1, n)
    between = k * (n - k) / n**2 * (c[:-1] / k - (c[-1] - c[:-1]) / (n - k)) ** 2
    i = int(np.argmax(between))
    var = float(s.var())
    return (float(between[i]) / var if var > 0 else 0.0), float(0.5 * (s[i] + s[i + 1]))


def _two_sides(q: np.ndarray, cen: np.ndarray, frame: np.ndarray, cut: float, residual: np.ndarray,
               min_side: int, iterations: int = 3):
    """A region's points split between two surfaces: from Otsu's groups of ``residual``, each
    side's quadric fitted and every point given to the nearer one, ``iterations`` + 1 times.
    Returns (side (bool, True = upper), coef_upper, coef_lower) or None when a side has fewer
    than ``min_side`` points."""
    side = residual > cut
    loc = (q - cen) @ frame.T
    a = _design(loc[:, :2])
    for _ in range(iterations + 1):
        if side.sum() < min_side or (~side).sum() < min_side:
            return None
        up = np.linalg.lstsq(a[side], loc[side, 2], rcond=None)[0]
        low = np.linalg.lstsq(a[~side], loc[~side, 2], rcond=None)[0]
        side = np.abs(loc[:, 2] - a @ up) < np.abs(loc[:, 2] - a @ low)
    return side, up, low


def slab_faces(points: np.ndarray, label: np.ndarray, height: float, min_size: int,
               share: float = SLAB_SHARE, split_size: int = SLAB_NEIGHBOURS):
    """The faces of regions grown on a noisy cloud: each region one surface, or a slab of two.

    Each region of at least ``min_size`` points gets a least-squares plane and a quadric height
    field over it. When Otsu's split of the quadric's residuals explains more than ``share`` of
    their variance (:func:`otsu_share`; one Gaussian face explains ~2/π) the region is a slab:
    two surfaces, each fitted to its side (:func:`_two_sides`); otherwise one, refitted without
    its points beyond ``height`` (:func:`slab_surfaces`). The noise σ_f is read off these
    surfaces: 1.4826 × the median |residual| (:func:`surface_noise`; the cloud's σ̂ reads low
    under noise, 0.34 h for a true 0.39 h on ``prusa_fan-shroud``; a slab's one-surface fit would
    add its thickness). A surface is kept when its residual RMS is at most √2 σ_f: what it
    leaves unexplained is no larger than the noise (:func:`kept_surfaces`).

    Parameters
    ----------
    points : ndarray, shape (N, 3)
    label : ndarray of int, shape (N,)
        Region ids (:func:`~featdet.levers.faces.grow_regions`).
    height : float
    min_size : int
    share : float
    split_size : int
        Smallest region tested for two surfaces (Otsu's share needs enough heights).

    Returns
    -------
    face : ndarray of int64, shape (N,)
        The surface each point lies on, -1 for none.
    centroids, frames, coefs : ndarray, shapes (F, 3), (F, 3, 3), (F, 6)
        As :func:`featdet.levers.faces.face_planes`'s (a slab's two surfaces share their region's plane).
    partner : ndarray of int64, shape (F,)
        For a slab's side, the other side's surface; -1 for a one-surface region's (or a side
        whose other side was not kept).
    noise : float
        σ_f (0 without regions).
    """
    surfaces = slab_surfaces(points, label, height, min_size, share, split_size)
    noise = surface_noise([sf[4] for sf in surfaces])
    return (*kept_surfaces(points.shape[0], surfaces, noise), noise)


def strip_surfaces(points: np.ndarray, rows: np.ndarray, face: np.ndarray, cen: np.ndarray, frm: np.ndarray,
                   coef: np.ndarray, partner: np.ndarray, noise: float, height: float, k: int = STRIP_NEIGHBOURS,
                   min_size: int = STRIP_NEIGHBOURS):
    """The second, smaller-scale surface pass: planes fitted to the points of no surface.

    The first pass (:func:`slab_faces`) fits regions of at least :data:`SLAB_NEIGHBOURS` points
    grown with 65-NN normals; the edge strips, ribs and bosses narrower than that stay on no
    surface and keep their noise (docs/method.md, twelfth pass: 20–30 % of a walled part's
    points). With σ_f now known, the points of no surface (``face`` < 0) are regrown among
    themselves (:func:`~featdet.levers.faces.grow_regions` over their own ``k``-NN rows, by their
    own ``k``-NN PCA normals: the faces already fitted no longer pull their normals; linked only
    where they are neighbours in the whole cloud's ``rows``), and each
    region of at least ``min_size`` points gets a least-squares plane, refitted without its points
    beyond ``height``; a plane is kept by the first pass's rule, its residual RMS at most √2 σ_f
    (``noise``). Planes, not quadrics: a region of 17–64 points is a strip or a small flat face,
    and a quadric's 6 parameters would follow its noise.

    Parameters
    ----------
    points : ndarray, shape (N, 3)
    rows : ndarray of int, shape (N, k')
        The whole cloud's kNN rows (the point itself first).
    face, cen, frm, coef, partner
        :func:`slab_faces`' (or :func:`kept_surfaces`') surfaces.
    noise : float
        σ_f.
    height : float
        The growth's and the refit's height limit (as the first pass's).
    k, min_size : int

    Returns
    -------
    face, cen, frm, coef, partner
        The same with the new planes appended (a plane's quadric is 0; partner -1).
    """
    from ..neighbors import knn
    from .denoise import local_planes

    left = np.flatnonzero(face < 0)
    min_size = max(min_size, 3)
    if left.size < min_size or not noise > 0:
        return face, cen, frm, coef, partner
    sub = points[left]
    own = knn(sub, min(k, left.size))
    _, nrm = local_planes(sub, own)
    # The growth links two points of no surface only where they are neighbours in the whole cloud
    # (``rows``; an entry on a surface becomes the point itself): the noise tails beyond every
    # surface are sparse, and among themselves alone they would link across the faces they left.
    index = np.full(points.shape[0], -1, dtype=np.int64)
    index[left] = np.arange(left.size)
    linked = index[rows[left]]
    linked = np.where(linked >= 0, linked, np.arange(left.size)[:, None])
    label = grow_regions(sub, nrm, linked, flatness_order(nrm, own), height, float(np.cos(np.radians(FACE_ANGLE))))
    del own, nrm, linked, index
    counts = np.bincount(label[label >= 0])
    order = np.argsort(label, kind="stable")
    starts = np.searchsorted(label[order], np.arange(counts.size))
    limit = np.sqrt(2.0) * noise
    face = face.copy()
    cens, frames = [], []
    for r in np.flatnonzero(counts >= min_size):
        ids = order[starts[r] : starts[r] + counts[r]]
        q = sub[ids]
        c, nrm_r = _least_squares_plane(q)
        keep = np.abs((q - c) @ nrm_r) <= height
        if keep.sum() < min_size:
            continue
        c, nrm_r = _least_squares_plane(q[keep])
        if float(np.sqrt(np.mean(((q[keep] - c) @ nrm_r) ** 2))) > limit:
            continue
        face[left[ids[keep]]] = cen.shape[0] + len(cens)
        cens.append(c)
        frames.append(_frame(nrm_r))
    if not cens:
        return face, cen, frm, coef, partner
    m = len(cens)
    return (face, np.concatenate([cen, np.array(cens)]), np.concatenate([frm, np.array(frames)]),
            np.concatenate([coef, np.zeros((m, 6))]), np.concatenate([partner, np.full(m, -1, dtype=np.int64)]))


def slab_surfaces(points: np.ndarray, label: np.ndarray, height: float, min_size: int,
                  share: float = SLAB_SHARE, split_size: int = SLAB_NEIGHBOURS) -> list[tuple]:
    """:func:`slab_faces`' surfaces before the noise's test: a list of (ids, centroid, frame,
    coef, residuals, slab id) (slab id -1 for a one-surface region's; a slab's two sides share
    theirs). Every point is on at most one surface."""
    n = points.shape[0]
    if n == 0 or label.max(initial=-1) < 0:
        return []
    min_size = max(min_size, 6)
    order = np.argsort(label, kind="stable")
    counts = np.bincount(label[label >= 0])
    starts = np.searchsorted(label[order], np.arange(counts.size))
    fits = []
    for r in np.flatnonzero(counts >= min_size):
        ids = order[starts[r] : starts[r] + counts[r]]
        q = points[ids]
        c, nrm = _least_squares_plane(q)
        frame = _frame(nrm)
        coef, res = _quadric_fit(q, c, frame)
        fits.append((ids, q, c, frame, coef, res))
    surfaces = []  # (ids, centroid, frame, coef, residuals, slab side)
    for r, (ids, q, c, frame, coef, res) in enumerate(fits):
        split, cut = otsu_share(res) if ids.size >= split_size else (0.0, 0.0)
        two = _two_sides(q, c, frame, cut, res, split_size // 2) if split > share else None
        if two is not None:
            side, up, low = two
            for s, co in ((side, up), (~side, low)):
                surfaces.append((ids[s], c, frame, co, _quadric_fit_residual(q[s], c, frame, co), len(fits) + r))
            continue
        near = np.abs(res) <= height
        if near.sum() < min_size:
            continue
        coef, res = _quadric_fit(q[near], c, frame)
        surfaces.append((ids[near], c, frame, coef, res, -1))
    return surfaces


def surface_noise(residuals: list[np.ndarray]) -> float:
    """σ_f: 1.4826 × the median |residual| of every surface point (0 without any). A tiled run
    gathers its cores' residuals and takes the same median (:mod:`featdet.tiling.slabs`)."""
    gathered = np.concatenate(residuals) if residuals else np.zeros(0)
    return 1.4826 * float(np.median(np.abs(gathered))) if gathered.size else 0.0


def kept_surfaces(n: int, surfaces: list[tuple], noise: float):
    """The surfaces of :func:`slab_surfaces` whose residual RMS is at most √2 ``noise``:
    (face, centroids, frames, coefs, partner) as :func:`slab_faces` returns them."""
    face = np.full(n, -1, dtype=np.int64)
    limit = np.sqrt(2.0) * noise
    cens, frames, coefs, pair = [], [], [], []
    for ids, c, frame, coef, res, slab_id in surfaces:
        if float(np.sqrt(np.mean(res**2))) <= limit:
            face[ids] = len(cens)
            cens.append(c)
            frames.append(frame)
            coefs.append(coef)
            pair.append(slab_id)
    # A slab side's partner: the other kept side of its region (-1: one surface, or the other dropped).
    pair = np.array(pair, dtype=np.int64)
    partner = np.full(pair.size, -1, dtype=np.int64)
    for a in np.flatnonzero(pair >= 0):
        other = np.flatnonzero((pair == pair[a]) & (np.arange(pair.size) != a))
        partner[a] = other[0] if other.size else -1
    return (face, np.array(cens).reshape(-1, 3), np.array(frames).reshape(-1, 3, 3), np.array(coefs).reshape(-1, 6),
            partner)


def slab_projected(points: np.ndarray, rows: np.ndarray, noise: float, height: float,
                   wide_rows: np.ndarray | None = None, min_size: int | None = None,
                   strips: bool = True, outline: bool = True) -> tuple[np.ndarray, dict]:
    """A noisy cloud (one the normal filter declines) with each point moved onto its own surface,
    a thin wall's two faces kept apart.

    1. Normals: PCA over the ``wide_rows`` (default the :data:`SLAB_NEIGHBOURS` nearest): on a wall
       the patch holds both faces and its normal is the wall's (unsigned: both faces agree).
    2. Regions (:func:`~featdet.levers.faces.grow_regions` over ``rows``, normals within :data:`FACE_ANGLE` of the
       region's plane, heights within ``height``): a wall's region holds both of its faces.
    3. Surfaces (:func:`slab_faces`): one per region, or two where its heights are two groups;
       then (``strips``) planes over the points of none (:func:`strip_surfaces`).
    4. Each point of a surface moves onto it; a point of none joins the surface, among those of its
       row's points, nearest to it, if within :data:`JOIN_NOISE` σ_f (as :func:`featdet.levers.faces.face_projected`);
       (``outline``) a point on a sheet's outline keeps its input (:func:`outline_points`).

    Parameters
    ----------
    points : ndarray, shape (N, 3)
        The input (noisy) positions.
    rows : ndarray of int, shape (N, k)
        kNN rows, the point itself first.
    noise : float
        σ̂ of the cloud (a length): 0 returns the points as they are.
    height : float
        The growth's and the one-surface refit's height limit (the caller: ``denoise`` × σ̂).
    wide_rows : ndarray of int, shape (N, k'), optional
    min_size : int, optional
        Smallest region fitted; default :data:`SLAB_NEIGHBOURS`.
    strips : bool
        The second pass over the points of no surface (:func:`strip_surfaces`; in the defaults);
        False: the regions' surfaces alone.
    outline : bool
        The points on a sheet's outline keep their input positions (:func:`outline_points`; in
        the defaults).

    Returns
    -------
    moved : ndarray, shape (N, 3)
    info : dict
        ``faces`` (surfaces kept), ``slabs`` (of them, slab sides), ``strips`` (of them, the second
        pass's planes), ``outline`` (the share of points kept at their input as on an outline),
        ``share`` (points moved or kept on a surface), ``wall_share`` (of them, on a slab side),
        ``noise`` (σ_f); and the surfaces themselves, as :func:`featdet.levers.faces.face_projected`'s
        (``face_edges``' face-pair lines read them): ``face`` (shape (N,), the surface each point
        moved onto, -1 for none), ``centroids``, ``frames``, ``coefs``; ``fitted`` (shape (N,)): the
        surface each point was fitted to, before the points of none joined one (``declined_cut``'s null);
        ``partner`` (shape (F,)): each surface's other side, -1 for none (:func:`slab_faces`; the second pass's
        planes -1); ``rim`` (shape (N,) bool): the points kept at their input as on an outline
        (:func:`outline_points`; ``slab_labels`` reads both).
    """
    p = np.asarray(points, dtype=np.float64)
    n = p.shape[0]
    if not (noise > 0 and height > 0) or n == 0:
        return p.copy(), {"faces": 0, "slabs": 0, "strips": 0, "outline": 0.0, "share": 0.0, "wall_share": 0.0,
                          "noise": 0.0,
                          "face": np.full(n, -1, dtype=np.int64), "fitted": np.full(n, -1, dtype=np.int64),
                          "partner": np.zeros(0, dtype=np.int64), "rim": np.zeros(n, dtype=bool),
                          "centroids": np.zeros((0, 3)),
                          "frames": np.zeros((0, 3, 3)), "coefs": np.zeros((0, 6))}
    from ..neighbors import knn

    wide_rows = knn(p, min(SLAB_NEIGHBOURS, n)) if wide_rows is None else wide_rows
    wide_cen, nrm = wide_planes(p, wide_rows)
    label = slab_regions(p, rows, height, wide_rows, normals=nrm)
    keep = outline_points(p, rows, wide_rows, wide_cen, nrm) if outline else None
    del wide_cen, nrm
    face, cen, frm, coef, partner, noise_f = slab_faces(p, label, height,
                                                        SLAB_NEIGHBOURS if min_size is None else min_size)
    del label
    first = cen.shape[0]
    if strips:
        face, cen, frm, coef, partner = strip_surfaces(p, rows, face, cen, frm, coef, partner, noise_f, height)
    moved, on, sided, target = slab_moved(p, rows, face, cen, frm, coef, partner, noise_f, keep)
    return moved, {"faces": int(cen.shape[0]), "slabs": int(np.count_nonzero(partner >= 0)),
                   "strips": int(cen.shape[0] - first), "share": float(on.size / n),
                   "outline": 0.0 if keep is None else float(np.count_nonzero(keep) / n),
                   "wall_share": float(sided.size / n), "noise": noise_f,
                   "face": target, "fitted": face, "partner": partner,
                   "rim": np.zeros(n, dtype=bool) if keep is None else keep,
                   "centroids": cen, "frames": frm, "coefs": coef}


def slab_regions(points: np.ndarray, rows: np.ndarray, height: float,
                 wide_rows: np.ndarray | None = None, normals: np.ndarray | None = None) -> np.ndarray:
    """:func:`slab_projected`'s steps 1–2: the region id of each point (-1 for none), grown over
    ``rows`` with the PCA normals of ``wide_rows`` (default the :data:`SLAB_NEIGHBOURS` nearest;
    ``normals``: those normals, when the caller has them)."""
    if normals is None:
        normals = wide_planes(points, wide_rows)[1]
    return grow_regions(points, normals, rows, flatness_order(normals, rows), height,
                        float(np.cos(np.radians(FACE_ANGLE))))


def wide_planes(points: np.ndarray, wide_rows: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The centroids and PCA normals (each shape (N, 3)) of the ``wide_rows`` (default the
    :data:`SLAB_NEIGHBOURS` nearest of each point)."""
    from ..neighbors import knn
    from .denoise import local_planes

    wide_rows = knn(points, min(SLAB_NEIGHBOURS, points.shape[0])) if wide_rows is None else wide_rows
    return local_planes(points, wide_rows)


def outline_points(points: np.ndarray, rows: np.ndarray, wide_rows: np.ndarray, wide_centroids: np.ndarray,
                   normals: np.ndarray, share: float = OUTLINE_SHARE) -> np.ndarray:
    """The points on a sheet's outline (a wall's rim, a plate's edge or hole), shape (N,) bool.

    A region grown with 65-NN normals takes a thin wall's rim (a strip 1–3 spacings wide across the
    wall, whose wide normal is the wall's and whose heights lie within the slab) into the wall's
    region, and the slab split would move each rim point onto the nearer face: the rim, the second
    face of both its creases, would vanish (docs/method.md, thirteenth pass). A point's rows tell it:
    the offset, in the tangent plane of the wide normal, of the wide row's centroid from the row's
    (``rows``, the point itself first), against the rows' radii r (their farthest points' distances).
    Inside a sheet it is ~0 (noise); for a point on a straight outline, both rows filling half-disks,
    4/(3π)·(r_wide − r_row). A point at least that one-sided (``share``) is on or beyond an outline.

    Parameters
    ----------
    points : ndarray, shape (N, 3)
    rows, wide_rows : ndarray of int, shapes (N, k), (N, k') with k' > k
    wide_centroids, normals : ndarray, shape (N, 3)
        The wide rows' centroids and PCA normals (:func:`wide_planes`).
    share : float

    Returns
    -------
    ndarray of bool, shape (N,)
        All False when the wide rows are not wider (``k_normals`` + 1 ≥ 65: nothing to compare).
    """
    n = points.shape[0]
    out = np.zeros(n, dtype=bool)
    if wide_rows.shape[1] <= rows.shape[1]:
        return out
    step = max(1, (1 << 20) // max(wide_rows.shape[1], 1))
    for s in range(0, n, step):
        e = min(n, s + step)
        p = points[s:e]
        near = points[rows[s:e]]
        offset = wide_centroids[s:e] - near.mean(axis=1)
        nrm = normals[s:e]
        offset -= np.einsum("ij,ij->i", offset, nrm)[:, None] * nrm
        r_row = np.sqrt(((near - p[:, None, :]) ** 2).sum(axis=2).max(axis=1))
        del near
        r_wide = np.sqrt(((points[wide_rows[s:e]] - p[:, None, :]) ** 2).sum(axis=2).max(axis=1))
        # r_wide > r_row: coincident points (both rows at one position) have offset 0 ≥ 0, and are no outline.
        out[s:e] = (r_wide > r_row) & (np.linalg.norm(offset, axis=1) >= share * (r_wide - r_row))
    return out


def slab_moved(points: np.ndarray, rows: np.ndarray, face: np.ndarray, cen: np.ndarray, frm: np.ndarray,
               coef: np.ndarray, partner: np.ndarray, noise_f: float, keep: np.ndarray | None = None):
    """:func:`slab_projected`'s step 4: (moved, on, sided, target): the points moved onto their
    surfaces (a point of none onto its row's nearest within :data:`JOIN_NOISE` σ_f), the ids of the
    points moved and, of them, those moved onto a slab side whose other side was kept, and the
    surface each point moved onto (shape (N,), -1 for none). ``keep`` (shape (N,) bool, optional):
    points that keep their input position (:func:`outline_points`) though they count as on their
    surface (in ``on``, ``sided`` and ``target``: the gates and the face lines read them as before)."""
    target = face.copy()
    loose = np.flatnonzero(face < 0)
    if loose.size and cen.shape[0]:
        step = max(1, JOIN_CHUNK_ENTRIES // max(rows.shape[1], 1))
        for s in range(0, loose.size, step):
            ids = loose[s : s + step]
            pick = nearest_row_face(points[ids], face[rows[ids]], cen, frm, coef, JOIN_NOISE * noise_f)
            target[ids[pick >= 0]] = pick[pick >= 0]
    moved, on = moved_onto(points, target, cen, frm, coef)
    if keep is not None:
        moved[keep] = points[keep]
    return moved, on, on[partner[target[on]] >= 0], target

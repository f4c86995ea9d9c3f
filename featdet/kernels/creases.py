# Long file: the two-plane, three-plane and quadric kernels share the gather, the weighted plane fit and the 3x3 eigen solve; each mirrors one NumPy reference of featdet.levers.creases
"""Two- and three-plane fits and quadric residuals of kNN patches (behind featdet.levers.creases).

The same computation as :func:`featdet.levers.creases.two_plane_fit`,
:func:`~featdet.levers.creases.three_plane_fit` and
:func:`~featdet.levers.creases.quadric_residuals` (the NumPy reference), one row per
iteration in parallel, without the (rows, K, 3) temporaries: k-means on the unit
normals, the faces' least-squares planes (3x3 Jacobi eigen-decomposition instead of
LAPACK's), the refits by distance to the planes, and the 6-term quadric height field
solved by Gaussian elimination with partial pivoting. Values equal the reference's up
to round-off (tests/test_creases.py, tests/test_corners.py).

The three-plane kernel returns only decisions, so it flags (``unsure``) every row where
round-off could tip one: a choice between near-equal candidates (a seed, a group, a
plane), or a comparison within the margins below of its threshold; the caller takes
the reference's decisions there, and both backends label alike.
"""

from __future__ import annotations

import math

import numpy as np
from numba import prange

from ._jit import _JIT, _PJIT, njit
from .eigen import _eigvals3, _jacobi3, _min_eigvec3
from .normals import _offsets_covariance

#: Gap between the two smallest eigenvalues of a plane's covariance, relative to the
#: largest, at or below which a row is left to the NumPy reference (``unsure``): its normal
#: is not determined beyond round-off (a face of one or two points, or along a line).
UNSURE_GAP = 1e-8
#: Margins of the three-plane kernel's decisions, beyond the difference round-off makes between
#: it and the reference: for dot products of unit normals; for lengths, relative to the patch's
#: radius (planes whose eigenvalue gap passes UNSURE_GAP are known to ~1e-8 of it); for angles,
#: in degrees.
TIE_DOT = 1e-10
TIE_LENGTH = 1e-6
TIE_ANGLE = 1e-5
#: Ties (near-equal candidates) one run of the three-plane kernel follows, and runs over their
#: alternatives per row, beyond which the row is left to the reference.
MAX_TIES = 6
MAX_RUNS = 16
#: Seeds whose normals differ by at most this (each coordinate) are one alternative: they shift
#: every product downstream by ~1e-12, well within TIE_DOT.
SEED_MERGE = 1e-12


@njit(inline="always", **_JIT)
def _sorted_eig(a, v, order):
    """Jacobi eigen-decomposition of ``a`` (destroyed); ``order`` gets the indices of the
    eigenvalues (the diagonal of ``a``) in ascending order."""
    _jacobi3(a, v)
    i0, i1, i2 = 0, 1, 2
    if a[i1, i1] < a[i0, i0]:
        i0, i1 = i1, i0
    if a[i2, i2] < a[i1, i1]:
        i1, i2 = i2, i1
    if a[i1, i1] < a[i0, i0]:
        i0, i1 = i1, i0
    order[0], order[1], order[2] = i0, i1, i2


@njit(inline="always", **_JIT)
def _moments(nb, w, k, a, out):
    """Centroid (into out[3:6]) and covariance (into ``a``) of the points nb[t] with w[t] (0/1),
    as creases._weighted_plane sums them; returns their count (at least 1)."""
    cnt = 0.0
    cx = cy = cz = 0.0
    for t in range(k):
        if w[t]:
            cnt += 1.0
            cx += nb[t, 0]
            cy += nb[t, 1]
            cz += nb[t, 2]
    cnt = max(cnt, 1.0)
    cx /= cnt
    cy /= cnt
    cz /= cnt
    c00 = c01 = c02 = c11 = c12 = c22 = 0.0
    for t in range(k):
        if w[t]:
            dx, dy, dz = nb[t, 0] - cx, nb[t, 1] - cy, nb[t, 2] - cz
            c00 += dx * dx
            c01 += dx * dy
            c02 += dx * dz
            c11 += dy * dy
            c12 += dy * dz
            c22 += dz * dz
    a[0, 0], a[0, 1], a[0, 2] = c00 / cnt, c01 / cnt, c02 / cnt
    a[1, 0], a[1, 1], a[1, 2] = c01 / cnt, c11 / cnt, c12 / cnt
    a[2, 0], a[2, 1], a[2, 2] = c02 / cnt, c12 / cnt, c22 / cnt
    out[3], out[4], out[5] = cx, cy, cz
    return cnt


@njit(inline="always", **_JIT)
def _plane(nb, w, k, min_width2, a, v, order, out):
    """Plane of the points nb[t] with w[t] (0/1), as creases._weighted_plane: out = (normal
    (3), centroid (3), rms); rms inf where the second eigenvalue < min_width2."""
    cnt = _moments(nb, w, k, a, out)
    _sorted_eig(a, v, order)
    i0 = order[0]
    out[0], out[1], out[2] = v[0, i0], v[1, i0], v[2, i0]
    rms = math.sqrt(max(a[i0, i0], 0.0))
    out[6] = rms if a[order[1], order[1]] >= min_width2 else np.inf
    return cnt < 3.0 or _close(a[i0, i0], a[order[1], order[1]], a[order[2], order[2]])


@njit(inline="always", **_JIT)
def _close(l0, l1, l2):
    """The two smallest eigenvalues are too close for the eigenvector of the smallest to
    be known beyond round-off (then LAPACK's and Jacobi's differ)."""
    return l1 - l0 <= UNSURE_GAP * max(abs(l2), 1e-300)


@njit(inline="always", **_JIT)
def _unit3(x, y, z):
    s = max(math.sqrt(x * x + y * y + z * z), 1e-300)
    return x / s, y / s, z / s


@njit(inline="always", **_JIT)
def _plane_distance(nb, t, p):
    return abs((nb[t, 0] - p[3]) * p[0] + (nb[t, 1] - p[4]) * p[1] + (nb[t, 2] - p[5]) * p[2])


@njit(**_PJIT)
def two_plane_rows(points, normals, rows, nbr, spacing, cos_pure, iterations, refits, min_points, flatness,
                   off_plane, min_angle, min_width, crease, angle, distance, unsure):
    """featdet.levers.creases.two_plane_fit of every row: fills crease, angle (degrees) and
    distance (to the faces' intersection line; inf for parallel planes); unsure[s] where
    a plane fitted on the way is undetermined (:func:`_close`, fewer than 3 points): the
    caller recomputes those rows with the reference."""
    m, k = nbr.shape
    nch = min(m, 1024) if m > 0 else 1
    min_width2 = min_width * min_width * spacing * spacing
    for ch in prange(nch):
        nb = np.empty((k, 3))
        nn = np.empty((k, 3))
        in_a = np.empty(k, dtype=np.bool_)
        fa = np.empty(k, dtype=np.bool_)
        fb = np.empty(k, dtype=np.bool_)
        a3 = np.empty((3, 3))
        v3 = np.empty((3, 3))
        order = np.empty(3, dtype=np.int64)
        p1 = np.empty(7)
        p2 = np.empty(7)
        for s in range(ch * m // nch, (ch + 1) * m // nch):
            i = rows[s]
            for t in range(k):
                j = nbr[s, t]
                for c in range(3):
                    nb[t, c] = points[j, c] - points[i, c]
                    nn[t, c] = normals[j, c]
            # Seeds: the neighbour normal furthest from the point's, then the one furthest from it.
            best, ja = np.inf, 0
            for t in range(k):
                d = nn[t, 0] * normals[i, 0] + nn[t, 1] * normals[i, 1] + nn[t, 2] * normals[i, 2]
                if d < best:
                    best, ja = d, t
            ax, ay, az = nn[ja, 0], nn[ja, 1], nn[ja, 2]
            best, jb = np.inf, 0
            for t in range(k):
                d = nn[t, 0] * ax + nn[t, 1] * ay + nn[t, 2] * az
                if d < best:
                    best, jb = d, t
            bx, by, bz = nn[jb, 0], nn[jb, 1], nn[jb, 2]
            for _ in range(iterations):
                sax = say = saz = sbx = sby = sbz = 0.0
                for t in range(k):
                    da = nn[t, 0] * ax + nn[t, 1] * ay + nn[t, 2] * az
                    db = nn[t, 0] * bx + nn[t, 1] * by + nn[t, 2] * bz
                    if da >= db:
                        sax += nn[t, 0]
                        say += nn[t, 1]
                        saz += nn[t, 2]
                    else:
                        sbx += nn[t, 0]
                        sby += nn[t, 1]
                        sbz += nn[t, 2]
                ax, ay, az = _unit3(sax, say, saz)
                bx, by, bz = _unit3(sbx, sby, sbz)
            for t in range(k):
                da = nn[t, 0] * ax + nn[t, 1] * ay + nn[t, 2] * az
                db = nn[t, 0] * bx + nn[t, 1] * by + nn[t, 2] * bz
                fa[t] = da >= cos_pure and da >= db
                fb[t] = db >= cos_pure and db > da
            bad = _plane(nb, fa, k, min_width2, a3, v3, order, p1)
            bad |= _plane(nb, fb, k, min_width2, a3, v3, order, p2)
            for _ in range(refits):
                # Positions decide the faces: each neighbour goes to the plane it is nearer to.
                for t in range(k):
                    near = _plane_distance(nb, t, p1) <= _plane_distance(nb, t, p2)
                    fa[t] = near
                    fb[t] = not near
                bad |= _plane(nb, fa, k, min_width2, a3, v3, order, p1)
                bad |= _plane(nb, fb, k, min_width2, a3, v3, order, p2)
            unsure[s] = bad
            dot = p1[0] * p2[0] + p1[1] * p2[1] + p1[2] * p2[2]
            ang = math.degrees(math.acos(min(max(abs(dot), 0.0), 1.0)))
            off = 0.0
            na = nb_cnt = 0
            for t in range(k):
                off = max(off, min(_plane_distance(nb, t, p1), _plane_distance(nb, t, p2)))
                na += fa[t]
                nb_cnt += fb[t]
            crease[s] = (off <= off_plane * spacing and na >= min_points and nb_cnt >= min_points
                         and p1[6] <= flatness * spacing and p2[6] <= flatness * spacing and ang >= min_angle)
            angle[s] = ang
            # The line's point nearest to the origin (the row's point): x0 = α n1 + β n2.
            ux = p1[1] * p2[2] - p1[2] * p2[1]
            uy = p1[2] * p2[0] - p1[0] * p2[2]
            uz = p1[0] * p2[1] - p1[1] * p2[0]
            if math.sqrt(ux * ux + uy * uy + uz * uz) > 1e-6:
                d1 = p1[0] * p1[3] + p1[1] * p1[4] + p1[2] * p1[5]
                d2 = p2[0] * p2[3] + p2[1] * p2[4] + p2[2] * p2[5]
                g = 1.0 - dot * dot
                al = (d1 - d2 * dot) / g
                be = (d2 - d1 * dot) / g
                x = al * p1[0] + be * p2[0]
                y = al * p1[1] + be * p2[1]
                z = al * p1[2] + be * p2[2]
                distance[s] = math.sqrt(x * x + y * y + z * z)
            else:
                distance[s] = np.inf


@njit(inline="always", **_JIT)
def _dot_rows(x, t, y, j):
    return x[t, 0] * y[j, 0] + x[t, 1] * y[j, 1] + x[t, 2] * y[j, 2]


@njit(inline="always", **_JIT)
def _same_row(x, t, y, j, n):
    for c in range(n):
        if x[t, c] != y[j, c]:
            return False
    return True


@njit(inline="always", **_JIT)
def _seed_candidates(nn, k, key, tol, cand):
    """The rows of ``nn`` the reference may take as the seed of smallest ``key``: the smallest
    (first on ties) and every other within ``tol`` of it, those whose normals are within
    SEED_MERGE of one before them left out (an alternative the margins downstream cannot tell
    apart). Their count, negative when normals other than equal ones were left out."""
    best = 0
    for t in range(1, k):
        if key[t] < key[best]:
            best = t
    cand[0] = best
    n = 1
    fuzzy = False
    for t in range(k):
        if t != best and key[t] - key[best] <= tol:
            new = True
            for c in range(n):
                j = cand[c]
                close = (abs(nn[t, 0] - nn[j, 0]) <= SEED_MERGE and abs(nn[t, 1] - nn[j, 1]) <= SEED_MERGE
                         and abs(nn[t, 2] - nn[j, 2]) <= SEED_MERGE)
                if close:
                    fuzzy = fuzzy or not _same_row(nn, t, nn, j, 3)
                    new = False
                    break
            if new:
                cand[n] = t
                n += 1
    return -n if fuzzy else n


@njit(inline="always", **_JIT)
def _group_candidates(val, exact, rows, n, largest, tol, cand):
    """The groups the reference may give one neighbour, the largest (``largest``) or smallest
    of ``val`` (3,): the kernel's (first on ties), then every other within ``tol`` of it but
    those equal by construction to one before them (``exact`` candidates whose first ``n``
    entries of ``rows`` are equal: equal values on both backends, so the first is taken).
    Their count."""
    best = 0
    for j in range(1, 3):
        if (val[j] > val[best]) if largest else (val[j] < val[best]):
            best = j
    cand[0] = best
    m = 1
    for j in range(3):
        if j != best and abs(val[j] - val[best]) <= tol:
            twin = False
            for i in range(j):
                twin = twin or (exact[i] and exact[j] and _same_row(rows, i, rows, j, n))
            if not twin:
                cand[m] = j
                m += 1
    return m


#: Planes of two-point faces one row may take from LAPACK (``known``): each a covariance (6),
#: its eigenvector of the smallest eigenvalue (3) and its two smallest eigenvalues (2).
KNOWN_SLOTS = 8
#: Eigenvalue gap (relative to the largest) above which the corner kernel's faces take the closed
#: form (featdet.kernels.eigen) rather than Jacobi: their normal then errs by ~1e-10 at most.
FAST_GAP = 1e-3
KNOWN_WIDTH = 11


@njit(inline="always", **_JIT)
def _fit_face(nb, w, k, min_width2, a3, v3, order, p, known, nknown, need):
    """_plane of the points with w into ``p``, and whether it is the reference's: returns
    (status, exact).

    A face of none or one point has a zero covariance, whose eigenvectors both backends take
    as the identity (the plane x = 0 through its centroid); a face of two points a covariance
    of rank one summed as the reference sums it (two terms), whose plane LAPACK chooses: it is
    taken from ``known`` (status 2 and its covariance in ``need`` when not there). Either is
    then the reference's bit for bit (``exact``). Otherwise status 1 where the plane is not
    determined beyond round-off (:func:`_close`, or the second eigenvalue at ``min_width2``), 0
    where it is the reference's up to round-off."""
    cnt = _moments(nb, w, k, a3, p)
    if cnt == 2.0:
        for e in range(nknown):
            if (known[e, 0] == a3[0, 0] and known[e, 1] == a3[0, 1] and known[e, 2] == a3[0, 2]
                    and known[e, 3] == a3[1, 1] and known[e, 4] == a3[1, 2] and known[e, 5] == a3[2, 2]):
                p[0], p[1], p[2] = known[e, 6], known[e, 7], known[e, 8]
                p[6] = math.sqrt(max(known[e, 9], 0.0)) if known[e, 10] >= min_width2 else np.inf
                return 0, True
        need[0], need[1], need[2] = a3[0, 0], a3[0, 1], a3[0, 2]
        need[3], need[4], need[5] = a3[1, 1], a3[1, 2], a3[2, 2]
        return 2, False
    if cnt >= 3.0:  # closed form where the smallest eigenvalue is well apart (the vector to ~1e-10)
        a00, a01, a02, a11, a12, a22 = a3[0, 0], a3[0, 1], a3[0, 2], a3[1, 1], a3[1, 2], a3[2, 2]
        e0, e1, e2 = _eigvals3(a00, a01, a02, a11, a12, a22)
        if e1 - e0 > FAST_GAP * max(abs(e2), abs(e0)):  # False for NaN (near-equal eigenvalues)
            nx, ny, nz = _min_eigvec3(a00, a01, a02, a11, a12, a22, e0)
            if nx != 0.0 or ny != 0.0 or nz != 0.0:
                lam = (nx * (a00 * nx + a01 * ny + a02 * nz) + ny * (a01 * nx + a11 * ny + a12 * nz)
                       + nz * (a02 * nx + a12 * ny + a22 * nz))
                p[0], p[1], p[2] = nx, ny, nz
                p[6] = math.sqrt(max(lam, 0.0)) if e1 >= min_width2 else np.inf
                unsure = abs(e1 - min_width2) <= UNSURE_GAP * max(abs(e2), 1e-300)
                return (1 if unsure else 0), False
    _sorted_eig(a3, v3, order)
    i0, i1, i2 = order[0], order[1], order[2]
    p[0], p[1], p[2] = v3[0, i0], v3[1, i0], v3[2, i0]
    p[6] = math.sqrt(max(a3[i0, i0], 0.0)) if a3[i1, i1] >= min_width2 else np.inf
    if cnt < 2.0:
        return 0, True
    l0, l1, l2 = a3[i0, i0], a3[i1, i1], a3[i2, i2]
    unsure = _close(l0, l1, l2) or abs(l1 - min_width2) <= UNSURE_GAP * max(abs(l2), 1e-300)
    return (1 if unsure else 0), False


@njit(inline="always", **_JIT)
def _branch(q, ncand, choice, alts, nfixed):
    """The alternative a run takes at its q-th tie of ``ncand`` candidates: the one ``choice``
    prescribes for the first ``nfixed`` ties, else the first (recorded for the next runs)."""
    if q < nfixed:
        return choice[q]
    choice[q] = 0
    alts[q] = ncand
    return 0


@njit(inline="always", **_JIT)
def _tie_pick(q, ncand, maxq, choice, alts, nfixed):
    """(the alternative taken at the row's q-th tie of ``ncand`` candidates (:func:`_branch`), the
    next tie's index); (-1, q) once the row has had ``maxq`` ties: its run gives up."""
    if q == maxq:
        return -1, q
    return _branch(q, ncand, choice, alts, nfixed), q + 1


@njit(**_JIT)
def _corner_row(nb, nn, own, k, spacing, band, cos_pure, iterations, refits, min_points, flatness, off_plane,
                min_angle, min_width2, presence, tol, choice, alts, nfixed, known, nknown, need, key, cand, g, w,
                seed, exact, pl, pexact, val, dmin, cnt, a3, v3, order):
    """One run of three_plane_fit on one row (offsets ``nb``, normals ``nn``, the point's normal
    ``own``), taking at each tie (near-equal candidates) the alternative ``choice`` gives
    (:func:`_branch`). Returns (status, corner, near, number of ties): status 0 when sure, 2
    when a two-point face's plane is needed (:func:`_fit_face`), 1 where a plane is
    undetermined, a run meets more than len(choice) ties, or a value lies within its margin of
    a threshold that matters."""
    q = 0
    maxq = choice.size
    # Seeds: the normal furthest from the point's, the one furthest from it, the one furthest from both.
    for t in range(k):
        key[t] = nn[t, 0] * own[0] + nn[t, 1] * own[1] + nn[t, 2] * own[2]
    for j in range(3):
        if j == 1:
            for t in range(k):
                key[t] = _dot_rows(nn, t, seed, 0)
        elif j == 2:
            for t in range(k):
                key[t] = max(key[t], _dot_rows(nn, t, seed, 1))
        n = _seed_candidates(nn, k, key, TIE_DOT, cand)
        exact[j] = n > 0  # a copy of an input normal, unless near-equal ones were merged
        n = abs(n)
        pick = 0
        if n > 1:
            pick, q = _tie_pick(q, n, maxq, choice, alts, nfixed)
            if pick < 0:
                return 1, False, False, q
        for c in range(3):
            seed[j, c] = nn[cand[pick], c]
    for it in range(iterations + 1):  # the last pass only assigns the groups
        for t in range(k):
            for j in range(3):
                val[j] = _dot_rows(nn, t, seed, j)
            n = _group_candidates(val, exact, seed, 3, True, TIE_DOT, cand)
            pick = 0
            if n > 1:
                pick, q = _tie_pick(q, n, maxq, choice, alts, nfixed)
                if pick < 0:
                    return 1, False, False, q
            g[t] = cand[pick]
            if it == iterations:  # pure: within CREASE_PURITY of its group's normal
                d = val[g[t]]
                pure = d >= cos_pure
                if abs(d - cos_pure) <= TIE_DOT:
                    flip, q = _tie_pick(q, 2, maxq, choice, alts, nfixed)
                    if flip < 0:
                        return 1, False, False, q
                    pure = pure != (flip == 1)
                for j in range(3):
                    w[j, t] = g[t] == j and pure
        if it == iterations:
            break
        for j in range(3):
            sx = sy = sz = 0.0
            exact[j] = True
            for t in range(k):
                if g[t] == j:
                    sx += nn[t, 0]
                    sy += nn[t, 1]
                    sz += nn[t, 2]
                    exact[j] = False  # an empty group's seed is 0 on both backends
            seed[j, 0], seed[j, 1], seed[j, 2] = _unit3(sx, sy, sz)
    for _ in range(refits + 1):  # the last pass only reads the final planes' distances
        for j in range(3):
            status, pexact[j] = _fit_face(nb, w[j], k, min_width2, a3, v3, order, pl[j], known, nknown, need)
            if status:
                return status, False, False, q
        for t in range(k):
            for j in range(3):
                val[j] = _plane_distance(nb, t, pl[j])
            n = _group_candidates(val, pexact, pl, 6, False, tol, cand)
            pick = 0
            if n > 1:
                pick, q = _tie_pick(q, n, maxq, choice, alts, nfixed)
                if pick < 0:
                    return 1, False, False, q
            g[t] = cand[pick]
            dmin[t] = val[g[t]]
            for j in range(3):
                w[j, t] = g[t] == j
    # Each test below is taken at its threshold minus and plus the margin (lo, hi).
    off = 0.0
    cnt[:] = 0
    for t in range(k):
        off = max(off, dmin[t])
        cnt[g[t]] += 1
    ok_lo = off <= off_plane * spacing - tol
    ok_hi = off <= off_plane * spacing + tol
    for j in range(3):
        ok_lo &= cnt[j] >= min_points and pl[j, 6] <= flatness * spacing - tol
        ok_hi &= cnt[j] >= min_points and pl[j, 6] <= flatness * spacing + tol
    edge_lo = edge_hi = close_lo = close_hi = False
    for pair in range(3 if ok_hi else 0):
        p, r = (0, 1) if pair == 0 else ((0, 2) if pair == 1 else (1, 2))
        dot = pl[p, 0] * pl[r, 0] + pl[p, 1] * pl[r, 1] + pl[p, 2] * pl[r, 2]
        ang = math.degrees(math.acos(min(abs(dot), 1.0)))
        if ang < min_angle - TIE_ANGLE or math.sqrt(1.0 - min(dot * dot, 1.0)) <= 1e-6 + TIE_DOT:
            continue  # (the reference's planes meet where |n_p x n_r| > 1e-6: at 30 degrees, 0.5)
        # The line's foot (its point nearest to the row's point): x0 = α n_p + β n_r.
        d1 = pl[p, 0] * pl[p, 3] + pl[p, 1] * pl[p, 4] + pl[p, 2] * pl[p, 5]
        d2 = pl[r, 0] * pl[r, 3] + pl[r, 1] * pl[r, 4] + pl[r, 2] * pl[r, 5]
        gram = 1.0 - dot * dot
        al = (d1 - d2 * dot) / gram
        be = (d2 - d1 * dot) / gram
        x = al * pl[p, 0] + be * pl[r, 0]
        y = al * pl[p, 1] + be * pl[r, 1]
        z = al * pl[p, 2] + be * pl[r, 2]
        on_p = on_r = np.inf
        for t in range(k):
            if g[t] == p or g[t] == r:
                dd = math.sqrt((nb[t, 0] - x) ** 2 + (nb[t, 1] - y) ** 2 + (nb[t, 2] - z) ** 2)
                if g[t] == p:
                    on_p = min(on_p, dd)
                else:
                    on_r = min(on_r, dd)
        lo = ang >= min_angle + TIE_ANGLE and max(on_p, on_r) <= presence * spacing - tol
        hi = max(on_p, on_r) <= presence * spacing + tol
        foot = math.sqrt(x * x + y * y + z * z)
        edge_lo |= lo
        edge_hi |= hi
        close_lo |= lo and foot <= band - tol
        close_hi |= hi and foot <= band + tol
    corner_lo, near_lo = ok_lo and edge_lo, ok_lo and close_lo
    sure = corner_lo == (ok_hi and edge_hi) and near_lo == (ok_hi and close_hi)
    return 0 if sure else 1, corner_lo, near_lo, q


@njit(**_PJIT)
def three_plane_rows(points, normals, rows, nbr, spacing, band, cos_pure, iterations, refits, min_points,
                     flatness, off_plane, min_angle, min_width, presence, known, nknown, corner, near, status, need):
    """featdet.levers.creases.three_plane_fit of every row: fills corner and near where
    status[s] is 0 (sure); status 1 where the row's answer is not certain to be the
    reference's (see the module): the caller recomputes those rows with the reference; 2 where
    a two-point face's plane is wanted from LAPACK (its covariance in need[s]; the caller adds
    it to known[s] and runs the row again).

    Where a choice is a tie (candidates within round-off of each other), every alternative
    is run (depth first over the ties, at most MAX_RUNS runs of at most MAX_TIES ties each);
    the reference takes one of them, so the row is sure when all runs are and agree."""
    m = nbr.shape[0]
    nch = min(m, 1024) if m > 0 else 1
    for ch in prange(nch):
        _corner_rows(points, normals, rows, nbr, spacing, band, cos_pure, iterations, refits, min_points, flatness,
                     off_plane, min_angle, min_width, presence, known, nknown, corner, near, status, need,
                     ch * m // nch, (ch + 1) * m // nch)


@njit(**_JIT)
def three_plane_rows_serial(points, normals, rows, nbr, spacing, band, cos_pure, iterations, refits, min_points,
                            flatness, off_plane, min_angle, min_width, presence, known, nknown, corner, near, status,
                            need):
    """:func:`three_plane_rows` on one thread (a few rows: no parallel launch, whose idle
    threads would spin for longer than the rows take)."""
    _corner_rows(points, normals, rows, nbr, spacing, band, cos_pure, iterations, refits, min_points, flatness,
                 off_plane, min_angle, min_width, presence, known, nknown, corner, near, status, need, 0,
                 nbr.shape[0])


@njit(**_JIT)
def _corner_rows(points, normals, rows, nbr, spacing, band, cos_pure, iterations, refits, min_points, flatness,
                 off_plane, min_angle, min_width, presence, known, nknown, corner, near, status, need, lo, hi):
    """The rows lo..hi of :func:`three_plane_rows`."""
    k = nbr.shape[1]
    min_width2 = min_width * min_width * spacing * spacing
    nb = np.empty((k, 3))
    nn = np.empty((k, 3))
    own = np.empty(3)
    key = np.empty(k)
    cand = np.empty(k, dtype=np.int64)
    g = np.empty(k, dtype=np.int64)
    w = np.empty((3, k), dtype=np.bool_)
    seed = np.empty((3, 3))
    exact = np.empty(3, dtype=np.bool_)
    pl = np.empty((3, 7))
    pexact = np.empty(3, dtype=np.bool_)
    val = np.empty(3)
    dmin = np.empty(k)
    cnt = np.empty(3, dtype=np.int64)
    a3 = np.empty((3, 3))
    v3 = np.empty((3, 3))
    order = np.empty(3, dtype=np.int64)
    choice = np.zeros(MAX_TIES, dtype=np.int64)
    alts = np.zeros(MAX_TIES, dtype=np.int64)
    for s in range(lo, hi):
        i = rows[s]
        radius = 0.0
        for t in range(k):
            j = nbr[s, t]
            for c in range(3):
                nb[t, c] = points[j, c] - points[i, c]
                nn[t, c] = normals[j, c]
            radius = max(radius, math.sqrt(nb[t, 0] ** 2 + nb[t, 1] ** 2 + nb[t, 2] ** 2))
        for c in range(3):
            own[c] = normals[i, c]
        nfixed = 0
        status[s] = 1  # unless every run within MAX_RUNS is sure and agrees
        for run in range(MAX_RUNS):
            st, c1, n1, nties = _corner_row(nb, nn, own, k, spacing, band, cos_pure, iterations, refits,
                                            min_points, flatness, off_plane, min_angle, min_width2, presence,
                                            TIE_LENGTH * radius, choice, alts, nfixed, known[s], nknown[s],
                                            need[s], key, cand, g, w, seed, exact, pl, pexact, val, dmin, cnt,
                                            a3, v3, order)
            if st == 2:
                status[s] = 2
                break
            if st == 1 or (run > 0 and (c1 != corner[s] or n1 != near[s])):
                break
            corner[s], near[s] = c1, n1
            q = nties - 1  # the next alternative: the last tie with one left
            while q >= 0 and choice[q] + 1 >= alts[q]:
                q -= 1
            if q < 0:
                status[s] = 0
                break
            choice[q] += 1
            nfixed = q + 1


@njit(inline="always", **_JIT)
def _solve(m, b, n):
    """Solve m x = b (n x n, destroyed) in place into b: Gaussian elimination, partial pivoting."""
    for c in range(n):
        piv = c
        for r in range(c + 1, n):
            if abs(m[r, c]) > abs(m[piv, c]):
                piv = r
        if piv != c:
            for q in range(n):
                m[c, q], m[piv, q] = m[piv, q], m[c, q]
            b[c], b[piv] = b[piv], b[c]
        d = m[c, c]
        for r in range(c + 1, n):
            f = m[r, c] / d
            if f != 0.0:
                for q in range(c, n):
                    m[r, q] -= f * m[c, q]
                b[r] -= f * b[c]
    for c in range(n - 1, -1, -1):
        s = b[c]
        for q in range(c + 1, n):
            s -= m[c, q] * b[q]
        b[c] = s / m[c, c]


@njit(**_PJIT)
def quadric_rows(points, rows, nbr, out, unsure):
    """featdet.levers.creases.quadric_residuals of every row into out; unsure[s] where the
    patch's normal (its smallest eigenvalue's vector) is undetermined (:func:`_close`)."""
    m, k = nbr.shape
    nch = min(m, 1024) if m > 0 else 1
    for ch in prange(nch):
        e = np.empty((3, k))
        basis = np.empty((k, 6))
        w = np.empty(k)
        a3 = np.empty((3, 3))
        v3 = np.empty((3, 3))
        order = np.empty(3, dtype=np.int64)
        ata = np.empty((6, 6))
        rhs = np.empty(6)
        for s in range(ch * m // nch, (ch + 1) * m // nch):
            i = rows[s]
            for t in range(k):
                j = nbr[s, t]
                for c in range(3):
                    e[c, t] = points[j, c] - points[i, c]
            _offsets_covariance(e, k, a3)  # the patch's scatter, as the normals' PCA sums it
            _sorted_eig(a3, v3, order)
            iw, iv, iu = order[0], order[1], order[2]
            unsure[s] = _close(a3[iw, iw], a3[iv, iv], a3[iu, iu])
            for t in range(k):
                u = e[0, t] * v3[0, iu] + e[1, t] * v3[1, iu] + e[2, t] * v3[2, iu]
                v = e[0, t] * v3[0, iv] + e[1, t] * v3[1, iv] + e[2, t] * v3[2, iv]
                w[t] = e[0, t] * v3[0, iw] + e[1, t] * v3[1, iw] + e[2, t] * v3[2, iw]
                basis[t, 0], basis[t, 1], basis[t, 2] = 1.0, u, v
                basis[t, 3], basis[t, 4], basis[t, 5] = u * u, u * v, v * v
            trace = 0.0
            for p in range(6):
                for q in range(6):
                    acc = 0.0
                    for t in range(k):
                        acc += basis[t, p] * basis[t, q]
                    ata[p, q] = acc
                trace += ata[p, p]
                acc = 0.0
                for t in range(k):
                    acc += basis[t, p] * w[t]
                rhs[p] = acc
            ridge = trace * 1e-12 + 1e-300
            for p in range(6):
                ata[p, p] += ridge
            _solve(ata, rhs, 6)
            res = 0.0
            for t in range(k):
                r = w[t]
                for p in range(6):
                    r -= basis[t, p] * rhs[p]
                res += r * r
            out[s] = math.sqrt(res / k)
    return out

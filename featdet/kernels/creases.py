"""Two-plane fits and quadric residuals of kNN patches (behind featdet.levers.creases).

The same computation as :func:`featdet.levers.creases.two_plane_fit` and
:func:`~featdet.levers.creases.quadric_residuals` (the NumPy reference), one row per
iteration in parallel, without the (rows, K, 3) temporaries: two-means on the unit
normals, the faces' least-squares planes (3x3 Jacobi eigen-decomposition instead of
LAPACK's), the refits by distance to the planes, and the 6-term quadric height field
solved by Gaussian elimination with partial pivoting. Values equal the reference's up
to round-off (tests/test_creases.py).
"""

from __future__ import annotations

import math

import numpy as np
from numba import prange

from ._jit import _JIT, _PJIT, njit
from .eigen import _jacobi3

#: Gap between the two smallest eigenvalues of a plane's covariance, relative to the
#: largest, at or below which a row is left to the NumPy reference (``unsure``): its normal
#: is not determined beyond round-off (a face of one or two points, or along a line).
UNSURE_GAP = 1e-8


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
def _plane(nb, w, k, min_width2, a, v, order, out):
    """Plane of the points nb[t] with w[t] (0/1), as creases._weighted_plane: out = (normal
    (3), centroid (3), rms); rms inf where the second eigenvalue < min_width2."""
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
    _sorted_eig(a, v, order)
    i0 = order[0]
    out[0], out[1], out[2] = v[0, i0], v[1, i0], v[2, i0]
    out[3], out[4], out[5] = cx, cy, cz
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
        nb = np.empty((k, 3))
        basis = np.empty((k, 6))
        w = np.empty(k)
        a3 = np.empty((3, 3))
        v3 = np.empty((3, 3))
        order = np.empty(3, dtype=np.int64)
        ata = np.empty((6, 6))
        rhs = np.empty(6)
        for s in range(ch * m // nch, (ch + 1) * m // nch):
            i = rows[s]
            mx = my = mz = 0.0
            for t in range(k):
                j = nbr[s, t]
                for c in range(3):
                    nb[t, c] = points[j, c] - points[i, c]
                mx += nb[t, 0]
                my += nb[t, 1]
                mz += nb[t, 2]
            mx /= k
            my /= k
            mz /= k
            c00 = c01 = c02 = c11 = c12 = c22 = 0.0
            for t in range(k):
                dx, dy, dz = nb[t, 0] - mx, nb[t, 1] - my, nb[t, 2] - mz
                c00 += dx * dx
                c01 += dx * dy
                c02 += dx * dz
                c11 += dy * dy
                c12 += dy * dz
                c22 += dz * dz
            a3[0, 0], a3[0, 1], a3[0, 2] = c00, c01, c02
            a3[1, 0], a3[1, 1], a3[1, 2] = c01, c11, c12
            a3[2, 0], a3[2, 1], a3[2, 2] = c02, c12, c22
            _sorted_eig(a3, v3, order)
            iw, iv, iu = order[0], order[1], order[2]
            unsure[s] = _close(a3[iw, iw], a3[iv, iv], a3[iu, iu])
            for t in range(k):
                u = nb[t, 0] * v3[0, iu] + nb[t, 1] * v3[1, iu] + nb[t, 2] * v3[2, iu]
                v = nb[t, 0] * v3[0, iv] + nb[t, 1] * v3[1, iv] + nb[t, 2] * v3[2, iv]
                w[t] = nb[t, 0] * v3[0, iw] + nb[t, 1] * v3[1, iw] + nb[t, 2] * v3[2, iw]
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
                e = w[t]
                for p in range(6):
                    e -= basis[t, p] * rhs[p]
                res += e * e
            out[s] = math.sqrt(res / k)
    return out

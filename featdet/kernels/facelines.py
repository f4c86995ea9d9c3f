"""The noise-free crease test's lines of two faces (behind featdet.levers.facelines, ``crease_faces``).

:func:`line_rows` is :func:`featdet.levers.facelines.face_line_distance_numpy` one query row at a time
(the same steps: the feet on the two quadric faces, the tangent planes' line refitted at its foot,
the angle and presence tests), without the (rows, K, 3) temporaries. Its values equal the
reference's up to round-off; the row is flagged ``unsure`` where round-off could tip one of its
decisions (the lines' meeting, the 30° angle, a presence distance, or its distance against the
band): the caller takes the reference's answer there, so both backends label alike.
"""

from __future__ import annotations

import math

import numpy as np
from numba import prange

from ._jit import _JIT, _PJIT, njit
from .creases import _solve

#: Margin of a decision, relative (for lengths: to the cloud's coordinate scale), beyond the
#: difference round-off makes between the kernel and the reference, divided by the smallest
#: |n_a × n_b| of the pair's refits (the line's solve amplifies round-off by about its inverse).
TIE_REL = 1e-9


@njit(inline="always", **_JIT)
def _foot(p, f, centroids, frames, coefs, foot, nrm):
    """The foot of ``p`` on face ``f`` (into foot) and the face's unit normal there (into nrm),
    in world axes: featdet.levers.facelines.surface_feet."""
    dx = p[0] - centroids[f, 0]
    dy = p[1] - centroids[f, 1]
    dz = p[2] - centroids[f, 2]
    u = frames[f, 0, 0] * dx + frames[f, 0, 1] * dy + frames[f, 0, 2] * dz
    v = frames[f, 1, 0] * dx + frames[f, 1, 1] * dy + frames[f, 1, 2] * dz
    a, b, c, d, e, g = coefs[f, 0], coefs[f, 1], coefs[f, 2], coefs[f, 3], coefs[f, 4], coefs[f, 5]
    q = a * u * u + b * u * v + c * v * v + d * u + e * v + g
    l0 = -(2 * a * u + b * v + d)
    l1 = -(b * u + 2 * c * v + e)
    r = 1.0 / math.sqrt(l0 * l0 + l1 * l1 + 1.0)
    l0 *= r
    l1 *= r
    for j in range(3):
        foot[j] = centroids[f, j] + (frames[f, 0, j] * u + frames[f, 1, j] * v + frames[f, 2, j] * q)
        nrm[j] = l0 * frames[f, 0, j] + l1 * frames[f, 1, j] + r * frames[f, 2, j]


@njit(**_PJIT)
def line_rows(points, face, centroids, frames, coefs, ids, rows, reach, min_angle, refits, band, scale,
              edge, distance, unsure):
    """featdet.levers.facelines.face_line_distance_numpy of every query row s (point ids[s], neighbours
    rows[s]: int32 or int64, read as given) into edge[s], distance[s]; unsure[s] where round-off could tip a decision of the row
    (see the module), or its distance's against ``band`` (a length; inf: none)."""
    m = ids.shape[0]
    nch = min(m, 1024) if m > 0 else 1
    for ch in prange(nch):
        _line_rows(points, face, centroids, frames, coefs, ids, rows, reach, min_angle, refits, band, scale,
                   edge, distance, unsure, ch * m // nch, (ch + 1) * m // nch)


@njit(**_JIT)
def _line_rows(points, face, centroids, frames, coefs, ids, rows, reach, min_angle, refits, band, scale,
               edge, distance, unsure, lo, hi):
    """The rows lo..hi of :func:`line_rows`."""
    k = rows.shape[1]
    uniq = np.empty(k, dtype=np.int64)
    x = np.empty(3)
    p = np.empty(3)
    pa = np.empty(3)
    na = np.empty(3)
    pb = np.empty(3)
    nb = np.empty(3)
    u = np.empty(3)
    a3 = np.empty((3, 3))
    rhs = np.empty(3)
    for s in range(lo, hi):
        edge[s] = False
        distance[s] = np.inf
        unsure[s] = False
        # The row's distinct faces; none unless all its points lie on faces and two faces or more.
        nf = 0
        onall = True
        for t in range(k):
            f = face[rows[s, t]]
            if f < 0:
                onall = False
                break
            # Kept in descending order (the reference's order of the pairs and of each pair's faces).
            q = 0
            while q < nf and uniq[q] > f:
                q += 1
            if q < nf and uniq[q] == f:
                continue
            for r in range(nf, q, -1):
                uniq[r] = uniq[r - 1]
            uniq[q] = f
            nf += 1
        if not onall or nf < 2:
            continue
        i = ids[s]
        for c in range(3):
            x[c] = points[i, c]
        doubt = False
        best = np.inf
        for ia in range(nf):
            for ib in range(ia + 1, nf):
                fa, fb = uniq[ia], uniq[ib]
                for c in range(3):
                    p[c] = x[c]
                meet = False
                smin = 1.0
                for _ in range(refits + 1):
                    _foot(p, fa, centroids, frames, coefs, pa, na)
                    _foot(p, fb, centroids, frames, coefs, pb, nb)
                    u[0] = na[1] * nb[2] - na[2] * nb[1]
                    u[1] = na[2] * nb[0] - na[0] * nb[2]
                    u[2] = na[0] * nb[1] - na[1] * nb[0]
                    norm = math.sqrt(u[0] * u[0] + u[1] * u[1] + u[2] * u[2])
                    if abs(norm - 1e-6) <= TIE_REL / max(smin, 1e-6):
                        doubt = True  # the reference's cut between meeting and parallel
                    smin = min(smin, norm)
                    meet = norm > 1e-6
                    if not meet:
                        # The reference solves the identity: the next refit starts at x again.
                        for c in range(3):
                            p[c] = x[c]
                        continue
                    for c in range(3):
                        u[c] /= norm
                        a3[0, c] = na[c]
                        a3[1, c] = nb[c]
                        a3[2, c] = u[c]
                    rhs[0] = na[0] * pa[0] + na[1] * pa[1] + na[2] * pa[2]
                    rhs[1] = nb[0] * pb[0] + nb[1] * pb[1] + nb[2] * pb[2]
                    rhs[2] = u[0] * x[0] + u[1] * x[1] + u[2] * x[2]
                    _solve(a3, rhs, 3)
                    for c in range(3):
                        p[c] = rhs[c]
                if not meet:
                    continue
                tie = TIE_REL / max(smin, 1e-6)
                dot = min(abs(na[0] * nb[0] + na[1] * nb[1] + na[2] * nb[2]), 1.0)
                angle = math.degrees(math.acos(dot))
                if abs(angle - min_angle) <= tie * 180.0:
                    doubt = True
                if angle < min_angle:
                    continue
                # Presence: the nearest row point of each face to the line's foot.
                ga = np.inf
                gb = np.inf
                for t in range(k):
                    j = rows[s, t]
                    f = face[j]
                    if f != fa and f != fb:
                        continue
                    g = math.sqrt((points[j, 0] - p[0]) ** 2 + (points[j, 1] - p[1]) ** 2
                                  + (points[j, 2] - p[2]) ** 2)
                    if f == fa:
                        ga = min(ga, g)
                    else:
                        gb = min(gb, g)
                tol = tie * scale
                if abs(ga - reach) <= tol or abs(gb - reach) <= tol:
                    doubt = True
                if ga <= reach and gb <= reach:
                    edge[s] = True
                    d = math.sqrt((x[0] - p[0]) ** 2 + (x[1] - p[1]) ** 2 + (x[2] - p[2]) ** 2)
                    best = min(best, d)
                    if abs(d - band) <= tol:
                        doubt = True
        distance[s] = best
        unsure[s] = doubt

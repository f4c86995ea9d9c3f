"""The noise-free crease test's lines of two faces (behind featdet.levers.facelines, ``crease_faces``).

:func:`line_rows` is :func:`featdet.levers.facelines.face_line_distance_numpy` one query row at a time
(the same steps: the feet on the two quadric faces, the tangent planes' line refitted at its foot,
the angle and presence tests), without the (rows, K, 3) temporaries. Its values equal the
reference's up to round-off; the row is flagged ``unsure`` where round-off could tip one of its
decisions (the lines' meeting, the 30° angle, a presence distance, or its distance against the
band): the caller takes the reference's answer there, so both backends label alike.

:func:`smooth_rows` is :func:`featdet.levers.face_creases.smooth_rows_numpy` (``crease_faces_smooth``) the
same way: each pair's line as in :func:`line_rows`, then the fold test (both faces present at the line's
foot, their row points' offsets across the line on one side). A pair that surely clears the row decides
it whatever round-off does elsewhere; a row no pair surely clears is unsure when one pair's decision
(a refit's meeting, the angle, a presence distance, the sign of the fold product, the line's direction)
lies within round-off of its cut.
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


@njit(inline="always", **_JIT)
def _row_faces(face, rows, s, uniq):
    """Row s's distinct faces into uniq[:nf], in descending order (the reference's order of the pairs
    and of each pair's faces); nf, or 0 when a row point lies on no face."""
    nf = 0
    for t in range(rows.shape[1]):
        f = face[rows[s, t]]
        if f < 0:
            return 0
        q = 0
        while q < nf and uniq[q] > f:
            q += 1
        if q < nf and uniq[q] == f:
            continue
        for r in range(nf, q, -1):
            uniq[r] = uniq[r - 1]
        uniq[q] = f
        nf += 1
    return nf


@njit(inline="always", **_JIT)
def _row_start(points, face, ids, rows, s, uniq, x):
    """Row s's distinct faces into uniq[:nf] (:func:`_row_faces`) and, with two or more, its query point
    points[ids[s]] into x; nf."""
    nf = _row_faces(face, rows, s, uniq)
    if nf >= 2:
        i = ids[s]
        for c in range(3):
            x[c] = points[i, c]
    return nf


@njit(inline="always", **_JIT)
def _pair_curv(coefs, fa, fb):
    """2 max(|a|+|b|+|c|) of faces ``fa``, ``fb``'s quadrics: a foot moved by e turns their normals by
    up to about this times e (so a normal's round-off is ~ (1 + curv * scale) times its own)."""
    return 2.0 * max(abs(coefs[fa, 0]) + abs(coefs[fa, 1]) + abs(coefs[fa, 2]),
                     abs(coefs[fb, 0]) + abs(coefs[fb, 1]) + abs(coefs[fb, 2]))


@njit(inline="always", **_JIT)
def _pair_angle(na, nb):
    """The angle of unit normals na, nb in degrees, their sign aside (featdet.levers.facelines)."""
    dot = min(abs(na[0] * nb[0] + na[1] * nb[1] + na[2] * nb[2]), 1.0)
    return math.degrees(math.acos(dot))


@njit(inline="always", **_JIT)
def _presence(points, face, rows, s, fa, fb, p, ra, rb):
    """The nearest row point of faces ``fa`` and ``fb`` in row s to the line's foot p: (ga, gb); the
    sums of their offsets from p into ra, rb (the fold test's)."""
    for c in range(3):
        ra[c] = 0.0
        rb[c] = 0.0
    ga = np.inf
    gb = np.inf
    for t in range(rows.shape[1]):
        j = rows[s, t]
        f = face[j]
        if f != fa and f != fb:
            continue
        d0 = points[j, 0] - p[0]
        d1 = points[j, 1] - p[1]
        d2 = points[j, 2] - p[2]
        g = math.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
        if f == fa:
            ga = min(ga, g)
            ra[0] += d0
            ra[1] += d1
            ra[2] += d2
        else:
            gb = min(gb, g)
            rb[0] += d0
            rb[1] += d1
            rb[2] += d2
    return ga, gb


@njit(**_JIT)
def _row_scratch(k):
    """The scratch arrays of a chunk of rows (:func:`_line_rows`, :func:`_smooth_rows`), allocated once a
    chunk: uniq (k,) int64, a row's distinct faces; x, the query point; p, the line's foot; pa, na, pb, nb,
    the faces' feet and normals; u, the line's direction; a3 (3, 3) and rhs, the foot's solve; ra, rb, the
    faces' summed offsets (all (3,) float64 but uniq and a3)."""
    return (np.empty(k, dtype=np.int64), np.empty(3), np.empty(3), np.empty(3), np.empty(3), np.empty(3),
            np.empty(3), np.empty(3), np.empty((3, 3)), np.empty(3), np.empty(3), np.empty(3))


@njit(inline="always", **_JIT)
def _cross(na, nb, u):
    """na × nb into u; its norm."""
    u[0] = na[1] * nb[2] - na[2] * nb[1]
    u[1] = na[2] * nb[0] - na[0] * nb[2]
    u[2] = na[0] * nb[1] - na[1] * nb[0]
    return math.sqrt(u[0] * u[0] + u[1] * u[1] + u[2] * u[2])


@njit(inline="always", **_JIT)
def _pair_line(x, fa, fb, centroids, frames, coefs, refits, scale, p, pa, na, pb, nb, u, a3, rhs):
    """The line of faces ``fa``, ``fb`` near ``x`` (featdet.levers.facelines._pair_lines): its foot into
    p, the surfaces' unit normals at the last foot but one into na, nb (their feet into pa, pb; u, a3,
    rhs scratch). Returns whether the faces meet (the last refit's), the smallest |n_a × n_b| of the
    refits whose solves the foot carries (those since the last that did not meet: it restarts the foot at
    x), whether round-off could tip a refit's cut between meeting and parallel (``meet_unsure``: its
    margin widened by ``grow``), and ``grow`` = 1 + curv * scale (:func:`_pair_curv`; the normals' turn
    over the foot's round-off, which grows with the coordinates' size: the callers' margins read it too)."""
    grow = 1.0 + _pair_curv(coefs, fa, fb) * scale
    for c in range(3):
        p[c] = x[c]
    meet = False
    meet_unsure = False
    smin = 1.0
    for _ in range(refits + 1):
        _foot(p, fa, centroids, frames, coefs, pa, na)
        _foot(p, fb, centroids, frames, coefs, pb, nb)
        norm = _cross(na, nb, u)
        if abs(norm - 1e-6) <= TIE_REL * grow / max(smin, 1e-6):
            meet_unsure = True  # the reference's cut between meeting and parallel
        meet = norm > 1e-6
        if not meet:
            # The reference solves the identity: the next refit starts at x again, exactly (no round-off
            # of the earlier solves carried).
            for c in range(3):
                p[c] = x[c]
            smin = 1.0
            continue
        smin = min(smin, norm)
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
    return meet, smin, meet_unsure, grow


@njit(**_PJIT)
def line_rows(points, face, centroids, frames, coefs, ids, rows, reach, min_angle, refits, band, scale,
              edge, distance, unsure):
    """featdet.levers.facelines.face_line_distance_numpy of every query row s (point ids[s], neighbours
    rows[s]: int32 or int64, read as given) into edge[s], distance[s]; unsure[s] where round-off could tip a
    decision of the row (see the module), or its distance's against ``band`` (a length; inf: none)."""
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
    uniq, x, p, pa, na, pb, nb, u, a3, rhs, ra, rb = _row_scratch(k)
    for s in range(lo, hi):
        edge[s] = False
        distance[s] = np.inf
        unsure[s] = False
        nf = _row_start(points, face, ids, rows, s, uniq, x)
        if nf < 2:
            continue
        doubt = False
        best = np.inf
        for ia in range(nf):
            for ib in range(ia + 1, nf):
                fa, fb = uniq[ia], uniq[ib]
                meet, smin, meet_unsure, grow = _pair_line(x, fa, fb, centroids, frames, coefs, refits, scale, p, pa,
                                                           na, pb, nb, u, a3, rhs)
                doubt |= meet_unsure
                if not meet:
                    continue
                tie = TIE_REL / max(smin, 1e-6)
                angle = _pair_angle(na, nb)
                if abs(angle - min_angle) <= tie * grow * 180.0:  # the normals' round-off, turn at the foot's too
                    doubt = True
                if angle < min_angle:
                    continue
                # Presence: the nearest row point of each face to the line's foot.
                ga, gb = _presence(points, face, rows, s, fa, fb, p, ra, rb)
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


@njit(**_PJIT)
def smooth_rows(points, face, centroids, frames, coefs, ids, rows, reach, min_angle, refits, scale, out, unsure):
    """featdet.levers.face_creases.smooth_rows_numpy of every query row s (point ids[s], neighbours
    rows[s]: int32 or int64, read as given) into out[s]; unsure[s] where round-off could tip a decision
    the answer rests on (a refit's meeting, a pair's 30° angle, a face's presence within ``reach`` of the
    line's foot, the sign of the fold test's product; see the module)."""
    m = ids.shape[0]
    nch = min(m, 1024) if m > 0 else 1
    for ch in prange(nch):
        _smooth_rows(points, face, centroids, frames, coefs, ids, rows, reach, min_angle, refits, scale, out, unsure,
                     ch * m // nch, (ch + 1) * m // nch)


@njit(**_JIT)
def _smooth_rows(points, face, centroids, frames, coefs, ids, rows, reach, min_angle, refits, scale, out, unsure,
                 lo, hi):
    """The rows lo..hi of :func:`smooth_rows`."""
    k = rows.shape[1]
    uniq, x, p, pa, na, pb, nb, u, a3, rhs, ra, rb = _row_scratch(k)
    for s in range(lo, hi):
        out[s] = False
        unsure[s] = False
        nf = _row_start(points, face, ids, rows, s, uniq, x)
        if nf < 2:
            continue
        # Smooth unless a pair surely clears the row (then round-off elsewhere does not matter);
        # unsure when no pair does and one of them might.
        smooth = True
        doubt = False
        for ia in range(nf):
            if not smooth:
                break
            for ib in range(ia + 1, nf):
                fa, fb = uniq[ia], uniq[ib]
                meet, smin, meet_unsure, grow = _pair_line(x, fa, fb, centroids, frames, coefs, refits, scale, p, pa,
                                                           na, pb, nb, u, a3, rhs)
                if meet_unsure:  # a refit's meeting within round-off of the cut: the reference's foot may be another
                    doubt = True
                    continue
                if not meet:  # parallel faces: no line
                    continue
                tie = TIE_REL / max(smin, 1e-6)
                angle = _pair_angle(na, nb)
                if abs(angle - min_angle) <= tie * grow * 180.0:  # the normals' round-off, turn at the foot's too
                    doubt = True
                    continue
                if angle >= min_angle:
                    smooth = False  # a sharp pair
                    break
                # The fold test: both faces near the line's foot, and their row points' offsets from it,
                # summed per face and taken across the line, not opposite.
                ga, gb = _presence(points, face, rows, s, fa, fb, p, ra, rb)
                tol = tie * scale
                if ga > reach + tol or gb > reach + tol:
                    continue  # a face surely away from the foot: no fold
                _foot(p, fa, centroids, frames, coefs, pa, na)
                _foot(p, fb, centroids, frames, coefs, pb, nb)
                lnorm = _cross(na, nb, u)
                # Round-off of the line's unit direction: the normals' own, and their turn over the foot's
                # (tie * scale) at the faces' curvature, over |n_a × n_b|.
                el = tie * grow / max(lnorm, 1e-300)
                if el >= 0.1:  # the line's direction undetermined within round-off
                    doubt = True
                    continue
                for c in range(3):
                    u[c] /= lnorm
                # Both faces near the foot (or one within round-off of the limit: then the fold decides
                # whether that matters).
                near = ga <= reach - tol and gb <= reach - tol
                pra = ra[0] * u[0] + ra[1] * u[1] + ra[2] * u[2]
                prb = rb[0] * u[0] + rb[1] * u[1] + rb[2] * u[2]
                sa = 0.0
                sb = 0.0
                fold = 0.0
                for c in range(3):
                    ac = ra[c] - pra * u[c]
                    bc = rb[c] - prb * u[c]
                    sa += ac * ac
                    sb += bc * bc
                    fold += ac * bc
                sa = math.sqrt(sa)
                sb = math.sqrt(sb)
                # Round-off of each side: of its k offsets (lengths) and of the line's direction.
                ea = k * tol + 2.0 * el * math.sqrt(ra[0] * ra[0] + ra[1] * ra[1] + ra[2] * ra[2])
                eb = k * tol + 2.0 * el * math.sqrt(rb[0] * rb[0] + rb[1] * rb[1] + rb[2] * rb[2])
                if abs(fold) > ea * sb + eb * sa + ea * eb and fold < 0.0:
                    continue  # opposite sides: the faces continue each other, near the foot or not
                if abs(fold) <= ea * sb + eb * sa + ea * eb or not near:
                    doubt = True
                    continue
                smooth = False  # one side: a wedge sharper than 150 degrees
                break
        if not smooth:
            continue
        if doubt:
            unsure[s] = True
        else:
            out[s] = True

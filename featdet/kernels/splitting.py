"""The splitting of neighbourhoods (behind featdet.splitting.split_sweep): brute force
over the halves for short rows (vectorised), the azimuth sweep for long ones.
"""

from __future__ import annotations

import math

import numpy as np
from numba import prange

from ._jit import _JIT, _PJIT, njit
from .sort import _sort_keys

_AXIS_TOL = 1e-9  # as featdet.splitting
_QBITS = 40  # azimuths quantised to 40 bits: one full turn is _FULL
_FULL = np.int64(1) << _QBITS
_HALF = np.int64(1) << (_QBITS - 1)
_POS_BITS = 22  # split keys: azimuth << 22 | position (rows below 4M entries)
_QSCALE = float(np.int64(1) << (_QBITS - 2))  # diamond angle in [0, 4) -> [0, 2**40)


@njit(inline="always", **_JIT)
def _diamond(x, y):
    """A monotone stand-in for the angle of (x, y) in [0, 4): quarter turn = 1.

    Exactly +2 (mod 4) for (-x, -y), so half-turn windows are windows of width 2.
    """
    if y >= 0.0:
        if x >= 0.0:
            return y / (x + y)
        return 1.0 - x / (y - x)
    if x < 0.0:
        return 2.0 - y / (-x - y)
    return 3.0 + x / (x - y)


@njit(fastmath={"reassoc", "nsz"}, **_JIT)  # not inlined: SIMD sums; no FMA contraction,
def _half_sums(xs, ys, hs, mo, xj, yj):  # so the side of j itself is exactly 0, as below
    """Sums of heights and counts of the two closed halves cut by the plane of j."""
    sp = 0.0
    sm = 0.0
    cp = 0
    cm = 0
    for q in range(mo):
        side = xj * ys[q] - yj * xs[q]
        sp += hs[q] if side >= 0.0 else 0.0
        sm += hs[q] if side <= 0.0 else 0.0
        cp += side >= 0.0
        cm += side <= 0.0
    return sp, cp, sm, cm


@njit(inline="always", **_JIT)
def _best_half_brute(xs, ys, hs, mo, ax_sum, ax_cnt):
    """(j, +1 or -1) of the first half of largest value, O(mo^2) (short rows)."""
    best = -1.0
    wj = 0
    wsign = 1.0
    for j in range(mo):
        sp, cp, sm, cm = _half_sums(xs, ys, hs, mo, xs[j], ys[j])
        val = abs(sp + ax_sum) / (cp + ax_cnt)
        if val > best:
            best = val
            wj = j
            wsign = 1.0
        val = abs(sm + ax_sum) / (cm + ax_cnt)
        if val > best:
            best = val
            wj = j
            wsign = -1.0
    return wj, wsign


#: Rows of at most this many off-axis neighbours are split by brute force (O(K^2) but
#: vectorised, cheaper than sorting below ~100), longer ones by the azimuth sweep.
SPLIT_BRUTE_MAX = 96


def split_rows(points, normals, indptr, indices, mask, rows, kmax, new_mask, brute_max=None):
    """featdet.splitting.split_sweep (see _split_rows)."""
    brute_max = SPLIT_BRUTE_MAX if brute_max is None else int(brute_max)
    return _split_rows(points, normals, indptr, indices, mask, rows, kmax, new_mask, brute_max)


@njit(**_PJIT)
def _split_rows(points, normals, indptr, indices, mask, rows, kmax, new_mask, brute_max):
    """The splitting of featdet.splitting.split_sweep, one row per iteration.

    Rows with at most ``brute_max`` off-axis neighbours evaluate every half by its
    definition (the side of p_q for the plane of p_j is the sign of
    (a x u_j).u_q = x_j y_q - y_j x_q in the basis e1, e2; points on the plane in
    both halves), which for short rows is cheaper than sorting. Longer rows sweep,
    as the NumPy sweep: axis through p_i and c_i (n_i when they coincide), azimuths
    around it quantised to 2**40 steps per turn, each neighbour p_j's two halves the
    closed half-turn windows starting and ending at its azimuth (points on the axis
    in both), the first maximum of |sum of heights| / count in entry order ("+"
    before "-"). The azimuth is the diamond angle of (u.e1, u.e2), not atan2: the
    same order and the same half-turns, 5x cheaper. Windows come from prefix sums
    over the azimuth-sorted, doubled circle, their ends found by two pointers.
    """
    nr = rows.size
    nch = min(nr, 1024) if nr > 0 else 1
    posmask = (np.int64(1) << _POS_BITS) - 1
    for ch in prange(nch):
        km = max(kmax, 1)
        ent = np.empty(km, dtype=np.int64)
        d = np.empty((km, 3))
        hgt = np.empty(km)
        onax = np.empty(km, dtype=np.bool_)
        offi = np.empty(km, dtype=np.int64)
        ck = np.empty(km, dtype=np.int64)
        cv = np.empty(km, dtype=np.int64)
        keys2 = np.empty(2 * km, dtype=np.int64)
        pref = np.empty(2 * km + 1)
        wlp = np.empty(km, dtype=np.int64)
        whp = np.empty(km, dtype=np.int64)
        wlm = np.empty(km, dtype=np.int64)
        whm = np.empty(km, dtype=np.int64)
        xs = np.empty(km)
        ys = np.empty(km)
        hs = np.empty(km)
        for t in range(ch * nr // nch, (ch + 1) * nr // nch):
            i = rows[t]
            m = 0
            for e in range(indptr[i], indptr[i + 1]):
                if mask[e]:
                    ent[m] = e
                    m += 1
            if m == 0:
                continue
            px, py, pz = points[i, 0], points[i, 1], points[i, 2]
            sx = sy = sz = 0.0
            scale2 = 0.0
            for a in range(m):
                j = indices[ent[a]]
                dx = points[j, 0] - px
                dy = points[j, 1] - py
                dz = points[j, 2] - pz
                d[a, 0] = dx
                d[a, 1] = dy
                d[a, 2] = dz
                sx += dx
                sy += dy
                sz += dz
                scale2 = max(scale2, dx * dx + dy * dy + dz * dz)
            scale = math.sqrt(scale2)
            ox, oy, oz = sx / m, sy / m, sz / m
            nx, ny, nz = normals[i, 0], normals[i, 1], normals[i, 2]
            length = math.sqrt(ox * ox + oy * oy + oz * oz)
            if length > _AXIS_TOL * scale:
                ax, ay, az = ox / length, oy / length, oz / length
            else:
                ax, ay, az = nx, ny, nz
            # basis e1, e2 with e1 x e2 = axis (as splitting.tangent_basis)
            if abs(ax) < 0.9:
                hx, hy, hz = 1.0, 0.0, 0.0
            else:
                hx, hy, hz = 0.0, 1.0, 0.0
            e1x = ay * hz - az * hy
            e1y = az * hx - ax * hz
            e1z = ax * hy - ay * hx
            e1n = math.sqrt(e1x * e1x + e1y * e1y + e1z * e1z)
            e1x /= e1n
            e1y /= e1n
            e1z /= e1n
            e2x = ay * e1z - az * e1y
            e2y = az * e1x - ax * e1z
            e2z = ax * e1y - ay * e1x
            ax_sum = 0.0
            ax_cnt = 0
            mo = 0
            tol2 = (_AXIS_TOL * scale) ** 2  # |u| <= tol, compared squared
            for a in range(m):
                dx, dy, dz = d[a, 0], d[a, 1], d[a, 2]
                da = dx * ax + dy * ay + dz * az
                ux = dx - da * ax
                uy = dy - da * ay
                uz = dz - da * az
                h = dx * nx + dy * ny + dz * nz
                hgt[a] = h
                if ux * ux + uy * uy + uz * uz <= tol2:
                    onax[a] = True
                    ax_sum += h
                    ax_cnt += 1
                else:
                    onax[a] = False
                    u1 = ux * e1x + uy * e1y + uz * e1z
                    u2 = ux * e2x + uy * e2y + uz * e2z
                    xs[mo] = u1
                    ys[mo] = u2
                    hs[mo] = h
                    if brute_max < kmax:  # rows may be long: azimuth keys for the sweep
                        dia = _diamond(u1, u2)
                        qq = np.int64(math.floor(dia * _QSCALE))
                        qq = min(max(qq, np.int64(0)), _FULL - 1)
                        ck[mo] = (qq << _POS_BITS) | mo  # unique keys: a stable order by azimuth
                    offi[mo] = a
                    mo += 1
            if mo == 0:
                continue  # no plane is defined: the row keeps its neighbourhood
            if mo <= brute_max:
                # Short rows: every half by its definition, side = (a x u_j).u_q (exact ties).
                wj, wsign = _best_half_brute(xs, ys, hs, mo, ax_sum, ax_cnt)
                xj, yj = xs[wj], ys[wj]
                for a in range(m):
                    new_mask[ent[a]] = onax[a]
                for o in range(mo):
                    side = xj * ys[o] - yj * xs[o]
                    if side * wsign >= 0.0:
                        new_mask[ent[offi[o]]] = True
                continue
            _sort_keys(ck, mo)
            for p in range(mo):
                cv[p] = ck[p] & posmask  # position (entry order) of the p-th by azimuth
            acc = 0.0
            pref[0] = 0.0
            for p in range(2 * mo):
                sp_ = p - mo if p >= mo else p
                keys2[p] = (ck[sp_] >> _POS_BITS) + (_FULL if p >= mo else 0)
                acc += hgt[offi[cv[sp_]]]
                pref[p + 1] = acc
            n2 = 2 * mo
            lo_p = 0
            hi_p = 0
            lo_m = 0
            hi_m = 0
            for s_ in range(mo):
                qj = keys2[s_]
                while keys2[lo_p] < qj:
                    lo_p += 1
                while hi_p < n2 and keys2[hi_p] <= qj + _HALF:
                    hi_p += 1
                while lo_m < n2 and keys2[lo_m] < qj + _HALF:
                    lo_m += 1
                while hi_m < n2 and keys2[hi_m] <= qj + _FULL:
                    hi_m += 1
                o = cv[s_]
                wlp[o] = lo_p
                whp[o] = hi_p
                wlm[o] = lo_m
                whm[o] = hi_m
            best = -1.0
            blo = 0
            bhi = 0
            for o in range(mo):  # entry order
                val = abs(pref[whp[o]] - pref[wlp[o]] + ax_sum) / (whp[o] - wlp[o] + ax_cnt)
                if val > best:
                    best = val
                    blo = wlp[o]
                    bhi = whp[o]
                val = abs(pref[whm[o]] - pref[wlm[o]] + ax_sum) / (whm[o] - wlm[o] + ax_cnt)
                if val > best:
                    best = val
                    blo = wlm[o]
                    bhi = whm[o]
            for a in range(m):
                new_mask[ent[a]] = onax[a]
            for p in range(blo, bhi):
                sp_ = p - mo if p >= mo else p
                new_mask[ent[offi[cv[sp_]]]] = True
    return new_mask

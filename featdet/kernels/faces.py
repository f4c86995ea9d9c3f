"""Region growing of near-coplanar points over kNN rows, the seeds' order and the faces' fits
(behind featdet.levers.faces)."""

from __future__ import annotations

import math

import numpy as np
from numba import prange

from ._jit import _JIT, _PJIT, njit
from .eigen import _min_eig3
from .sort import _radix_argsort


@njit(**_JIT)
def grow_regions(points, normals, rows, width, order, height, cos_min):
    """:func:`featdet.levers.faces.grow_regions_reference` over the first ``width`` columns of ``rows``
    (int32 or int64: no copy), compiled (same steps, same order)."""
    n = points.shape[0]
    k = width
    label = np.full(n, -1, dtype=np.int64)
    queue = np.empty(n, dtype=np.int64)
    a = np.empty((3, 3))
    v = np.empty((3, 3))
    region = 0
    test_normals = cos_min > 0.0  # |n_j·n_R| < cos_min can hold only then (crease_faces: 0, no normal read)
    for t in range(n):
        seed = order[t]
        if label[seed] >= 0:
            continue
        ox, oy, oz = points[seed, 0], points[seed, 1], points[seed, 2]
        nx, ny, nz = normals[seed, 0], normals[seed, 1], normals[seed, 2]
        cx = cy = cz = 0.0
        s1x = s1y = s1z = 0.0
        s00 = s01 = s02 = s11 = s12 = s22 = 0.0
        m = 1
        fitted = 1
        label[seed] = region
        head = 0
        tail = 0
        queue[tail] = seed
        tail += 1
        while head < tail:
            i = queue[head]
            head += 1
            for c in range(k):
                j = rows[i, c]
                if label[j] >= 0:
                    continue
                if test_normals and abs(normals[j, 0] * nx + normals[j, 1] * ny + normals[j, 2] * nz) < cos_min:
                    continue
                qx = points[j, 0] - ox
                qy = points[j, 1] - oy
                qz = points[j, 2] - oz
                if abs((qx - cx) * nx + (qy - cy) * ny + (qz - cz) * nz) > height:
                    continue
                label[j] = region
                s1x += qx
                s1y += qy
                s1z += qz
                s00 += qx * qx
                s01 += qx * qy
                s02 += qx * qz
                s11 += qy * qy
                s12 += qy * qz
                s22 += qz * qz
                m += 1
                queue[tail] = j
                tail += 1
                if m >= 2 * fitted and m >= 8:
                    cx, cy, cz = s1x / m, s1y / m, s1z / m
                    a[0, 0] = s00 / m - cx * cx
                    a[0, 1] = a[1, 0] = s01 / m - cx * cy
                    a[0, 2] = a[2, 0] = s02 / m - cx * cz
                    a[1, 1] = s11 / m - cy * cy
                    a[1, 2] = a[2, 1] = s12 / m - cy * cz
                    a[2, 2] = s22 / m - cz * cz
                    _, ex, ey, ez = _min_eig3(a, v)
                    if ex * nx + ey * ny + ez * nz < 0:
                        ex, ey, ez = -ex, -ey, -ez
                    nx, ny, nz = ex, ey, ez
                    fitted = m
        region += 1
    return label


@njit(**_PJIT)
def row_agreement(normals, rows, width, out):
    """out[i] = mean over c < ``width`` of |n_i · n_rows[i, c]|: featdet.levers.faces.flatness_order's
    key (rows int32 or int64; only the first ``width`` columns read)."""
    for i in prange(rows.shape[0]):
        s = 0.0
        for c in range(width):
            j = rows[i, c]
            s += abs(normals[j, 0] * normals[i, 0] + normals[j, 1] * normals[i, 1] + normals[j, 2] * normals[i, 2])
        out[i] = s / width


@njit(**_JIT)
def key_position_order(key, points):
    """``np.lexsort((z, y, x, -key))`` of int64 ``key`` (N,) and ``points`` (N, 3): a stable sort by
    descending key, then each run of equal keys by x, each run of equal (key, x) by y, then by z.

    Each run's coordinates are gathered into a contiguous buffer before its sort: a plane's run
    holds most of the cloud, and comparing ``points[order[i]]`` rows scattered over it misses the
    cache at every step (stable sorts throughout: a stable sort has one result)."""
    n = key.size
    order = _descending_key_order(key)
    start = np.zeros(n + 1, dtype=np.bool_)  # start[t]: order[t] begins a run of equal (key, ...)
    start[0] = True
    start[n] = True
    multi = False
    for t in range(1, n):
        if key[order[t]] != key[order[t - 1]]:
            start[t] = True
        else:
            multi = True
    buf = np.empty(n)
    ids = np.empty(n, dtype=np.int64)
    for d in range(3):
        if not multi:
            break
        multi = False
        lo = 0
        while lo < n:
            hi = lo + 1
            while not start[hi]:
                hi += 1
            if 1 < hi - lo <= RUN_INSERTION_MAX:  # a short run: a stable insertion sort in place
                for t in range(lo, hi):
                    v = points[order[t], d]
                    o = order[t]
                    r = t
                    while r > lo and buf[r - 1] > v:
                        buf[r] = buf[r - 1]
                        order[r] = order[r - 1]
                        r -= 1
                    buf[r] = v
                    order[r] = o
                for t in range(lo + 1, hi):
                    if buf[t] != buf[t - 1]:
                        start[t] = True
                    else:
                        multi = True
            elif hi - lo > 1:
                for t in range(lo, hi):
                    buf[t] = points[order[t], d]
                    ids[t] = order[t]
                perm = _run_order(buf, lo, hi)
                for t in range(hi - lo):
                    order[lo + t] = ids[lo + perm[t]]
                prev = buf[lo + perm[0]]
                for t in range(1, hi - lo):
                    v = buf[lo + perm[t]]
                    if v != prev:
                        start[lo + t] = True
                    else:
                        multi = True
                    prev = v
            lo = hi
    return order


#: Longest run of equal keys :func:`key_position_order` sorts by insertion (most runs off the planes
#: hold one to a few points: no merge sort's allocation each).
RUN_INSERTION_MAX = 16
#: Runs of equal keys from which :func:`_run_order` sorts by radix, not by merge sort (a plane's
#: run holds most of the cloud: ~3x faster there; a radix pass costs its 2¹¹ counts in a short run).
RUN_RADIX_MIN = 4096


@njit(**_JIT)
def _run_order(buf, lo, hi):
    """``np.argsort(buf[lo:hi], kind="mergesort")`` of finite floats (the one stable order: -0.0 and
    0.0 equal, as compared): from :data:`RUN_RADIX_MIN` values, the stable LSD radix sort
    (:func:`featdet.kernels.sort._radix_argsort`) of their order-preserving integer keys."""
    m = hi - lo
    if m < RUN_RADIX_MIN:
        return np.argsort(buf[lo:hi], kind="mergesort")
    vals = np.empty(m)
    for t in range(m):
        vals[t] = buf[lo + t] + 0.0  # -0.0 -> 0.0: equal floats, equal keys
    bits = vals.view(np.uint64)
    sign = np.uint64(1) << np.uint64(63)
    ukey = np.empty(m, dtype=np.uint64)
    umin = ~np.uint64(0)
    umax = np.uint64(0)
    for t in range(m):
        b = bits[t]
        u = ~b if b & sign else b | sign  # unsigned order of u = the floats' order
        ukey[t] = u
        umin = min(umin, u)
        umax = max(umax, u)
    if umax - umin >= sign:  # the keys' span does not fit a non-negative int64
        return np.argsort(buf[lo:hi], kind="mergesort")
    key = np.empty(m, dtype=np.int64)
    for t in range(m):
        key[t] = np.int64(ukey[t] - umin)
    return _radix_argsort(key)[0]


@njit(**_JIT)
def _descending_key_order(key):
    """``np.argsort(-key, kind="stable")`` of int64 ``key``: a counting sort when the keys span
    few values (the flatness keys: 2**20 + 1 at most), else a merge sort."""
    n = key.size
    if n == 0:
        return np.empty(0, dtype=np.int64)
    kmin = kmax = key[0]
    for i in range(1, n):  # (not key.min(): an ndarray method loads Numba's registries with the kernel)
        kmin = min(kmin, key[i])
        kmax = max(kmax, key[i])
    span = kmax - kmin + 1
    if span <= 0 or span > 4 * n + 2**21:  # (span <= 0: overflow)
        return np.argsort(-key, kind="mergesort")
    count = np.zeros(span + 1, dtype=np.int64)
    for i in range(n):
        count[kmax - key[i] + 1] += 1
    for b in range(1, span + 1):
        count[b] += count[b - 1]
    order = np.empty(n, dtype=np.int64)
    for i in range(n):
        b = kmax - key[i]
        order[count[b]] = i
        count[b] += 1
    return order


@njit(inline="always", **_JIT)
def _plane(points, ids, lo, hi, keep, a, v):
    """Centroid and unit normal (smallest eigenvector of the scatter about the centroid) of the
    points ids[lo:hi] with keep[.] True; returns (m, cx, cy, cz, nx, ny, nz)."""
    m = 0
    cx = cy = cz = 0.0
    for t in range(lo, hi):
        if keep[t]:
            i = ids[t]
            cx += points[i, 0]
            cy += points[i, 1]
            cz += points[i, 2]
            m += 1
    cx /= m
    cy /= m
    cz /= m
    s00 = s01 = s02 = s11 = s12 = s22 = 0.0
    for t in range(lo, hi):
        if keep[t]:
            i = ids[t]
            dx = points[i, 0] - cx
            dy = points[i, 1] - cy
            dz = points[i, 2] - cz
            s00 += dx * dx
            s01 += dx * dy
            s02 += dx * dz
            s11 += dy * dy
            s12 += dy * dz
            s22 += dz * dz
    a[0, 0] = s00 / m
    a[0, 1] = a[1, 0] = s01 / m
    a[0, 2] = a[2, 0] = s02 / m
    a[1, 1] = s11 / m
    a[1, 2] = a[2, 1] = s12 / m
    a[2, 2] = s22 / m
    _, nx, ny, nz = _min_eig3(a, v)
    return m, cx, cy, cz, nx, ny, nz


@njit(**_PJIT)
def fit_faces(points, ids, starts, counts, height, noise, min_size, sign, tie,
              centroids, frames, coefs, rms, status, keep):
    """featdet.levers.faces.face_planes' fits of every region r (its points ids[starts[r]:starts[r] +
    counts[r]]: the plane, the refit over its points within ``height``, the frame, the quadric by
    Householder QR on the scaled design) into the r-th rows of centroids (R, 3), frames (R, 3, 3),
    coefs (R, 6), rms (R,), and keep (N,, by position in ``ids``: on the refit). status[r]: 0 no face,
    1 a face, 2 unsure (a keep or rms decision within ``tie`` of its limit, or a design too ill-conditioned
    for the QR to match the reference's least squares: the caller fits it by the reference)."""
    for r in prange(starts.size):
        lo = starts[r]
        hi = lo + counts[r]
        status[r] = 0
        if counts[r] < min_size:
            continue
        a = np.empty((3, 3))
        v = np.empty((3, 3))
        for t in range(lo, hi):
            keep[t] = True
        _, cx, cy, cz, nx, ny, nz = _plane(points, ids, lo, hi, keep, a, v)
        unsure = False
        kept = 0
        for t in range(lo, hi):
            i = ids[t]
            h = abs((points[i, 0] - cx) * nx + (points[i, 1] - cy) * ny + (points[i, 2] - cz) * nz)
            keep[t] = h <= height
            kept += keep[t]
            if abs(h - height) <= tie:
                unsure = True
        if kept < min_size:
            status[r] = 2 if unsure else 0
            continue
        m, cx, cy, cz, nx, ny, nz = _plane(points, ids, lo, hi, keep, a, v)
        if nx * sign[0] + ny * sign[1] + nz * sign[2] < 0:
            nx, ny, nz = -nx, -ny, -nz
        # The splitting's tangent basis: e1 = n × x̂ (n × ŷ where |n_x| ≥ 0.9), e2 = n × e1.
        if abs(nx) < 0.9:
            e1x, e1y, e1z = 0.0, nz, -ny
        else:
            e1x, e1y, e1z = -nz, 0.0, nx
        r1 = math.sqrt(e1x * e1x + e1y * e1y + e1z * e1z)
        e1x, e1y, e1z = e1x / r1, e1y / r1, e1z / r1
        e2x = ny * e1z - nz * e1y
        e2y = nz * e1x - nx * e1z
        e2z = nx * e1y - ny * e1x
        uvw = np.empty((m, 3))
        su = sv = 0.0
        t2 = 0
        for t in range(lo, hi):
            if keep[t]:
                i = ids[t]
                dx = points[i, 0] - cx
                dy = points[i, 1] - cy
                dz = points[i, 2] - cz
                uvw[t2, 0] = e1x * dx + e1y * dy + e1z * dz
                uvw[t2, 1] = e2x * dx + e2y * dy + e2z * dz
                uvw[t2, 2] = nx * dx + ny * dy + nz * dz
                su = max(su, abs(uvw[t2, 0]))
                sv = max(sv, abs(uvw[t2, 1]))
                t2 += 1
        su = su if su > 0 else 1.0
        sv = sv if sv > 0 else 1.0
        # Least squares of w on (û², ûv̂, v̂², û, v̂, 1), û = u / su, v̂ = v / sv: Householder QR.
        d = np.empty((m, 6))
        b = np.empty(m)
        for t in range(m):
            uu = uvw[t, 0] / su
            vv = uvw[t, 1] / sv
            d[t, 0] = uu * uu
            d[t, 1] = uu * vv
            d[t, 2] = vv * vv
            d[t, 3] = uu
            d[t, 4] = vv
            d[t, 5] = 1.0
            b[t] = uvw[t, 2]
        diag = np.empty(6)
        for j in range(6):
            nrm = 0.0
            for t in range(j, m):
                nrm += d[t, j] * d[t, j]
            nrm = math.sqrt(nrm)
            alpha = -nrm if d[j, j] >= 0 else nrm
            diag[j] = alpha
            if nrm == 0.0:
                continue
            d[j, j] -= alpha
            vv2 = 0.0
            for t in range(j, m):
                vv2 += d[t, j] * d[t, j]
            if vv2 == 0.0:
                continue
            for c in range(j + 1, 6):
                s = 0.0
                for t in range(j, m):
                    s += d[t, j] * d[t, c]
                s *= 2.0 / vv2
                for t in range(j, m):
                    d[t, c] -= s * d[t, j]
            s = 0.0
            for t in range(j, m):
                s += d[t, j] * b[t]
            s *= 2.0 / vv2
            for t in range(j, m):
                b[t] -= s * d[t, j]
        big = 0.0
        small = np.inf
        for j in range(6):
            big = max(big, abs(diag[j]))
            small = min(small, abs(diag[j]))
        if not small > 1e-6 * big:  # ill-conditioned (a strip nearly a line): the reference's lstsq
            status[r] = 2
            continue
        x = np.empty(6)
        for j in range(5, -1, -1):
            s = b[j]
            for c in range(j + 1, 6):
                s -= d[j, c] * x[c]
            x[j] = s / diag[j]
        ca = x[0] / (su * su)
        cb = x[1] / (su * sv)
        cc = x[2] / (sv * sv)
        cd = x[3] / su
        ce = x[4] / sv
        cf = x[5]
        ss = 0.0
        for t in range(m):
            u, w = uvw[t, 0], uvw[t, 1]
            res = uvw[t, 2] - (ca * u * u + cb * u * w + cc * w * w + cd * u + ce * w + cf)
            ss += res * res
        rr = math.sqrt(ss / m)
        if unsure or abs(rr - noise) <= tie:
            status[r] = 2
            continue
        status[r] = 1 if rr <= noise else 0
        centroids[r, 0], centroids[r, 1], centroids[r, 2] = cx, cy, cz
        frames[r, 0, 0], frames[r, 0, 1], frames[r, 0, 2] = e1x, e1y, e1z
        frames[r, 1, 0], frames[r, 1, 1], frames[r, 1, 2] = e2x, e2y, e2z
        frames[r, 2, 0], frames[r, 2, 1], frames[r, 2, 2] = nx, ny, nz
        coefs[r, 0], coefs[r, 1], coefs[r, 2] = ca, cb, cc
        coefs[r, 3], coefs[r, 4], coefs[r, 5] = cd, ce, cf
        rms[r] = rr


@njit(inline="always", **_JIT)
def _along(frames, f, j, dx, dy, dz):
    """The offset (dx, dy, dz)'s coordinate along row ``j`` (u, v, n) of face ``f``'s frame."""
    return frames[f, j, 0] * dx + frames[f, j, 1] * dy + frames[f, j, 2] * dz


@njit(**_JIT)  # one core: the loose points are a few % of the cloud (a parallel launch costs more under load)
def nearest_row_faces(points, ids, rows, width, face, centroids, frames, coefs, limit, tie, out, unsure):
    """featdet.levers.faces.nearest_row_face of each point ids[r] among the faces of its row's first
    ``width`` columns (rows int32 or int64, read in place: no gathered (M, k) faces), into out[r];
    unsure[r] where round-off could tip the answer (the nearest gap within ``tie`` of ``limit``, or
    of another face's gap): the caller takes the reference's answer there."""
    for r in range(ids.size):
        i = ids[r]
        x, y, z = points[i, 0], points[i, 1], points[i, 2]
        best = np.inf
        second = np.inf
        bf = -1
        for c in range(width):
            f = face[rows[i, c]]
            if f < 0 or f == bf:  # (the same face: the same gap)
                continue
            dx = x - centroids[f, 0]
            dy = y - centroids[f, 1]
            dz = z - centroids[f, 2]
            u = _along(frames, f, 0, dx, dy, dz)
            v = _along(frames, f, 1, dx, dy, dz)
            w = _along(frames, f, 2, dx, dy, dz)
            q = (coefs[f, 0] * (u * u) + coefs[f, 1] * (u * v) + coefs[f, 2] * (v * v) + coefs[f, 3] * u
                 + coefs[f, 4] * v + coefs[f, 5])
            gap = abs(w - q)
            if gap < best:  # the first of equal gaps, as argmin's
                second = best
                best = gap
                bf = f
            elif gap < second:
                second = gap
        out[r] = bf if best <= limit else -1
        unsure[r] = abs(best - limit) <= tie or second - best <= tie

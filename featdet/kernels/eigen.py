"""3x3 symmetric eigenproblems: closed form (trigonometric) with a cross-product
eigenvector and a Rayleigh-quotient eigenvalue; Jacobi when eigenvalues nearly
coincide. Used by the normals, saliency and boundary kernels.
"""

from __future__ import annotations

import math

import numpy as np

from ._jit import _JIT, njit


@njit(inline="always", **_JIT)
def _jacobi3(a, v):
    """Eigen-decompose the symmetric 3x3 ``a`` in place (cyclic Jacobi).

    On return the diagonal of ``a`` holds the eigenvalues and the columns of ``v``
    the eigenvectors (unsorted). Accurate to ~eps * ||a||.
    """
    for r in range(3):
        for c in range(3):
            v[r, c] = 1.0 if r == c else 0.0
    norm2 = 0.0
    for r in range(3):
        for c in range(3):
            norm2 += a[r, c] * a[r, c]
    if norm2 == 0.0:
        return
    for _sweep in range(32):
        off = a[0, 1] * a[0, 1] + a[0, 2] * a[0, 2] + a[1, 2] * a[1, 2]
        if off <= 1e-36 * norm2:
            return
        for pq in range(3):
            if pq == 0:
                p, q, o = 0, 1, 2
            elif pq == 1:
                p, q, o = 0, 2, 1
            else:
                p, q, o = 1, 2, 0
            apq = a[p, q]
            if apq == 0.0:
                continue
            app = a[p, p]
            aqq = a[q, q]
            theta = (aqq - app) / (2.0 * apq)
            if abs(theta) > 1e150:
                t = 0.5 / theta
            else:
                t = 1.0 / (abs(theta) + math.sqrt(theta * theta + 1.0))
                if theta < 0.0:
                    t = -t
            c = 1.0 / math.sqrt(t * t + 1.0)
            s = t * c
            a[p, p] = app - t * apq
            a[q, q] = aqq + t * apq
            a[p, q] = 0.0
            a[q, p] = 0.0
            aop = a[o, p]
            aoq = a[o, q]
            a[o, p] = c * aop - s * aoq
            a[p, o] = a[o, p]
            a[o, q] = s * aop + c * aoq
            a[q, o] = a[o, q]
            for r in range(3):
                vrp = v[r, p]
                vrq = v[r, q]
                v[r, p] = c * vrp - s * vrq
                v[r, q] = s * vrp + c * vrq


@njit(inline="always", **_JIT)
def _eigvals3(a00, a01, a02, a11, a12, a22):
    """Eigenvalues (ascending) of a symmetric 3x3 matrix, closed form (trigonometric).

    Absolute accuracy ~1e-13 * ||A||, about 5x cheaper than Jacobi; NaNs when two
    eigenvalues (nearly) coincide, where acos loses half the digits (callers then
    use :func:`_jacobi3`).
    """
    q = (a00 + a11 + a22) / 3.0
    b00 = a00 - q
    b11 = a11 - q
    b22 = a22 - q
    p1 = a01 * a01 + a02 * a02 + a12 * a12
    p2 = b00 * b00 + b11 * b11 + b22 * b22 + 2.0 * p1
    if p2 <= 0.0:
        return q, q, q
    p = math.sqrt(p2 / 6.0)
    ip = 1.0 / p
    c00 = b00 * ip
    c11 = b11 * ip
    c22 = b22 * ip
    c01 = a01 * ip
    c02 = a02 * ip
    c12 = a12 * ip
    r = 0.5 * (c00 * (c11 * c22 - c12 * c12) - c01 * (c01 * c22 - c12 * c02) + c02 * (c01 * c12 - c11 * c02))
    r = min(max(r, -1.0), 1.0)
    if abs(r) > 1.0 - 1e-6:
        return np.nan, np.nan, np.nan  # two eigenvalues (nearly) coincide: use Jacobi
    phi = math.acos(r) / 3.0
    e2 = q + 2.0 * p * math.cos(phi)
    e0 = q + 2.0 * p * math.cos(phi + 2.0 * math.pi / 3.0)
    e1 = 3.0 * q - e2 - e0
    if e1 < e0:
        e0, e1 = e1, e0
    if e1 > e2:
        e1, e2 = e2, e1
    if e1 < e0:
        e0, e1 = e1, e0
    return e0, e1, e2


@njit(inline="always", **_JIT)
def _min_eigvec3(a00, a01, a02, a11, a12, a22, lam):
    """Unit eigenvector for the eigenvalue ``lam`` (the smallest) from cross products
    of the rows of A - lam I; (0, 0, 0) when they are all tiny (lam not simple)."""
    r0x, r0y, r0z = a00 - lam, a01, a02
    r1x, r1y, r1z = a01, a11 - lam, a12
    r2x, r2y, r2z = a02, a12, a22 - lam
    ax = r0y * r1z - r0z * r1y
    ay = r0z * r1x - r0x * r1z
    az = r0x * r1y - r0y * r1x
    bx = r0y * r2z - r0z * r2y
    by = r0z * r2x - r0x * r2z
    bz = r0x * r2y - r0y * r2x
    cx = r1y * r2z - r1z * r2y
    cy = r1z * r2x - r1x * r2z
    cz = r1x * r2y - r1y * r2x
    na = ax * ax + ay * ay + az * az
    nb = bx * bx + by * by + bz * bz
    nc = cx * cx + cy * cy + cz * cz
    if nb > na and nb >= nc:
        ax, ay, az, na = bx, by, bz, nb
    elif nc > na:
        ax, ay, az, na = cx, cy, cz, nc
    scale = (r0x * r0x + r0y * r0y + r0z * r0z + r1x * r1x + r1y * r1y + r1z * r1z
             + r2x * r2x + r2y * r2y + r2z * r2z)
    if not na > 1e-20 * scale * scale:
        return 0.0, 0.0, 0.0
    s = 1.0 / math.sqrt(na)
    return ax * s, ay * s, az * s


@njit(inline="always", **_JIT)
def _min_eig3(a, v):
    """(lambda_min, nx, ny, nz) of the symmetric 3x3 ``a`` (destroyed).

    Closed-form eigenvalues, the eigenvector by cross products; Jacobi when the
    smallest eigenvalue is not well separated (the vector is then ill-defined
    anyway). lambda_min is refined as the Rayleigh quotient of the vector.
    """
    a00, a01, a02, a11, a12, a22 = a[0, 0], a[0, 1], a[0, 2], a[1, 1], a[1, 2], a[2, 2]
    e0, e1, e2 = _eigvals3(a00, a01, a02, a11, a12, a22)
    nx = ny = nz = 0.0
    if e1 - e0 > 1e-6 * max(abs(e2), abs(e0)):  # False for NaN
        nx, ny, nz = _min_eigvec3(a00, a01, a02, a11, a12, a22, e0)
    if nx == 0.0 and ny == 0.0 and nz == 0.0:
        _jacobi3(a, v)
        k = 0
        if a[1, 1] < a[k, k]:
            k = 1
        if a[2, 2] < a[k, k]:
            k = 2
        nx, ny, nz = v[0, k], v[1, k], v[2, k]
        nn = math.sqrt(nx * nx + ny * ny + nz * nz)
        return a[k, k], nx / nn, ny / nn, nz / nn
    lam = (nx * (a00 * nx + a01 * ny + a02 * nz) + ny * (a01 * nx + a11 * ny + a12 * nz)
           + nz * (a02 * nx + a12 * ny + a22 * nz))
    return lam, nx, ny, nz

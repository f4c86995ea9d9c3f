"""Region growing of near-coplanar points over kNN rows (behind featdet.levers.faces)."""

from __future__ import annotations

import numpy as np

from ._jit import _JIT, njit
from .eigen import _min_eig3


@njit(**_JIT)
def grow_regions(points, normals, rows, order, height, cos_min):
    """:func:`featdet.levers.faces.grow_regions_reference`, compiled (same steps, same order)."""
    n = points.shape[0]
    k = rows.shape[1]
    label = np.full(n, -1, dtype=np.int64)
    queue = np.empty(n, dtype=np.int64)
    a = np.empty((3, 3))
    v = np.empty((3, 3))
    region = 0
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
                if abs(normals[j, 0] * nx + normals[j, 1] * ny + normals[j, 2] * nz) < cos_min:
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

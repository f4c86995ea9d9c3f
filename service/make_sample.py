"""Generate ``featdet/data/sample.ply``: a labelled cube surface to try the service with.

    python -m service.make_sample [OUT.ply]

Each face of the unit cube carries a 22 x 22 grid of points at cell centres
(2904 points, spacing h = 1/22); the vertex property ``label`` is 1 on the points
within one spacing of a cube edge and 0 elsewhere, so ``truth="label"`` gives
metrics.  Binary little-endian PLY with properties x y z (float) and label (uchar).
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
from plyfile import PlyData, PlyElement

N = 22  # grid points per face side
DEFAULT_OUT = Path(__file__).resolve().parent.parent / "featdet" / "data" / "sample.ply"


def cube_surface(n: int = N) -> tuple[np.ndarray, np.ndarray]:
    """Points (6 n^2, 3) on the unit cube's faces and their edge labels (uint8)."""
    h = 1.0 / n
    t = (np.arange(n) + 0.5) * h
    u, v = (a.ravel() for a in np.meshgrid(t, t, indexing="ij"))
    faces = []
    for axis in range(3):
        for side in (0.0, 1.0):
            p = np.empty((u.size, 3))
            others = [a for a in range(3) if a != axis]
            p[:, axis] = side
            p[:, others[0]], p[:, others[1]] = u, v
            faces.append(p)
    points = np.concatenate(faces)
    # Distance to the nearest edge = distance, within the face, to its border.
    border = np.minimum(np.minimum(u, 1 - u), np.minimum(v, 1 - v))
    label = np.tile((border < h).astype(np.uint8), 6)
    return points, label


def write_sample(path: Path) -> None:
    points, label = cube_surface()
    vertex = np.empty(points.shape[0], dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("label", "u1")])
    vertex["x"], vertex["y"], vertex["z"] = points.T.astype(np.float32)
    vertex["label"] = label
    path.parent.mkdir(parents=True, exist_ok=True)
    PlyData([PlyElement.describe(vertex, "vertex")], text=False, byte_order="<").write(str(path))


if __name__ == "__main__":
    out = Path(sys.argv[1]) if len(sys.argv) > 1 else DEFAULT_OUT
    write_sample(out)
    print(f"wrote {out}")

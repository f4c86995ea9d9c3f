"""Faces known exactly, for the crease_faces tests (tests/test_face_creases.py, tests/test_smooth_kernel.py)."""

from __future__ import annotations

import numpy as np


def exact_faces_of(cloud, dihedral_deg):
    """:func:`synthetic.two_planes`'s two faces exactly (planes: zero quadrics), each point on its own."""
    pts = cloud.points
    phi = np.radians(dihedral_deg)
    n_b = np.array([-np.sin(phi), 0.0, np.cos(phi)])
    face = (np.abs(pts @ n_b) < np.abs(pts[:, 2])).astype(np.int64)
    frames = np.array([np.eye(3), [[np.cos(phi), 0.0, np.sin(phi)], [0.0, 1.0, 0.0], n_b]])
    return pts, (face, np.zeros((2, 3)), frames, np.zeros((2, 6)))

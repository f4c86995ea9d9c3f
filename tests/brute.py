"""Brute-force references for the tests: the definitions, written out, over all points."""

from __future__ import annotations

import numpy as np


def voting_tensor(points: np.ndarray, i: int, radius_b: float) -> np.ndarray:
    """The boundary voting tensor of point ``i``: Gaussian-weighted covariance of its
    open r_b ball about the ball's centroid, shape (3, 3)."""
    d = np.linalg.norm(points - points[i], axis=1)
    inside = d < radius_b
    nb = points[inside]
    w = np.exp(-(d[inside] ** 2) / radius_b**2)
    c = nb - nb.mean(0)
    return (w[:, None, None] * np.einsum("ei,ej->eij", c, c)).sum(0) / w.sum()

"""Shared helper of the tests of the filtered-cloud levers: a cube with noise in spacings."""

from __future__ import annotations

import numpy as np

from featdet import synthetic
from featdet.neighbors import knn


def noisy_cube(noise_spacings: float, n_points: int = 12_000):
    """A synthetic cube of ``n_points`` and its points with isotropic Gaussian noise of
    ``noise_spacings`` mean nearest-neighbour spacings an axis (fixed seeds)."""
    c = synthetic.cube(n_points, seed=2)
    h = float(np.mean(np.linalg.norm(c.points[knn(c.points, 2)[:, 1]] - c.points, axis=1)))
    return c, c.points + np.random.default_rng(3).normal(0.0, noise_spacings * h, c.points.shape)

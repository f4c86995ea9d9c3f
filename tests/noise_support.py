"""Shared helpers of the tests of the noisy-cloud levers: a cube with noise in spacings, a thin noisy wall,
a cadset noisy part."""

from __future__ import annotations

import numpy as np
import pytest

from featdet import synthetic
from featdet.neighbors import mean_spacing


# The names in conftest's ``shared_runs`` of the clouds that several modules detect with the same parameters.
NOISY_CUBE = "cube 12K seed 2, noise 0.5 h"  # conftest's noisy_cube: noisy_cube(0.5)
MILD_CUBE = "cube 12K seed 2, noise 0.3 h"  # conftest's mildly_noisy_cube: noisy_cube(0.3)
CLEAN_CUBE = "cube 6K seed 1"  # synthetic.cube(6000, seed=1)
TWO_PLANES = "two_planes 8K seed 3, noise 0.003"  # synthetic.two_planes(8_000, seed=3, noise=0.003)
CUBE_4K = "cube 4K seed 1"  # synthetic.cube(4000, seed=1)
FILTERED_CUBE_4K = "cube 4K seed 1, noise 0.01"  # synthetic.cube(4000, noise=0.01, seed=1): the filter takes it
DECLINED_CUBE_4K = "cube 4K seed 1, noise 0.02"  # synthetic.cube(4000, noise=0.02, seed=1): the clip takes it


def noisy_cube(noise_spacings: float, n_points: int = 12_000):
    """A synthetic cube of ``n_points`` and its points with isotropic Gaussian noise of
    ``noise_spacings`` mean nearest-neighbour spacings an axis (fixed seeds): (cube, points of shape (N, 3)).
    The tests read it through conftest's ``noisy_cube`` (0.5 spacings) and ``mildly_noisy_cube`` (0.3)."""
    c = synthetic.cube(n_points, seed=2)
    h = mean_spacing(c.points)  # the mean nearest-neighbour distance
    return c, c.points + np.random.default_rng(3).normal(0.0, noise_spacings * h, c.points.shape)


def thin_noisy_wall(n: int = 4000, seed: int = 7) -> np.ndarray:
    """Two unit squares of ``n`` points each, 2 spacings apart, with noise of half a spacing (fixed seed):
    a thin wall the normal filter declines and the slabs move (``declined_walls='slabs'``)."""
    rng = np.random.default_rng(seed)
    h = 1.0 / np.sqrt(n)
    return np.c_[rng.random((2 * n, 2)), np.repeat([0.0, 2.0 * h], n)] + rng.normal(0.0, 0.5 * h, (2 * n, 3))


def cadset_noisy(name: str):
    """The cadset noisy part ``name`` (shared/data/cadset/noisy): its points, shape (N, 3), and labels, (N,)
    bool. Skips the test when the part is absent."""
    from featdet.io import read_cloud
    from featdet.mesh import shared_data_root
    from featdet.metrics import truth_from_cloud

    path = shared_data_root() / "cadset" / "noisy" / f"{name}.ply"
    if not path.is_file():
        pytest.skip(f"{path} is absent (the cadset noisy parts: FEATDET_SHARED_DATA)")
    cloud = read_cloud(path)
    return cloud.points, truth_from_cloud(cloud, "label")

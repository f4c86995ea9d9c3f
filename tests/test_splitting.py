"""The sweep splitting must select the same half as the O(K²) definition."""

import numpy as np
import pytest

from featdet.neighbors import radius_neighbors, row_ids
from featdet.saliency import centroid_projection
from featdet.splitting import SPLITTERS, split_reference, split_sweep


@pytest.fixture(params=sorted(SPLITTERS))
def splitter(request):
    """Runs a test over both implementations."""
    return SPLITTERS[request.param]


def random_cloud(seed, n=1500):
    rng = np.random.default_rng(seed)
    pts = rng.random((n, 3))
    pts[:, 2] = 0.15 * np.abs(pts[:, 0] - 0.5) + 0.01 * rng.standard_normal(n)  # a crease + noise
    nrm = rng.standard_normal((n, 3))
    nrm /= np.linalg.norm(nrm, axis=1)[:, None]
    return pts, nrm


def candidate_values(pts, nrm, ip, ind, mask, i):
    """Every half's value for row i, by brute force."""
    ent = np.arange(ip[i], ip[i + 1])
    ent = ent[mask[ent]]
    d = pts[ind[ent]] - pts[i]
    off = d.mean(0)
    a = off / np.linalg.norm(off)
    u = d - np.outer(d @ a, a)
    on = np.linalg.norm(u, axis=1) <= 1e-9 * np.linalg.norm(d, axis=1).max()
    h = d @ nrm[i]
    vals = []
    for j in np.flatnonzero(~on):
        s = d @ np.cross(a, d[j])
        s[j] = 0
        for half in (s >= 0, s <= 0):
            m = half | on
            vals.append(abs(h[m].sum()) / m.sum())
    return np.sort(vals)[::-1]


@pytest.mark.parametrize("seed", range(4))
def test_sweep_selects_the_reference_half(seed):
    pts, nrm = random_cloud(seed)
    ip, ind = radius_neighbors(pts, 0.08)
    rows = np.arange(0, len(pts), 2)
    mask = np.ones(ind.size, dtype=bool)
    for _ in range(2):  # two successive rounds: Ω¹ and Ω²
        fast = split_sweep(pts, nrm, ip, ind, mask, rows)
        ref = split_reference(pts, nrm, ip, ind, mask, rows)
        d_fast = centroid_projection(pts, nrm, ip, ind, fast)
        d_ref = centroid_projection(pts, nrm, ip, ind, ref)
        assert np.allclose(d_fast[rows], d_ref[rows], rtol=1e-9, atol=1e-15)
        differ = np.unique(row_ids(ip)[fast != ref])
        for i in differ:  # only ties may differ: two halves of equal value
            vals = candidate_values(pts, nrm, ip, ind, mask, i)
            assert vals[0] - vals[1] <= 1e-12 * max(vals[0], 1e-300)
        assert differ.size <= max(1, rows.size // 200)
        mask = ref


def test_split_keeps_the_point_and_shrinks(splitter):
    pts, nrm = random_cloud(7, n=600)
    ip, ind = radius_neighbors(pts, 0.1)
    mask = np.ones(ind.size, dtype=bool)
    rows = np.arange(len(pts))
    new = splitter(pts, nrm, ip, ind, mask, rows)
    own = row_ids(ip)
    assert new[ind == own].all()  # p_i lies on every plane
    assert not (new & ~mask).any()  # a half is a subset
    before = centroid_projection(pts, nrm, ip, ind, mask)
    after = centroid_projection(pts, nrm, ip, ind, new)
    # The best half is at least as salient as the half containing the bigger side.
    assert (np.bincount(own, new) <= np.bincount(own, mask)).all()
    assert after.mean() >= before.mean()


def test_split_by_hand(splitter):
    # p0 at the origin with n = z; a ridge: points at x<0 are flat, at x>0 rise.
    pts = np.array([[0, 0, 0], [-1, 0.1, 0], [-1, -0.1, 0], [1, 0.1, 1], [1, -0.1, 1], [0, 1, 0.2]], float)
    nrm = np.tile([0, 0, 1.0], (6, 1))
    ip = np.array([0, 6, 7, 8, 9, 10, 11])
    ind = np.r_[np.arange(6), np.arange(1, 6)].astype(np.int32)
    mask = np.ones(ind.size, dtype=bool)
    new = splitter(pts, nrm, ip, ind, mask, np.array([0]))
    kept = set(ind[:6][new[:6]].tolist())
    # The most salient half keeps the rising side (mean height of {0, 3, 4, 5} = 0.55).
    assert {0, 3, 4}.issubset(kept) and not ({1, 2} & kept)


def test_rows_without_a_defined_plane_keep_their_neighbourhood(splitter):
    # All neighbours on one line through p0 and the centroid: no plane is defined.
    pts = np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0.0]])
    nrm = np.tile([0, 0, 1.0], (3, 1))
    ip = np.array([0, 3, 4, 5])
    ind = np.array([0, 1, 2, 1, 2], dtype=np.int32)
    mask = np.ones(5, dtype=bool)
    assert splitter(pts, nrm, ip, ind, mask, np.array([0])).all()


def test_the_tangent_basis_is_right_handed_and_orthonormal():
    # One construction for the splitting's half-planes and the faces' frames
    # (featdet.levers.faces._frame): e1, e2 unit, orthogonal to the axis and each other,
    # e1 x e2 = axis, on both sides of the |axis_x| < 0.9 switch of helper vector.
    from featdet.levers.faces import _frame
    from featdet.splitting import tangent_basis

    rng = np.random.default_rng(0)
    axis = rng.normal(size=(500, 3))
    axis = np.r_[axis, np.eye(3), -np.eye(3), [[0.9, np.sqrt(0.19), 0.0], [0.8999, np.sqrt(1 - 0.8999**2), 0.0]]]
    axis /= np.linalg.norm(axis, axis=1)[:, None]
    e1, e2 = tangent_basis(axis)
    frames = np.stack([e1, e2, axis], axis=1)
    np.testing.assert_allclose(frames @ frames.transpose(0, 2, 1), np.broadcast_to(np.eye(3), frames.shape), atol=1e-12)
    np.testing.assert_allclose(np.cross(e1, e2), axis, atol=1e-12)
    assert np.abs(axis[:, 0]).max() >= 0.9 and (np.abs(axis[:, 0]) < 0.9).any()  # both helpers
    for i in (0, 500, 505, len(axis) - 1):
        assert np.array_equal(_frame(axis[i]), frames[i])  # the faces' frame is this basis, bit for bit

import numpy as np
import pytest

import brute

from featdet.boundary import boundary_scores, detect_boundary, voting_tensors


def tensor(eigenvalues, seed=0):
    q, _ = np.linalg.qr(np.random.default_rng(seed).standard_normal((3, 3)))
    return q @ np.diag(eigenvalues) @ q.T


@pytest.mark.parametrize(
    "t, expected",
    [
        ((3.0, 1.0, 0.0), (2 / 4) * (1 / 1)),
        ((1.0, 1.0, 0.0), 0.0),  # flat interior: t1 = t2
        ((4.0, 2.0, 0.5), (2 / 6.5) * (1 / 2)),
        ((1.0, 0.0, 0.0), 0.0),  # t2 = 0: defined as 0
        ((1.0, 0.4, 0.3), (0.6 / 1.7) * (-0.2 / 0.4)),  # may be negative
    ],
)
def test_boundary_score_formula(t, expected):
    assert boundary_scores(tensor(t)[None])[0] == pytest.approx(expected, abs=1e-12)


def test_voting_tensor_by_brute_force():
    rng = np.random.default_rng(1)
    pts = rng.random((150, 3))
    rb = 0.3
    got = voting_tensors(pts, rb, chunk=17)
    for i in (0, 5, 77, 149):
        assert np.allclose(got[i], brute.voting_tensor(pts, i, rb), rtol=1e-10, atol=1e-14)


def test_disk_rim_is_boundary_and_interior_is_not():
    rng = np.random.default_rng(2)
    n = 6000
    r = np.sqrt(rng.random(n))
    t = rng.random(n) * 2 * np.pi
    pts = np.c_[r * np.cos(t), r * np.sin(t), np.zeros(n)]
    spacing = np.sqrt(np.pi / n)  # ≈ 2 r̄ for random sampling
    # r_b = 6 spacings ≈ 12 r̄, the paper's r_b = 2r for r = 6 r̄; a straight rim
    # scores B ≈ 0.5 (half-disk tensor), so 0.35, inside the paper's [0.3, 0.6], finds it.
    score, mask = detect_boundary(pts, 6 * spacing, 0.35)
    rim = r > 1 - 0.5 * spacing
    inner = r < 1 - 4 * spacing
    assert mask[rim].mean() > 0.85
    assert not mask[inner].any()
    assert score.max() < 1

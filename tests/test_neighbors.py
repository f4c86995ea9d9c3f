import numpy as np
import pytest

from featdet import neighbors


def brute_radius(points, queries, r):
    d = np.linalg.norm(queries[:, None] - points[None], axis=2)
    return [np.flatnonzero(row < r) for row in d]


@pytest.mark.parametrize("budget", [None, 50])
def test_radius_neighbors_match_brute_force(budget, monkeypatch):
    if budget:
        monkeypatch.setattr(neighbors, "CHUNK_ENTRIES", budget)  # force many small groups
    rng = np.random.default_rng(3)
    pts = rng.random((400, 3))
    pts[:50] *= 0.1  # uneven density
    ip, ind = neighbors.radius_neighbors(pts, 0.15)
    ref = brute_radius(pts, pts, 0.15)
    assert ip[-1] == sum(len(r) for r in ref)
    for i, r in enumerate(ref):
        got = ind[ip[i] : ip[i + 1]]
        assert sorted(got.tolist()) == r.tolist()
        dist = np.linalg.norm(pts[got] - pts[i], axis=1)
        assert np.all(np.diff(dist) >= 0)  # sorted by distance
    assert ind.dtype == np.int32


def test_radius_neighbors_of_other_queries():
    rng = np.random.default_rng(4)
    pts, qs = rng.random((300, 3)), rng.random((20, 3))
    ip, ind = neighbors.radius_neighbors(pts, 0.2, queries=qs)
    for i, r in enumerate(brute_radius(pts, qs, 0.2)):
        assert sorted(ind[ip[i] : ip[i + 1]].tolist()) == r.tolist()


def test_mean_spacing_and_knn():
    pts = np.array([[0, 0, 0], [1, 0, 0], [3.5, 0, 0], [3.5, 2, 0]], float)
    assert neighbors.mean_spacing(pts) == pytest.approx((1 + 1 + 2 + 2) / 4)
    idx = neighbors.knn(pts, 2)
    assert idx[:, 0].tolist() == [0, 1, 2, 3]
    assert idx[:, 1].tolist() == [1, 0, 3, 2]


def test_chunks_cover_every_row_once():
    sizes = np.array([5, 1, 7, 3, 3, 9, 1, 1])
    got = list(neighbors.size_chunks(sizes, budget=6))
    flat = [i for a, b in got for i in range(a, b)]
    assert flat == list(range(sizes.size))
    ip = np.concatenate([[0], np.cumsum(sizes)])
    assert list(neighbors.row_chunks(ip, 6)) == got

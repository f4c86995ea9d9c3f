"""Thin walls (featdet.levers.sheets, walls='split'): the two faces of a wall told apart."""

from __future__ import annotations

import numpy as np
import pytest

import featdet
import featdet.synthetic  # (featdet does not import it)
from featdet.levers.adaptive import density_spacing, estimate_noise_two_scale
from featdet.neighbors import knn, radius_neighbors
from featdet.levers.sheets import SHEET_K, keep_entries, own_face_mask, sheet_split, sheet_split_reference


def jittered_grid(n: int, rng: np.random.Generator, jitter: float = 0.3) -> np.ndarray:
    """An evenly sampled n x n square of spacing 1 (like a Poisson-disk sample), shape (n², 2)."""
    gx, gy = np.meshgrid(np.arange(n), np.arange(n))
    return np.c_[gx.ravel(), gy.ravel()] + 0.5 + rng.uniform(-jitter, jitter, (n * n, 2))


def thin_plate(n: int = 40, thickness: float = 1.4, noise: float = 0.0, seed: int = 0) -> np.ndarray:
    """Two parallel faces ``thickness`` spacings apart (a wall seen from both sides), (2n², 3)."""
    rng = np.random.default_rng(seed)
    a, b = jittered_grid(n, rng), jittered_grid(n, rng)
    pts = np.r_[np.c_[a, np.zeros(len(a))], np.c_[b, np.full(len(b), thickness)]]
    return pts + rng.normal(0.0, noise, pts.shape) if noise else pts


def plane(n: int = 50, noise: float = 0.0, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    g = jittered_grid(n, rng)
    pts = np.c_[g, np.zeros(len(g))]
    return pts + rng.normal(0.0, noise, pts.shape) if noise else pts


def test_fast_split_equals_the_reference():
    rng = np.random.default_rng(3)
    clouds = [thin_plate(12, seed=1), plane(14, noise=0.2, seed=2), rng.normal(size=(150, 3))]
    for pts in clouds:
        idx = knn(pts, SHEET_K + 1)
        h = density_spacing(pts, idx)
        fast = sheet_split(pts, idx, h)
        ref = sheet_split_reference(pts, idx, h)
        np.testing.assert_array_equal(fast[0], ref[0])
        # The frame's sign is arbitrary: compare cut and normal up to it.
        sign = np.sign(np.einsum("ij,ij->i", fast[1], ref[1]))
        np.testing.assert_allclose(fast[1] * sign[:, None], ref[1], atol=1e-8)
        np.testing.assert_allclose(fast[2] * sign, ref[2], atol=1e-8)
        np.testing.assert_allclose(fast[3], ref[3], atol=1e-8)


def test_a_thin_plate_is_two_faces_and_a_plane_is_one():
    pts = thin_plate()
    idx = knn(pts, SHEET_K + 1)
    wall, normal, cut, spread = sheet_split(pts, idx, density_spacing(pts, idx))
    inner = (pts[:, :2] > 3).all(axis=1) & (pts[:, :2] < 37).all(axis=1)
    assert wall[inner].mean() > 0.97
    found = wall & inner  # (on the open rims a grid's rows may pass for faces)
    assert np.abs(np.abs(normal[found, 2]) - 1).max() < 1e-6  # the faces' normal
    assert np.abs(np.abs(cut[found]) - 0.7).max() < 0.05  # halfway between the faces
    assert spread[found].max() < 1e-9  # each face is flat
    for pts in (plane(), plane(noise=0.2)):
        idx = knn(pts, SHEET_K + 1)
        assert sheet_split(pts, idx, density_spacing(pts, idx))[0].mean() < 0.02


def test_one_stray_point_is_no_wall():
    pts = plane(12)
    pts[70, 2] = 1.5  # a single point off the face
    idx = knn(pts, SHEET_K + 1)
    wall = sheet_split(pts, idx, density_spacing(pts, idx))[0]
    assert not wall.any()


def test_own_face_mask_keeps_the_points_own_side():
    pts = thin_plate(16)
    idx = knn(pts, SHEET_K + 1)
    wall, normal, cut, _ = sheet_split(pts, idx, density_spacing(pts, idx))
    indptr, indices = radius_neighbors(pts, 2.0, sort=False)
    keep = own_face_mask(pts, indptr, indices, wall, normal, cut)
    rows = np.repeat(np.arange(len(pts)), np.diff(indptr))
    same_face = pts[indices, 2] == pts[rows, 2]
    faces = wall & (np.abs(normal[:, 2]) > 0.999)  # (on the rims a grid's rows may pass for faces)
    assert faces.mean() > 0.5
    assert (keep[faces[rows]] == same_face[faces[rows]]).all()
    assert keep[~wall[rows]].all()
    ptr2, ind2 = keep_entries(indptr, indices, keep)
    assert ptr2[-1] == keep.sum() and (np.diff(ptr2) >= 1).all()  # every point keeps itself


def test_noise_free_thin_plate_reads_as_noise_free():
    pts = thin_plate()
    idx = knn(pts, SHEET_K + 1)
    h = density_spacing(pts, idx)
    assert estimate_noise_two_scale(pts, idx) > 0.3 * h  # the second face, read as noise
    wall, _, _, spread = sheet_split(pts, idx, h)
    assert estimate_noise_two_scale(pts, idx, face=(wall, spread)) < 0.01 * h
    det = featdet.detect(pts)
    assert det.params.noise_abs < 0.01 * det.params.spacing
    assert det.diagnostics["thin_wall_share"] > 0.8
    # Flat faces carry no feature; only the open rims of the faces may.
    inner = (pts[:, :2] > 4).all(axis=1) & (pts[:, :2] < 36).all(axis=1)
    assert det.feature[inner].mean() < 0.03  # (the few wall points the split misses)
    off = featdet.detect(pts, {"walls": "off"})
    assert off.params.noise_abs > 0.3 * off.params.spacing  # what the rule fixes


def test_a_noisy_plane_still_gets_its_noise_estimated():
    pts = plane(60, noise=0.25)
    clip = {"denoise_mode": "clip"}  # the input's estimate is what the noise levers read
    on = featdet.detect(pts, clip).params
    off = featdet.detect(pts, {**clip, "walls": "off"}).params
    assert on.noise_abs == pytest.approx(off.noise_abs, rel=0.05)
    assert 0.15 < on.noise_abs / on.spacing < 0.5


def test_paper_preset_keeps_walls_off():
    assert featdet.parse_params({"preset": "paper"}).walls == "off"
    assert featdet.parse_params({}).walls == "split"


def test_the_residual_gate_skips_no_wall():
    from featdet.levers.adaptive import _rows_plane_residuals
    from featdet.levers.sheets import wall_candidates

    for pts in (thin_plate(), featdet.synthetic.cube(6000, seed=0).points, plane(40, noise=0.2)):
        idx = knn(pts, SHEET_K + 1)
        h = density_spacing(pts, idx)
        rows = wall_candidates(_rows_plane_residuals(pts, idx, SHEET_K), h)
        np.testing.assert_array_equal(sheet_split(pts, idx, h, rows=rows).wall, sheet_split(pts, idx, h).wall)


def _same_split(a, b):
    """Two :class:`Walls` agree: the same wall mask; on the walls the same spread, and
    frame and cut up to the frame's sign. (Off a wall these are unused, and on an exactly
    flat patch, e.g. a face of the cube, they split heights of round-off size, any way.)"""
    np.testing.assert_array_equal(a.wall, b.wall)
    w = a.wall
    sign = np.sign(np.einsum("ij,ij->i", a.normal[w], b.normal[w]))
    np.testing.assert_allclose(a.normal[w] * sign[:, None], b.normal[w], atol=1e-8)
    np.testing.assert_allclose(a.cut[w] * sign, b.cut[w], atol=1e-8)
    np.testing.assert_allclose(a.spread[w], b.spread[w], atol=1e-8)


@pytest.mark.skipif(not featdet._backend.HAVE_NUMBA, reason="Numba is not installed")
def test_compiled_split_equals_the_numpy_path_and_the_reference(monkeypatch):
    from featdet import _backend

    rng = np.random.default_rng(5)
    clouds = [thin_plate(14, seed=3), thin_plate(14, thickness=1.0, noise=0.05, seed=4),
              plane(16, noise=0.2, seed=6), featdet.synthetic.cube(1500, seed=1).points,
              rng.normal(size=(200, 3))]
    for pts in clouds:
        idx = knn(pts, SHEET_K + 1)
        h = density_spacing(pts, idx)
        rows = np.arange(0, len(pts), 3)
        got = {}
        for name in ("numba", "numpy"):
            monkeypatch.setattr(_backend, "BACKEND", name)
            got[name] = (sheet_split(pts, idx, h), sheet_split(pts, idx, h, rows=rows))
        _same_split(got["numba"][0], got["numpy"][0])
        _same_split(got["numba"][1], got["numpy"][1])
        _same_split(got["numba"][0], sheet_split_reference(pts, idx, h))
        # The own-face entries of the radius balls, from the same split.
        wall, normal, cut, _ = got["numpy"][0]
        indptr, indices = radius_neighbors(pts, 2.5 * h, sort=False)
        keep = {}
        for name in ("numba", "numpy"):
            monkeypatch.setattr(_backend, "BACKEND", name)
            keep[name] = own_face_mask(pts, indptr, indices, wall, normal, cut)
        np.testing.assert_array_equal(keep["numba"], keep["numpy"])


def test_compiled_split_finds_the_plates_walls(monkeypatch):
    # The comparison above is only as good as the walls it meets: the plates have many.
    from featdet import _backend

    monkeypatch.setattr(_backend, "BACKEND", "numba" if _backend.HAVE_NUMBA else "numpy")
    for pts in (thin_plate(14, seed=3), thin_plate(14, thickness=1.0, noise=0.05, seed=4)):
        idx = knn(pts, SHEET_K + 1)
        walls = sheet_split(pts, idx, density_spacing(pts, idx))
        assert walls.wall.mean() > 0.5
        indptr, indices = radius_neighbors(pts, 2.5, sort=False)
        assert not own_face_mask(pts, indptr, indices, *walls[:3]).all()


def curved_wall(radius: float = 8.0, thickness: float = 1.4, height: int = 30, noise: float = 0.0,
                seed: int = 0) -> np.ndarray:
    """A tube wall: two coaxial cylinders ``thickness`` spacings apart, each evenly sampled."""
    rng = np.random.default_rng(seed)
    faces = []
    for r in (radius, radius + thickness):
        around = int(round(2 * np.pi * r))
        g = jittered_grid(max(around, height), rng)
        g = g[(g[:, 0] < around) & (g[:, 1] < height)]
        t = g[:, 0] / around * 2 * np.pi
        faces.append(np.c_[r * np.cos(t), r * np.sin(t), g[:, 1]])
    pts = np.concatenate(faces)
    return pts + rng.normal(0.0, noise, pts.shape) if noise else pts


def test_face_noise_equals_its_reference():
    from featdet.levers.sheets import FACE_K_WIDE, face_noise, face_noise_reference

    for pts in (curved_wall(height=10), thin_plate(12, noise=0.03, seed=4)):
        idx = knn(pts, SHEET_K + 1)
        walls = sheet_split(pts, idx, density_spacing(pts, idx))
        rows = np.flatnonzero(walls.wall)
        assert rows.size > 50
        wide = knn(pts, FACE_K_WIDE + 1, rows=rows)
        np.testing.assert_allclose(face_noise(pts, walls, wide, rows),
                                   face_noise_reference(pts, walls, wide, rows), atol=1e-9)


def test_a_curved_wall_reads_as_noise_free():
    # tm_round's kind: the own face of a curved wall is curved, and its spread read as noise.
    pts = curved_wall()
    det = featdet.detect(pts)
    assert det.diagnostics["thin_wall_share"] > 0.8
    assert det.params.noise_abs == 0.0
    spread = featdet.detect(pts, {"wall_noise": "spread"})
    assert spread.params.noise_abs > 0.05 * spread.params.spacing  # what the rule fixes


def test_face_noise_still_sees_the_noise_of_a_wall():
    # Noise small enough for the faces to stay flat (walls found): the own face's two-scale
    # residual is that noise, not 0 (the rule removes curvature, not noise).
    from featdet.levers.sheets import FACE_K_WIDE, face_noise

    sigma = 0.05
    pts = thin_plate(40, noise=sigma, seed=5)
    idx = knn(pts, SHEET_K + 1)
    h = density_spacing(pts, idx)
    walls = sheet_split(pts, idx, h)
    rows = np.flatnonzero(walls.wall)
    assert rows.size > 0.5 * len(pts)
    est = np.median(face_noise(pts, walls, knn(pts, FACE_K_WIDE + 1, rows=rows), rows))
    assert 0.5 * sigma < est < 1.5 * sigma


def test_paper_preset_keeps_the_face_spread():
    assert featdet.parse_params({"preset": "paper"}).wall_noise == "spread"
    assert featdet.parse_params({}).wall_noise == "two_scale"

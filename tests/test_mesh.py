"""Tests of featdet.mesh: OBJ reading, sharp/border edges, exact truth, Fandisk."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest

from featdet import mesh as M
from featdet import synthetic as S
from featdet.errors import CloudFormatError

CUBE_VERTS = """\
v -0.5 -0.5 -0.5
v 0.5 -0.5 -0.5
v 0.5 0.5 -0.5
v -0.5 0.5 -0.5
v -0.5 -0.5 0.5
v 0.5 -0.5 0.5
v 0.5 0.5 0.5
v -0.5 0.5 0.5
"""
# 12 outward-facing triangles (two per face).
CUBE_OBJ = CUBE_VERTS + """\
f 1 4 3
f 1 3 2
f 5 6 7
f 5 7 8
f 1 2 6
f 1 6 5
f 4 8 7
f 4 7 3
f 1 5 8
f 1 8 4
f 2 3 7
f 2 7 6
"""
# The same cube as quads, in every face-vertex form, with negative indices.
CUBE_QUADS_OBJ = "# cube as quads\no cube\n" + CUBE_VERTS + """\
vt 0 0
vn 0 0 1
s off
f 1/1/1 4/1/1 3/1/1 2/1/1
f 5//1 6//1 7//1 8//1
f -8 -7 -3 -4   # 1 2 6 5
f 4/1 8/1 7/1 3/1
f 1 5 8 4
f 2 3 7 6
"""
SQUARE_OBJ = """\
v 0 0 0
v 1 0 0
v 1 1 0
v 0 1 0
f 1 2 3
f 1 3 4
"""


def write(tmp_path, text, name="m.obj"):
    path = tmp_path / name
    path.write_text(text)
    return path


def roof_mesh(nx=9, ny=5, slope=0.6, jitter=0.01, seed=0):
    """Open height field z = slope (1 - |x|) on [-1, 1] x [0, 1], crease at x = 0."""
    rng = np.random.default_rng(seed)
    x, y = np.meshgrid(np.linspace(-1, 1, nx), np.linspace(0, 1, ny), indexing="ij")
    z = slope * (1 - np.abs(x)) + jitter * rng.standard_normal(x.shape)
    verts = np.column_stack([x.ravel(), y.ravel(), z.ravel()])
    idx = np.arange(nx * ny).reshape(nx, ny)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()
    faces = np.concatenate([np.column_stack([a, b, c]), np.column_stack([a, c, d])])
    return verts, faces


# ------------------------------------------------------------------------ read_obj


def test_read_cube_triangles(tmp_path):
    v, f = M.read_obj(write(tmp_path, CUBE_OBJ))
    assert v.shape == (8, 3) and v.dtype == np.float64
    assert f.shape == (12, 3) and f.dtype == np.int64 and f.min() == 0 and f.max() == 7
    assert len(M.sharp_edges(v, f)) == 12     # the face diagonals are flat
    assert len(M.boundary_edges(v, f)) == 0


def test_read_quads_forms_and_negative_indices(tmp_path):
    v, f = M.read_obj(write(tmp_path, CUBE_QUADS_OBJ))
    assert f.shape == (12, 3)                 # 6 quads, fan-triangulated
    np.testing.assert_array_equal(f[4], [0, 1, 5])   # "-8 -7 -3 -4" -> 1 2 6
    v2, f2 = M.read_obj(write(tmp_path, CUBE_OBJ, "t.obj"))
    np.testing.assert_array_equal(M.sharp_edges(v, f), M.sharp_edges(v2, f2))
    normals, areas = S.triangle_normals(v[f])
    assert np.all(np.einsum("ij,ij->i", normals, v[f].mean(axis=1)) > 0)   # outward
    assert areas.sum() == pytest.approx(6.0)


def test_open_square_has_four_boundary_edges(tmp_path):
    v, f = M.read_obj(write(tmp_path, SQUARE_OBJ))
    np.testing.assert_array_equal(M.boundary_edges(v, f), [[0, 1], [0, 3], [1, 2], [2, 3]])
    assert len(M.sharp_edges(v, f)) == 0


@pytest.mark.parametrize("text, match", [
    ("v 0 0\nf 1 1 1\n", r"line 1: vertex needs 3 coordinates, got 2"),
    ("v 0 0 x\n", r"line 1: vertex coordinates must be numbers"),
    ("v 0 0 nan\n", r"line 1: vertex coordinates must be finite"),
    ("v 0 0 0\nv 1 0 0\nf 1 2\n", r"line 3: face needs at least 3 vertices, got 2"),
    (SQUARE_OBJ + "f 0 1 2\n", r"line 7: face index 0 is invalid"),
    (SQUARE_OBJ + "f 1 2 9\n", r"line 7: face index 9 is out of range \(the file has 4 vertices\)"),
    (SQUARE_OBJ + "f -1 -2 -5\n", r"line 7: face index -5 reaches before the first vertex"),
    (SQUARE_OBJ + "f 1 a/2 3\n", r"line 7: face vertex 'a/2' does not start with an integer"),
    ("# nothing\n", r"no vertices"),
    ("v 0 0 0\n", r"no faces"),
])
def test_malformed_obj(tmp_path, text, match):
    with pytest.raises(CloudFormatError, match=match):
        M.read_obj(write(tmp_path, text))


def test_binary_obj_and_missing_file(tmp_path):
    path = tmp_path / "b.obj"
    path.write_bytes(b"\xff\xfe\x00v 1 2 3")
    with pytest.raises(CloudFormatError, match="not a text OBJ file"):
        M.read_obj(path)
    with pytest.raises(FileNotFoundError):
        M.read_obj(tmp_path / "absent.obj")


# -------------------------------------------------------------------------- edges


def test_sharp_edges_threshold_and_non_manifold():
    # Two triangles hinged on edge (0, 1); normals differ by 20 degrees.
    t = math.radians(20)
    v = np.array([[0, 0, 0], [1, 0, 0], [0.5, 1, 0], [0.5, -math.cos(t), -math.sin(t)]])
    f = np.array([[0, 1, 2], [1, 0, 3]])
    assert len(M.sharp_edges(v, f, angle_deg=30)) == 0
    np.testing.assert_array_equal(M.sharp_edges(v, f, angle_deg=10), [[0, 1]])
    # A third face on the same edge makes it non-manifold: reported as sharp.
    v3 = np.vstack([v, [0.5, 0, 1]])
    assert [0, 1] in M.sharp_edges(v3, np.vstack([f, [0, 1, 4]]), angle_deg=30).tolist()
    with pytest.raises(ValueError, match="angle_deg"):
        M.sharp_edges(v, f, angle_deg=180)
    with pytest.raises(ValueError, match="face indices"):
        M.sharp_edges(v, np.array([[0, 1, 7]]))


def test_roof_edges():
    v, f = roof_mesh()
    sharp = M.sharp_edges(v, f)
    # The crease is the column x = 0 of the 9 x 5 grid: vertices 20..24, 4 edges.
    np.testing.assert_array_equal(sharp, [[20, 21], [21, 22], [22, 23], [23, 24]])
    assert len(M.boundary_edges(v, f)) == 2 * (8 + 4)


# ------------------------------------------------------------------ near_segments


def test_near_segments_is_exact():
    rng = np.random.default_rng(1)
    a = rng.random((60, 3))
    b = a + 0.1 * rng.standard_normal((60, 3))
    b[:3] = a[:3]                                       # zero-length segments too
    p = rng.random((6000, 3))
    # Plus points at distance ~0.04 from a segment, to populate the 0.04 shell below.
    k, t = rng.integers(3, 60, 3000), rng.random((3000, 1))
    off = rng.standard_normal((3000, 3))
    p = np.vstack([p, a[k] + t * (b[k] - a[k]) + 0.04 * (1 + 0.1 * t) * off / np.linalg.norm(off, axis=1)[:, None]])
    ref_d = S.point_segment_distance(p, a, b)
    for dist in (0.01, 0.04, 0.15):
        got = M.near_segments(p, a, b, dist, chunk=1000)
        np.testing.assert_array_equal(got, ref_d < dist)
    # The ambiguous shell (nearest sample in [d, d + h/2), h = d / 4) is decided exactly.
    from scipy.spatial import cKDTree
    samples, _ = M._sample_segments(a, b, 0.01)
    s, _ = cKDTree(samples).query(p)
    shell = (s >= 0.04) & (s < 0.045)
    got = M.near_segments(p, a, b, 0.04)
    assert (shell & (ref_d < 0.04)).sum() > 5 and (shell & (ref_d >= 0.04)).sum() > 5
    np.testing.assert_array_equal(got[shell], ref_d[shell] < 0.04)
    assert not M.near_segments(p, a[:0], b[:0], 0.1).any()
    with pytest.raises(ValueError, match="distance"):
        M.near_segments(p, a, b, 0.0)


# ---------------------------------------------------------------------- sample_mesh


def test_sample_mesh_cube_matches_brute_force(tmp_path):
    v, f = M.read_obj(write(tmp_path, CUBE_OBJ))
    c = M.sample_mesh(v, f, 3000, seed=4, name="cubeobj")
    assert len(c) == 3000 and c.name == "cubeobj"
    assert c.spacing == pytest.approx(math.sqrt(6 / 3000))
    np.testing.assert_allclose(np.abs(c.points).max(axis=1), 0.5, atol=1e-12)   # on the surface
    np.testing.assert_allclose(np.einsum("ij,ij->i", c.normals, c.points), 0.5, atol=1e-12)
    e = M.sharp_edges(v, f)
    ref = S.point_segment_distance(c.points, v[e[:, 0]], v[e[:, 1]]) < c.spacing
    np.testing.assert_array_equal(c.feature, ref)
    assert not c.boundary.any()
    expected = 1 - (1 - 2 * c.spacing) ** 2
    assert c.feature.mean() == pytest.approx(expected, abs=0.02)


def test_sample_mesh_roof_truth_vs_brute_force():
    v, f = roof_mesh()
    c = M.sample_mesh(v, f, 4000, seed=2, band=0.03)
    assert len(c) == 4000
    for edges, truth in ((M.sharp_edges(v, f), c.feature), (M.boundary_edges(v, f), c.boundary)):
        ref = S.point_segment_distance(c.points, v[edges[:, 0]], v[edges[:, 1]]) < 0.03
        np.testing.assert_array_equal(truth, ref)
        assert truth.any()
    np.testing.assert_allclose(np.linalg.norm(c.normals, axis=1), 1.0)
    assert np.all(c.normals[:, 2] > 0)             # the winding makes the roof face up


def test_sample_mesh_noise_nonuniform_and_seed():
    v, f = roof_mesh()
    clean = M.sample_mesh(v, f, 3000, seed=1)
    noisy = M.sample_mesh(v, f, 3000, seed=1, noise=0.005)
    diag = np.linalg.norm(v.max(0) - v.min(0))
    np.testing.assert_allclose((noisy.points - clean.points).std(axis=0), 0.005 * diag, rtol=0.08)
    np.testing.assert_array_equal(noisy.feature, clean.feature)
    again = M.sample_mesh(v, f, 3000, seed=1, noise=0.005)
    np.testing.assert_array_equal(noisy.points, again.points)
    thin = M.sample_mesh(v, f, 3000, seed=1, nonuniform=0.8)
    assert len(thin) == 3000
    x = thin.points[:, 0]
    # density weight along x: 0.2 near x = -0.5 (u = 0.25), 1.0 near x = 0.5 (u = 0.75)
    assert np.sum(np.abs(x + 0.5) < 0.1) < 0.4 * np.sum(np.abs(x - 0.5) < 0.1)
    with pytest.raises(ValueError, match="n_points"):
        M.sample_mesh(v, f, 0)


# ------------------------------------------------------------------------ fandisk


def test_shared_data_override(tmp_path, monkeypatch):
    monkeypatch.setenv(M.SHARED_DATA_ENV, str(tmp_path))
    with pytest.raises(FileNotFoundError, match="FEATDET_SHARED_DATA") as info:
        M.fandisk(100)
    assert isinstance(info.value, M.SharedDataNotFoundError)
    assert str(tmp_path / "meshes" / "fandisk.obj") in str(info.value)
    (tmp_path / "meshes").mkdir()
    write(tmp_path / "meshes", CUBE_OBJ, "fandisk.obj")
    c = M.fandisk(500, seed=3)
    assert c.name == "fandisk" and len(c) == 500 and c.feature.any()


FANDISK = M.shared_data_root() / "meshes" / "fandisk.obj"


@pytest.mark.skipif(not FANDISK.is_file(), reason=f"shared mesh absent: {FANDISK} "
                    f"(set {M.SHARED_DATA_ENV} to the shared data folder)")
def test_fandisk_200k():
    v, f = M.read_obj(FANDISK)
    assert v.shape == (6475, 3) and f.shape == (12946, 3)
    assert len(M.boundary_edges(v, f)) == 0        # closed
    sharp = M.sharp_edges(v, f)
    assert len(sharp) > 500
    start = time.perf_counter()
    c = M.fandisk(200_000, seed=0)
    elapsed = time.perf_counter() - start
    assert len(c) == 200_000 and not c.boundary.any()
    assert elapsed < 2.0, f"sampling 200K Fandisk points took {elapsed:.2f} s"
    # A band of +-spacing around edges of total length L covers about 2 L spacing.
    length = np.linalg.norm(v[sharp[:, 0]] - v[sharp[:, 1]], axis=1).sum()
    _, areas = S.triangle_normals(v[f])
    expected = 2 * length * c.spacing / areas.sum()
    assert c.feature.mean() == pytest.approx(expected, rel=0.15)

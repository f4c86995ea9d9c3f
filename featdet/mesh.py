"""Triangle meshes: OBJ reading, sharp/border edges, and sampling with ground truth.

:func:`sample_mesh` turns a mesh into a :class:`~featdet.synthetic.SyntheticCloud`
with the conventions of :mod:`featdet.synthetic`:

- points uniform by area (exact count, systematic allocation to faces), true normals
  = the unit normal of the sampled face, oriented by its winding (right-hand rule);
- feature truth: clean distance to the nearest *sharp edge* ``< band``, where an edge
  is sharp when the normals of its two faces differ by more than ``angle_deg``
  (default 30 degrees; edges with more than two faces count as sharp too);
- boundary truth: clean distance to the nearest *border edge* (one face) ``< band``;
- default ``band = 1.0 * spacing``, ``spacing = sqrt(total area / n_points)``;
- ``noise`` is a fraction of the diagonal of the mesh's bounding box.

The distance test is exact (no sampling error), see :func:`near_segments`.
Dihedral angles assume consistently oriented faces; a flipped face makes its edges
look sharp.
"""

from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np

from .errors import CloudFormatError
from .synthetic import (SHARP_ANGLE_DEG, SyntheticCloud, build_cloud,
                        sample_triangles, triangle_normals)

#: Environment variable overriding the ``shared/data`` root.
SHARED_DATA_ENV = "FEATDET_SHARED_DATA"


class SharedDataNotFoundError(FileNotFoundError):
    """A file of the shared data folder (``../shared/data``) is absent."""


# ------------------------------------------------------------------------------ OBJ


def read_obj(path) -> tuple[np.ndarray, np.ndarray]:
    """Read the triangles of a Wavefront OBJ file.

    Reads ``v x y z [w]`` and ``f`` records; face corners may be written ``i``,
    ``i/t``, ``i//n`` or ``i/t/n``, indices are 1-based and negative ones count back
    from the last vertex defined so far. Polygons are fan-triangulated
    (``(0, k, k+1)``). Every other record (``vn``, ``vt``, ``g``, ``usemtl``, ...) is
    ignored.

    Parameters
    ----------
    path : str or Path

    Returns
    -------
    vertices : ndarray, shape (V, 3), float64
    faces : ndarray, shape (F, 3), int64
        0-based vertex indices.

    Raises
    ------
    CloudFormatError
        Not UTF-8 text, a malformed record (with its line number), an index out of
        range, a non-finite coordinate, or no vertex / no face at all.
    FileNotFoundError
        The file does not exist.
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError as exc:
        raise CloudFormatError(f"{path.name}: not a text OBJ file ({exc.reason} at byte {exc.start})") from None
    verts: list[list[float]] = []
    tris: list[tuple[int, int, int]] = []
    tri_line: list[int] = []   # line number of each triangle, for error messages
    for lineno, line in enumerate(text.splitlines(), start=1):
        parts = line.split("#", 1)[0].split()
        if not parts:
            continue
        key = parts[0]
        if key == "v":
            verts.append(_parse_vertex(parts[1:], path.name, lineno))
        elif key == "f":
            idx = _parse_face(parts[1:], len(verts), path.name, lineno)
            tris.extend((idx[0], idx[k], idx[k + 1]) for k in range(1, len(idx) - 1))
            tri_line.extend([lineno] * (len(idx) - 2))
    if not verts:
        raise CloudFormatError(f"{path.name}: no vertices ('v' records)")
    if not tris:
        raise CloudFormatError(f"{path.name}: no faces ('f' records)")
    vertices = np.array(verts, dtype=np.float64)
    faces = np.array(tris, dtype=np.int64)
    # Positive indices may point forward in the file; check them against the final count.
    bad = np.flatnonzero((faces >= len(vertices)).any(axis=1))
    if bad.size:
        worst = int(faces[bad[0]].max()) + 1
        raise CloudFormatError(f"{path.name} line {tri_line[bad[0]]}: face index {worst} is out of "
                               f"range (the file has {len(vertices)} vertices)")
    return vertices, faces


def _parse_vertex(fields: list[str], name: str, lineno: int) -> list[float]:
    if len(fields) < 3:
        raise CloudFormatError(f"{name} line {lineno}: vertex needs 3 coordinates, got {len(fields)}")
    try:
        xyz = [float(f) for f in fields[:3]]
    except ValueError:
        raise CloudFormatError(f"{name} line {lineno}: vertex coordinates must be numbers, "
                               f"got {' '.join(fields[:3])!r}") from None
    if not all(math.isfinite(c) for c in xyz):
        raise CloudFormatError(f"{name} line {lineno}: vertex coordinates must be finite, "
                               f"got {' '.join(fields[:3])!r}")
    return xyz


def _parse_face(fields: list[str], n_verts: int, name: str, lineno: int) -> list[int]:
    if len(fields) < 3:
        raise CloudFormatError(f"{name} line {lineno}: face needs at least 3 vertices, got {len(fields)}")
    out = []
    for f in fields:
        head = f.split("/", 1)[0]
        try:
            i = int(head)
        except ValueError:
            raise CloudFormatError(f"{name} line {lineno}: face vertex {f!r} does not start "
                                   "with an integer index") from None
        if i == 0:
            raise CloudFormatError(f"{name} line {lineno}: face index 0 is invalid (OBJ indices start at 1)")
        if i < 0:
            if -i > n_verts:
                raise CloudFormatError(f"{name} line {lineno}: face index {i} reaches before the "
                                       f"first vertex ({n_verts} defined so far)")
            i = n_verts + i  # -1 is the last vertex defined so far
        else:
            i -= 1
        out.append(i)
    return out


# ---------------------------------------------------------------------------- edges


def _check_mesh(vertices, faces) -> tuple[np.ndarray, np.ndarray]:
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces)
    if v.ndim != 2 or v.shape[1] != 3:
        raise ValueError(f"vertices must have shape (V, 3), got {v.shape}")
    if f.ndim != 2 or f.shape[1] != 3 or not np.issubdtype(f.dtype, np.integer):
        raise ValueError(f"faces must be an integer array of shape (F, 3), got {f.dtype} {f.shape}")
    if f.size and (f.min() < 0 or f.max() >= len(v)):
        raise ValueError(f"face indices must be in [0, {len(v)}), got [{f.min()}, {f.max()}]")
    return v, f.astype(np.int64, copy=False)


def _edge_faces(faces: np.ndarray):
    """Unique undirected edges and, per edge, its faces in consecutive slots.

    Returns
    -------
    edges : ndarray, shape (E, 2), int64
        Sorted vertex pairs.
    counts : ndarray, shape (E,)
        Number of faces per edge.
    start : ndarray, shape (E,)
        Offset of each edge's faces in ``face_of``.
    face_of : ndarray, shape (3F,)
        Face indices grouped by edge.
    """
    half = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    half.sort(axis=1)
    face_id = np.tile(np.arange(len(faces)), 3)
    edges, inverse, counts = np.unique(half, axis=0, return_inverse=True, return_counts=True)
    order = np.argsort(inverse.ravel(), kind="stable")
    start = np.concatenate([[0], np.cumsum(counts)[:-1]])
    return edges, counts, start, face_id[order]


def _usable_faces(vertices, faces) -> np.ndarray:
    """Faces with positive area; degenerate ones carry no normal and are ignored."""
    _, areas = triangle_normals(vertices[faces])
    return faces[areas > 0]


def sharp_edges(vertices, faces, angle_deg: float = SHARP_ANGLE_DEG) -> np.ndarray:
    """Edges where the normals of the adjacent faces differ by more than ``angle_deg``.

    Edges shared by more than two faces (non-manifold) are reported as sharp; border
    edges (one face) are not, see :func:`boundary_edges`. Zero-area faces are ignored.

    Parameters
    ----------
    vertices : array_like, shape (V, 3)
    faces : array_like, shape (F, 3), int
    angle_deg : float
        Threshold on the angle between face normals, in ``[0, 180)``.

    Returns
    -------
    ndarray, shape (E, 2), int64
        Vertex index pairs, smaller index first, sorted.
    """
    if not 0 <= angle_deg < 180:
        raise ValueError(f"angle_deg must be in [0, 180), got {angle_deg!r}")
    v, f = _check_mesh(vertices, faces)
    f = _usable_faces(v, f)
    if len(f) == 0:
        return np.zeros((0, 2), np.int64)
    normals, _ = triangle_normals(v[f])
    edges, counts, start, face_of = _edge_faces(f)
    two = counts == 2
    n1 = normals[face_of[start[two]]]
    n2 = normals[face_of[start[two] + 1]]
    cos = np.einsum("ij,ij->i", n1, n2)
    sharp = np.zeros(len(edges), bool)
    sharp[two] = cos < math.cos(math.radians(angle_deg))
    sharp |= counts > 2
    return edges[sharp]


def boundary_edges(vertices, faces) -> np.ndarray:
    """Border edges: edges of exactly one (non-degenerate) face.

    Parameters
    ----------
    vertices : array_like, shape (V, 3)
    faces : array_like, shape (F, 3), int

    Returns
    -------
    ndarray, shape (E, 2), int64
        Vertex index pairs, smaller index first, sorted.
    """
    v, f = _check_mesh(vertices, faces)
    f = _usable_faces(v, f)
    if len(f) == 0:
        return np.zeros((0, 2), np.int64)
    edges, counts, _, _ = _edge_faces(f)
    return edges[counts == 1]


def is_watertight(faces) -> bool:
    """Whether every edge of the triangles is shared by exactly two faces.

    A closed, edge-manifold surface (no border, no edge of three or more faces). An
    empty mesh is not watertight.

    Parameters
    ----------
    faces : array_like, shape (F, 3), int
    """
    f = np.asarray(faces)
    if f.ndim != 2 or f.shape[1] != 3 or len(f) == 0:
        return False
    _, counts, _, _ = _edge_faces(f.astype(np.int64, copy=False))
    return bool((counts == 2).all())


# ------------------------------------------------------------------------- distance


def _sample_segments(a: np.ndarray, b: np.ndarray, step: float):
    """Points every <= ``step`` along each segment, end points included.

    Returns
    -------
    samples : ndarray, shape (S, 3)
    seg : ndarray, shape (S,), int64
        Segment of each sample.
    """
    length = np.linalg.norm(b - a, axis=1)
    pieces = np.maximum(1, np.ceil(length / step)).astype(np.int64)
    seg = np.repeat(np.arange(len(a)), pieces + 1)
    first = np.concatenate([[0], np.cumsum(pieces + 1)[:-1]])
    k = np.arange(len(seg)) - np.repeat(first, pieces + 1)
    t = k / pieces[seg]
    return a[seg] + t[:, None] * (b - a)[seg], seg


def _pair_distance(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise distance from ``p[i]`` to segment ``(a[i], b[i])``; all shapes (K, 3)."""
    d = b - a
    dd = np.einsum("ij,ij->i", d, d)
    rel = p - a
    t = np.divide(np.einsum("ij,ij->i", rel, d), dd, out=np.zeros_like(dd), where=dd > 0)
    diff = rel - np.clip(t, 0.0, 1.0)[:, None] * d
    return np.sqrt(np.einsum("ij,ij->i", diff, diff))


def near_segments(points, seg_a, seg_b, distance: float, *, chunk: int = 1 << 18) -> np.ndarray:
    """Exactly which points lie at distance ``< distance`` from a set of segments.

    Scales to millions of points and thousands of segments. The segments are sampled
    every ``h <= distance / 4`` (end points included) into a KD-tree. If ``s`` is the
    distance from a point to the nearest sample and ``d`` its true distance to the
    segments, then ``d <= s <= sqrt(d^2 + h^2/4) <= d + h/2``. Hence ``s < distance``
    proves ``d < distance`` and ``s >= distance + h/2`` proves ``d >= distance``; only
    the thin shell in between is decided by the exact point-to-segment distance to the
    segments having a sample within ``distance + h/2`` (which includes every segment
    closer than ``distance``). The answer is therefore exact; points are processed in
    chunks of ``chunk`` to bound memory.

    Parameters
    ----------
    points : array_like, shape (N, 3)
    seg_a, seg_b : array_like, shape (E, 3)
        Segment end points.
    distance : float
        Threshold, > 0.
    chunk : int
        Points per KD-tree query.

    Returns
    -------
    ndarray, shape (N,), bool
    """
    if not distance > 0:
        raise ValueError(f"distance must be > 0, got {distance!r}")
    p = np.asarray(points, dtype=np.float64)
    a = np.asarray(seg_a, dtype=np.float64).reshape(-1, 3)
    b = np.asarray(seg_b, dtype=np.float64).reshape(-1, 3)
    out = np.zeros(len(p), bool)
    if len(a) == 0 or len(p) == 0:
        return out
    h = distance / 4
    samples, seg = _sample_segments(a, b, h)
    from scipy.spatial import cKDTree  # on first use: start-up time of every featdet command

    tree = cKDTree(samples)
    reach = distance + h / 2
    for s in range(0, len(p), chunk):
        q = p[s:s + chunk]
        dist, _ = tree.query(q, k=1, distance_upper_bound=reach)
        hit = dist < distance
        shell = np.flatnonzero(~hit & (dist < reach))
        if shell.size:
            hit[shell] = _shell_test(q[shell], tree, seg, a, b, distance, reach)
        out[s:s + chunk] = hit
    return out


def _shell_test(q, tree, seg, a, b, distance, reach) -> np.ndarray:
    """Exact test for points whose nearest sample is in ``[distance, reach)``."""
    lists = tree.query_ball_point(q, r=reach, return_sorted=False)
    lengths = np.fromiter((len(x) for x in lists), np.int64, count=len(lists))
    flat = np.fromiter((j for x in lists for j in x), np.int64, count=int(lengths.sum()))
    owner = np.repeat(np.arange(len(q)), lengths)
    # One exact distance per (point, candidate segment) pair.
    pairs = np.unique(owner * len(a) + seg[flat])
    pi, si = np.divmod(pairs, len(a))
    near = _pair_distance(q[pi], a[si], b[si]) < distance
    res = np.zeros(len(q), bool)
    res[pi[near]] = True
    return res


# ------------------------------------------------------------------------- sampling


def sample_mesh(vertices, faces, n_points: int, *, seed: int = 0, noise: float = 0.0,
                band: float | None = None, angle_deg: float = SHARP_ANGLE_DEG,
                nonuniform: float = 0.0, name: str = "mesh") -> SyntheticCloud:
    """Sample a triangle mesh uniformly by area, with sharp-edge and border truth.

    Parameters
    ----------
    vertices : array_like, shape (V, 3)
    faces : array_like, shape (F, 3), int
    n_points : int
        Exact number of points.
    seed : int
        Seeds sampling and (on a separate stream) noise.
    noise : float
        Per-coordinate noise standard deviation / bounding-box diagonal.
    band : float, optional
        Truth half-width; default ``1.0 * spacing``.
    angle_deg : float
        Sharp-edge threshold on the angle between face normals.
    nonuniform : float
        Density variation along x, in ``[0, 1)`` (see :mod:`featdet.synthetic`).
    name : str
        Name of the returned cloud.

    Returns
    -------
    SyntheticCloud
    """
    v, f = _check_mesh(vertices, faces)
    tris = v[f]
    normals, areas = triangle_normals(tris)
    area = float(areas.sum())
    if not area > 0:
        raise ValueError("the mesh has zero area")
    sharp = sharp_edges(v, f, angle_deg)
    border = boundary_edges(v, f)
    used = v[np.unique(f)]
    bbox = np.array([used.min(axis=0), used.max(axis=0)])

    def truth(edges):
        if len(edges) == 0:
            return None
        return lambda pts, b: near_segments(pts, v[edges[:, 0]], v[edges[:, 1]], b)

    return build_cloud(name, lambda m, rng: sample_triangles(tris, m, rng, normals, areas),
                       area, bbox, n_points, noise=noise, seed=seed, band=band,
                       nonuniform=nonuniform, feature=truth(sharp), boundary=truth(border))


# --------------------------------------------------------------------- shared data


def shared_data_root() -> Path:
    """The ``shared/data`` folder: ``$FEATDET_SHARED_DATA`` or ``<repo>/../shared/data``."""
    env = os.environ.get(SHARED_DATA_ENV)
    if env:
        return Path(env)
    return Path(__file__).resolve().parents[1].parent / "shared" / "data"


def shared_mesh_path(filename: str) -> Path:
    """Path of ``meshes/<filename>`` in the shared data; raises if it is absent.

    Raises
    ------
    SharedDataNotFoundError
        (a ``FileNotFoundError``) naming the path looked at and the override variable.
    """
    path = shared_data_root() / "meshes" / filename
    if not path.is_file():
        raise SharedDataNotFoundError(
            f"shared mesh {filename!r} not found at {path} (set {SHARED_DATA_ENV} to the "
            "folder holding meshes/ to use another location)")
    return path


def fandisk(n_points: int, **kw) -> SyntheticCloud:
    """Sample the Fandisk CAD mesh (``shared/data/meshes/fandisk.obj``).

    Parameters
    ----------
    n_points : int
    **kw
        Keyword arguments of :func:`sample_mesh` (``seed``, ``noise``, ``band``,
        ``angle_deg``, ``nonuniform``).

    Raises
    ------
    SharedDataNotFoundError
        When the mesh file is absent.
    """
    vertices, faces = read_obj(shared_mesh_path("fandisk.obj"))
    return sample_mesh(vertices, faces, n_points, name="fandisk", **kw)


__all__ = ["read_obj", "sharp_edges", "boundary_edges", "is_watertight", "near_segments", "sample_mesh",
           "fandisk", "shared_data_root", "shared_mesh_path", "SharedDataNotFoundError"]

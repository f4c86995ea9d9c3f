"""Surface reconstruction from the detected features (paper Section 5): iPSR.

The paper feeds its feature points to iterative Poisson surface reconstruction (iPSR,
Hou et al., SIGGRAPH 2022), which needs no input normals:

1. **Points**: the feature points (``source='features'``), or those plus a thinned
   sample of the other points, one per cube of side ``sample_step`` spacings
   (``'features+sample'``, the default), or every point (``'all'``).
2. **Initial normals**: ``init='pca'`` (the default) takes the detector's normals
   (PCA of the 16 nearest neighbours on the whole cloud, oriented along a minimum
   spanning tree); ``init='random'`` draws random unit vectors, as Hou et al. do.
3. **Iterate**: screened Poisson reconstruction of the points with their current
   normals, then each point's normal becomes the mean normal of the mesh faces that
   have it among their ``neighbours`` nearest points (iPSR's update), ...
4. ... until the normals settle: the mean angle change of the 10 % of points whose
   normal changed most (the *change* of the round) is below ``tolerance`` degrees
   (``stop='settled'``); or it stalls: the smallest change of the last 3 rounds is
   above 0.9 x the smallest before them, i.e. 3 rounds gained less than 10 %
   (``'stalled'``); or
   ``iterations`` rounds ran (``'cap'``). The final mesh is the reconstruction from
   the last normals.

Hou et al. stop when the mean change of the top 0.1 % is below a chord of 0.175
(about 10 degrees): on CAD parts the few points on a sharp edge keep flipping between
the normals of its two faces and that measure never falls (on Fandisk it stays near
0.29), while the top decile settles in 3-5 rounds from PCA normals. Where edge points
make up much of the points (a small cube) the top decile itself stops falling, at
about 6 degrees, and the stall rule ends the rounds there.

The solver is PyMeshLab's screened Poisson (Kazhdan and Hoppe's code, as MeshLab
ships it), an optional dependency: ``pip install 'featdet[reconstruct]'``.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Callable, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from ..errors import FeatdetError
from ..mesh import is_watertight
from ..params import validate_model

if TYPE_CHECKING:  # SciPy is imported on first use (start-up time of every featdet command)
    from scipy.spatial import cKDTree

Progress = Callable[[str, float], None]

#: Fewest points screened Poisson is given: below this the octree has almost nothing
#: to fit and the result is a blob (or nothing).
MIN_POINTS = 20

#: The normals stalled when the smallest change of the last STALL_ROUNDS rounds is above
#: STALL x the smallest change before them (no 10 % progress in 3 rounds).
STALL, STALL_ROUNDS = 0.9, 3


class ReconstructionError(FeatdetError):
    """The reconstruction cannot run on this input or gave no usable surface."""


class SolverMissingError(FeatdetError):
    """The optional screened Poisson solver (PyMeshLab) is not installed."""


class ReconstructParams(BaseModel):
    """Parameters of :func:`reconstruct`. Unknown keys are rejected.

    The paper names iPSR without its settings; the iPSR values are Hou et al.'s
    (point weight 10, 10 neighbours, 30 iterations at most). The octree depth is 9,
    not their 10: on a 100 000-point Fandisk sample the depth-9 cells are about half a
    point spacing, which brings the mesh to 0.40 spacings of the true sharp edges (0.56
    at depth 8); depth 10 measured the same as 9 (0.39) at more cost.
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    source: Literal["features", "features+sample", "all"] = Field(
        "features+sample",
        description="Points reconstructed from: the detected 'features' only (the paper's Fig. 29; flat "
        "faces may be missing), 'features+sample' (plus a thinned sample of the other points, see "
        "sample_step) or 'all' points.",
        examples=["features+sample"],
    )
    sample_step: float = Field(
        3.0,
        gt=0,
        le=50,
        description="With source='features+sample': one non-feature point is kept per cube of this side, "
        "in multiples of the cloud's spacing (3 keeps about one point in 9).",
        examples=[3.0],
    )
    depth: int = Field(
        9,
        ge=4,
        le=12,
        description="Largest octree depth of the screened Poisson solver (cells of 1/2^depth of the "
        "bounding cube).",
        examples=[9],
    )
    point_weight: float = Field(
        10.0,
        ge=0,
        le=1000,
        description="Screening weight of the points in screened Poisson (iPSR's 10; 0 = unscreened Poisson).",
        examples=[10.0],
    )
    iterations: int = Field(
        30,
        ge=0,
        le=100,
        description="Most normal-update rounds (iPSR's cap); 0 = one plain screened Poisson with the "
        "initial normals.",
        examples=[30],
    )
    tolerance: float = Field(
        2.0,
        gt=0,
        le=90,
        description="The normals have settled when the mean angle change of the 10 % of points that "
        "changed most is below this, in degrees.",
        examples=[2.0],
    )
    neighbours: int = Field(
        10,
        ge=1,
        le=100,
        description="Each mesh face passes its normal to this many nearest points (iPSR's k).",
        examples=[10],
    )
    init: Literal["pca", "random"] = Field(
        "pca",
        description="Initial normals: 'pca' (the detector's normals, oriented) or 'random' (Hou et al.'s).",
        examples=["pca"],
    )
    sample_seed: int = Field(0, ge=0, le=2**32 - 1, description="Seed of the sample and of random normals.",
                             examples=[0])


def parse_reconstruct_params(data=None, **overrides) -> ReconstructParams:
    """Validate reconstruction parameters; :class:`~featdet.errors.ParameterError` with the
    message template of :mod:`featdet.params` otherwise."""
    return validate_model(ReconstructParams, data, **overrides)


@dataclass
class Reconstruction:
    """A watertight triangle mesh reconstructed from a cloud.

    Attributes
    ----------
    vertices : ndarray, shape (V, 3), float64
    faces : ndarray, shape (F, 3), int64
    points : ndarray of int64, shape (M,)
        Indices (into the input cloud) of the points reconstructed from.
    normals : ndarray, shape (M, 3)
        Their normals as the iterations left them.
    iterations : int
        Normal-update rounds run.
    stop : str
        Why the rounds ended: ``'settled'``, ``'stalled'``, ``'cap'`` or ``'none'``
        (``iterations=0``); see the module docstring.
    changes : list of float
        Per round, the mean angle change of the top decile, in degrees.
    watertight : bool
        Every edge shared by exactly two faces.
    params : ReconstructParams
    timings : dict of str to float
        Seconds: ``select``, ``poisson`` (all solver runs), ``update``, ``total``.
    """

    vertices: np.ndarray
    faces: np.ndarray
    points: np.ndarray
    normals: np.ndarray
    iterations: int
    stop: str
    changes: list[float]
    watertight: bool
    params: ReconstructParams
    timings: dict[str, float] = field(default_factory=dict)

    def summary(self) -> dict:
        """Counts and convergence as plain JSON values."""
        return {
            "vertices": int(len(self.vertices)),
            "faces": int(len(self.faces)),
            "points_used": int(len(self.points)),
            "iterations": int(self.iterations),
            "stop": self.stop,
            "changes_deg": [round(float(c), 4) for c in self.changes],
            "watertight": bool(self.watertight),
        }


# ------------------------------------------------------------------------- solver


def screened_poisson(points: np.ndarray, normals: np.ndarray, depth: int, point_weight: float
                     ) -> tuple[np.ndarray, np.ndarray]:
    """One screened Poisson reconstruction (PyMeshLab), single-threaded.

    One thread: with OpenMP's default on a busy 2-core machine one solve took 25x as
    long as with one thread; the service runs one job per worker anyway.

    Parameters
    ----------
    points, normals : ndarray, shape (M, 3)

    Returns
    -------
    vertices : ndarray, shape (V, 3), float64
    faces : ndarray, shape (F, 3), int64
    """
    try:
        import pymeshlab
    except ImportError:
        raise SolverMissingError(
            "Surface reconstruction needs PyMeshLab's screened Poisson solver, which is not installed: "
            "pip install 'featdet[reconstruct]' (or pip install pymeshlab)."
        ) from None
    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(vertex_matrix=np.ascontiguousarray(points, dtype=np.float64),
                               v_normals_matrix=np.ascontiguousarray(normals, dtype=np.float64)))
    # The solver's full depth (a complete octree to that level, 5 by default) stays
    # below the depth asked for: at depth 6 a full depth of 5 costs most of the solve.
    ms.generate_surface_reconstruction_screened_poisson(depth=int(depth), fulldepth=min(5, int(depth) - 2),
                                                        pointweight=float(point_weight), threads=1,
                                                        preclean=False)
    mesh = ms.current_mesh()
    return (np.asarray(mesh.vertex_matrix(), dtype=np.float64),
            np.asarray(mesh.face_matrix(), dtype=np.int64))


# ---------------------------------------------------------------------- the method


def select_points(points: np.ndarray, feature: np.ndarray, spacing: float, params: ReconstructParams
                  ) -> np.ndarray:
    """Indices of the points to reconstruct from (see the module docstring, step 1).

    The sample keeps one actual point per occupied cube (a random one, by ``sample_seed``),
    not the cube's mean: means of a curved patch lie inside the surface.

    Raises
    ------
    ReconstructionError
        No feature points (``features`` and ``features+sample``), or fewer than
        :data:`MIN_POINTS` points to reconstruct from.
    """
    n = len(points)
    if params.source == "all":
        chosen = np.arange(n)
    else:
        n_feat = int(np.count_nonzero(feature))
        if n_feat == 0:
            raise ReconstructionError(
                "The detection found no feature points, so there is nothing to reconstruct from with "
                f"source={params.source!r}; use source='all' (--from all) to reconstruct from every point."
            )
        chosen = np.flatnonzero(feature)
        if params.source == "features+sample":
            others = np.flatnonzero(~feature)
            others = others[np.random.default_rng(params.sample_seed).permutation(len(others))]
            step = params.sample_step * spacing
            keys = np.floor((points[others] - points.min(axis=0)) / step).astype(np.int64)
            _, first = np.unique(keys, axis=0, return_index=True)
            chosen = np.sort(np.concatenate([chosen, others[first]]))
    if len(chosen) >= MIN_POINTS:
        _check_spread(points[chosen])
    else:
        what = "feature points" if params.source == "features" else "points"
        hint = (" use source='features+sample' or 'all' (--from), or detect more features (a larger alpha)"
                if params.source == "features" else " send a larger cloud")
        raise ReconstructionError(
            f"Too few {what} to reconstruct a surface from: {len(chosen)}, at least {MIN_POINTS} are needed;"
            f"{hint}."
        )
    return chosen


def _check_spread(points: np.ndarray) -> None:
    """Refuse points that lie on a line (or one spot): they bound no surface, and the
    solver would still return a closed tube around them."""
    centred = points - points.mean(axis=0)
    sv = np.linalg.svd(centred[:: max(1, len(points) // 20000)], compute_uv=False)
    if not sv[0] > 0 or sv[1] < 1e-3 * sv[0]:
        raise ReconstructionError(
            f"The {len(points)} points to reconstruct from lie on a line or at one spot (spread "
            f"{sv[1] / sv[0] if sv[0] > 0 else 0:.2g} of their length across it): they describe no surface."
        )


def _face_normals(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unit face normals (F, 3) by the winding, and the face centroids (F, 3)."""
    tri = vertices[faces]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    length = np.linalg.norm(n, axis=1, keepdims=True)
    return np.divide(n, length, out=np.zeros_like(n), where=length > 0), tri.mean(axis=1)


def update_normals(tree: cKDTree, normals: np.ndarray, vertices: np.ndarray, faces: np.ndarray, k: int
                   ) -> np.ndarray:
    """iPSR's normal update: each face adds its unit normal to its ``k`` nearest points.

    A point no face chose keeps its normal. Returns the new unit normals, shape (M, 3).
    """
    fn, centre = _face_normals(vertices, faces)
    k = min(k, tree.n)
    _, idx = tree.query(centre, k=k)
    idx = idx.reshape(len(faces), k)
    acc = np.zeros_like(normals)
    for j in range(k):
        for axis in range(3):
            acc[:, axis] += np.bincount(idx[:, j], weights=fn[:, axis], minlength=len(normals))
    length = np.linalg.norm(acc, axis=1, keepdims=True)
    return np.where(length > 1e-12, acc / np.maximum(length, 1e-300), normals)


def top_decile_change(old: np.ndarray, new: np.ndarray) -> float:
    """Mean angle in degrees between ``old`` and ``new`` unit normals over the 10 % of
    rows that changed most (at least one row)."""
    cos = np.clip(np.einsum("ij,ij->i", old, new), -1.0, 1.0)
    angle = np.degrees(np.arccos(cos))
    top = max(1, int(np.ceil(0.1 * len(angle))))
    return float(np.partition(angle, len(angle) - top)[-top:].mean())


def ipsr(points: np.ndarray, normals: np.ndarray, params: ReconstructParams, *,
         progress: Progress | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[float], bool,
                                                    dict[str, float]]:
    """Iterative Poisson reconstruction of oriented-or-not points (steps 3-4).

    Parameters
    ----------
    points : ndarray, shape (M, 3)
    normals : ndarray, shape (M, 3)
        Initial unit normals (their orientation may be wrong).
    params : ReconstructParams
    progress : callable(stage, fraction), optional
        Called after every solve with the share of the rounds done.

    Returns
    -------
    vertices, faces, normals, changes, stop, timings
    """
    from scipy.spatial import cKDTree

    tree = cKDTree(points)
    timings = {"poisson": 0.0, "update": 0.0}
    changes: list[float] = []
    stop = "none" if params.iterations == 0 else "cap"
    total = params.iterations + 1

    def solve():
        t0 = time.perf_counter()
        out = screened_poisson(points, normals, params.depth, params.point_weight)
        timings["poisson"] += time.perf_counter() - t0
        return out

    for it in range(params.iterations):
        vertices, faces = solve()
        if len(faces) == 0:
            raise ReconstructionError(
                f"Screened Poisson returned no surface in round {it + 1} ({len(points)} points, depth "
                f"{params.depth}); the points may not describe a surface (too few, or all on a line)."
            )
        t0 = time.perf_counter()
        new = update_normals(tree, normals, vertices, faces, params.neighbours)
        changes.append(top_decile_change(normals, new))
        normals = new
        timings["update"] += time.perf_counter() - t0
        if progress is not None:
            progress(f"round {it + 1}", (it + 1) / total)
        if changes[-1] < params.tolerance:
            stop = "settled"
            break
        if len(changes) > STALL_ROUNDS and min(changes[-STALL_ROUNDS:]) > STALL * min(changes[:-STALL_ROUNDS]):
            stop = "stalled"
            break
    vertices, faces = solve()
    if progress is not None:
        progress("final surface", 1.0)
    return vertices, faces, normals, changes, stop, timings


def reconstruct(points: np.ndarray, feature: np.ndarray, normals: np.ndarray, spacing: float,
                params: ReconstructParams | dict | None = None, *,
                progress: Progress | None = None) -> Reconstruction:
    """A watertight mesh of a cloud from its detected features (iPSR, module docstring).

    Parameters
    ----------
    points : ndarray, shape (N, 3)
    feature : ndarray of bool, shape (N,)
        Feature points (e.g. ``detection.labels != 0``).
    normals : ndarray, shape (N, 3)
        The detector's normals (``detection.normals``), used by ``init='pca'``.
    spacing : float
        The cloud's spacing (``detection.params.spacing``), the unit of ``sample_step``.
    params : ReconstructParams or dict, optional
    progress : callable(stage: str, fraction: float), optional
        Called after every Poisson solve.

    Returns
    -------
    Reconstruction

    Raises
    ------
    ParameterError
        Invalid parameters.
    ReconstructionError
        No or too few points to reconstruct from, or a degenerate surface (no faces,
        zero area).
    SolverMissingError
        PyMeshLab is not installed.
    """
    params = params if isinstance(params, ReconstructParams) else parse_reconstruct_params(params)
    t_start = time.perf_counter()
    points = np.asarray(points, dtype=np.float64)
    feature = np.asarray(feature, dtype=bool)
    if points.ndim != 2 or points.shape[1] != 3 or feature.shape != (len(points),):
        raise ValueError(f"points must be (N, 3) and feature (N,), got {points.shape} and {feature.shape}")
    chosen = select_points(points, feature, float(spacing), params)
    p = points[chosen]
    if params.init == "random":
        n0 = np.random.default_rng(params.sample_seed).normal(size=p.shape)
    else:
        n0 = np.asarray(normals, dtype=np.float64)[chosen]
    length = np.linalg.norm(n0, axis=1, keepdims=True)
    n0 = np.where(length > 0, n0 / np.maximum(length, 1e-300), np.array([0.0, 0.0, 1.0]))
    t_select = time.perf_counter() - t_start

    vertices, faces, n, changes, stop, timings = ipsr(p, n0, params, progress=progress)
    _, area = _face_area(vertices, faces)
    if len(faces) < 4 or not area > 0:
        raise ReconstructionError(
            f"The reconstruction is degenerate ({len(faces)} faces, area {area:.3g}): the {len(p)} points "
            "do not describe a surface at this depth; try source='all' or a smaller depth."
        )
    timings = {"select": t_select, **timings, "total": time.perf_counter() - t_start}
    return Reconstruction(vertices, faces, chosen, n, len(changes), stop, changes,
                          is_watertight(faces), params, timings)


def _face_area(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, float]:
    if len(faces) == 0:
        return np.zeros(0), 0.0
    tri = vertices[faces]
    areas = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    return areas, float(areas.sum())


# ------------------------------------------------------------------------- writing


MESH_FORMATS = ("ply", "obj")


def mesh_format(path) -> str:
    """``'ply'`` or ``'obj'`` from the file name; :class:`ReconstructionError` otherwise."""
    ext = Path(path).suffix.lower().lstrip(".")
    if ext not in MESH_FORMATS:
        raise ReconstructionError(f"Cannot write a mesh as {Path(path).name!r}: the name must end in .ply or .obj.")
    return ext


def write_mesh(path, vertices: np.ndarray, faces: np.ndarray, comment: str = "featdet reconstruction") -> None:
    """Write a triangle mesh as binary PLY or text OBJ, told by the extension; atomically.

    Parameters
    ----------
    path : str or Path
        Ends in ``.ply`` (binary little-endian, float32 x/y/z, int32 vertex_indices) or
        ``.obj`` (``v`` and 1-based ``f`` records).
    vertices : ndarray, shape (V, 3)
    faces : ndarray, shape (F, 3), int
    """
    path = Path(path)
    fmt = mesh_format(path)
    tmp = path.with_name(path.name + ".tmp")
    v = np.asarray(vertices)
    f = np.asarray(faces, dtype=np.int64)
    if fmt == "ply":
        header = (f"ply\nformat binary_little_endian 1.0\ncomment {comment}\nelement vertex {len(v)}\n"
                  "property float x\nproperty float y\nproperty float z\n"
                  f"element face {len(f)}\nproperty list uchar int vertex_indices\nend_header\n")
        face_rec = np.empty(len(f), dtype=[("n", "u1"), ("i", "<i4", (3,))])
        face_rec["n"] = 3
        face_rec["i"] = f
        with open(tmp, "wb") as out:
            out.write(header.encode("ascii"))
            out.write(np.ascontiguousarray(v, dtype="<f4").tobytes())
            out.write(face_rec.tobytes())
    else:
        with open(tmp, "w") as out:
            out.write(f"# {comment}: {len(v)} vertices, {len(f)} faces\n")
            np.savetxt(out, v, fmt="v %.9g %.9g %.9g")
            np.savetxt(out, f + 1, fmt="f %d %d %d")
    tmp.replace(path)


def read_mesh_ply(path) -> tuple[np.ndarray, np.ndarray]:
    """Read a triangle mesh PLY (any encoding plyfile reads): vertices (V, 3), faces (F, 3)."""
    from plyfile import PlyData

    ply = PlyData.read(str(path))
    vert = ply["vertex"]
    vertices = np.stack([np.asarray(vert[c], dtype=np.float64) for c in ("x", "y", "z")], axis=1)
    faces = np.stack([np.asarray(x, dtype=np.int64) for x in ply["face"]["vertex_indices"]]) \
        if ply["face"].count else np.zeros((0, 3), np.int64)
    return vertices, faces

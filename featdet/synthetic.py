# Long file: every shape beside the sampling, distance and truth helpers they share
# (a shape and its ground truth are read together); 20 lines over 600.
"""Synthetic point clouds with analytic ground truth, for tests and benchmarks.

Every shape function has the signature::

    fn(n_points, *, noise=0.0, seed=0, band=None, nonuniform=0.0, **shape) -> SyntheticCloud

and returns exactly ``n_points`` points. :data:`SHAPES` maps names to functions.

Ground-truth conventions
------------------------
Sharp edges (creases)
    An edge is sharp when the angle between the outward normals of the two surfaces
    meeting there exceeds :data:`SHARP_ANGLE_DEG` (30 degrees), i.e. when its interior
    dihedral angle is below 150 degrees (the threshold :func:`featdet.mesh.sharp_edges`
    uses by default). Every edge of ``cube``, ``pyramid`` and ``cylinder`` is sharp;
    the crease of ``two_planes`` is sharp unless its dihedral angle is within 30
    degrees of flat.
Feature truth
    A point is a feature point when the Euclidean distance from its *clean* position
    to the nearest sharp edge is ``< band``. Corners lie on edges, so points near
    corners are feature points too.
Boundary truth
    A point is a boundary point when the distance from its clean position to the
    open boundary curve of the surface is ``< band``. Only ``disk`` has a boundary:
    ``plane`` and ``two_planes`` are treated as patches cut out of an infinite plane /
    infinite dihedral, so their outer rims are *not* boundary truth (this matches
    PCEDNet's TwoPlane90 labels, where only the crease is labelled).
Band
    The default is ``band = 1.0 * spacing`` with ``spacing = sqrt(area / n_points)``,
    the side of the square each point covers. For uniform random sampling the mean
    nearest-neighbour distance is ``r̄ ≈ 0.5 * spacing``, so the band is about ``2 r̄``
    on each side of an edge. That is the thin-band convention of PCEDNet-style labels:
    on PCEDNet's TwoPlane90 ground truth the labelled fraction (2.2 %) corresponds to
    a band of about 1.2 spacings. A detector whose neighbourhood is ``5-10 r̄`` wide
    will mark a wider band; score with a tolerance if that matters.
Normals
    ``normals`` are the true outward unit normals at the clean positions, also when
    noise is added.
Noise
    ``noise`` is a fraction of the diagonal of the clean shape's axis-aligned bounding
    box: every point is displaced by an isotropic Gaussian vector with per-coordinate
    standard deviation ``sigma = noise * diagonal`` (so the displacement along any
    direction, the normal included, has standard deviation ``sigma``; ``noise=0.003``
    is the paper's 0.3 %). Noise is drawn from its own random stream, so for a given
    seed the clean positions and the truth do not depend on the noise level.
Sampling
    Uniform by area. Points are allocated to faces (and to curved patches)
    proportionally to area by systematic sampling, which keeps the total exact and
    gives every face the floor or ceiling of its expected count; positions within a
    face are uniform random. ``nonuniform = a`` in ``[0, 1)`` thins the points by
    accept-reject with acceptance ``1 - a * (0.5 + 0.5 * sin(2 pi u))``, ``u`` the
    x coordinate normalised to the bounding box, so density varies smoothly by a factor
    ``1 / (1 - a)`` across the shape; batches are drawn until exactly ``n_points`` are
    accepted. Output order is random (not grouped by face).

Shapes (all coordinates in the unit range)
------------------------------------------
``plane``       square ``[-0.5, 0.5]^2`` at ``z = 0``; no features, no boundary.
``disk``        disk of radius 0.5 at ``z = 0``; its rim is the boundary; no features.
                ``open_disk`` is the same function.
``cube``        surface of ``[-0.5, 0.5]^3``; 12 sharp edges.
``pyramid``     square base of side 1 at ``z = 0``, apex at ``(0, 0, height)``; 8 sharp edges.
``cylinder``    radius 0.5, ``z`` in ``[-height/2, height/2]``, with caps; 2 circular sharp edges.
``two_planes``  two unit squares meeting along the y axis at ``dihedral_deg``
                (90 gives PCEDNet's TwoPlane90 in ``[0, 1]^3``); one sharp edge.
"""

from __future__ import annotations

import itertools
import math
import numbers
from dataclasses import dataclass
from typing import Callable, NamedTuple

import numpy as np

from .cloud import PointCloud

#: An edge is sharp when its outward normals differ by more than this (degrees).
SHARP_ANGLE_DEG = 30.0
#: Default half-width of the ground-truth band, in units of ``spacing``.
DEFAULT_BAND_SPACINGS = 1.0

# sample(m, rng) -> (points (m,3), normals (m,3)); truth(points, band) -> bool (m,)
Sampler = Callable[[int, np.random.Generator], "tuple[np.ndarray, np.ndarray]"]
Truth = Callable[[np.ndarray, float], np.ndarray]


@dataclass
class SyntheticCloud:
    """A sampled shape with its ground truth.

    Attributes
    ----------
    name : str
        Shape name (``"cube"``, ``"fandisk"``, ...).
    points : ndarray, shape (N, 3), float64
        Sample positions (noisy if noise was requested).
    normals : ndarray, shape (N, 3), float64
        True outward unit normals at the clean positions.
    feature : ndarray, shape (N,), bool
        Ground-truth sharp-feature points (clean distance to a sharp edge < band).
    boundary : ndarray, shape (N,), bool
        Ground-truth boundary points (clean distance to the open boundary < band).
    spacing : float
        Nominal sample spacing ``sqrt(area / N)``.
    """

    name: str
    points: np.ndarray
    normals: np.ndarray
    feature: np.ndarray
    boundary: np.ndarray
    spacing: float

    def __len__(self) -> int:
        return int(self.points.shape[0])

    @property
    def labels(self) -> np.ndarray:
        """uint8 (N,): 0 non-feature, 1 feature, 2 boundary (boundary wins)."""
        lab = self.feature.astype(np.uint8)
        lab[self.boundary] = 2
        return lab

    def to_cloud(self) -> PointCloud:
        """The cloud as a :class:`PointCloud` with normals and a ``label`` property."""
        return PointCloud.from_arrays(self.points, self.normals, label=self.labels)


# --------------------------------------------------------------------------- noise


def add_noise(points, level: float, seed: int | np.random.Generator = 0, *,
              diagonal: float | None = None) -> np.ndarray:
    """Add isotropic Gaussian noise scaled to the bounding-box diagonal.

    Parameters
    ----------
    points : array_like, shape (N, 3)
        Clean positions.
    level : float
        Per-coordinate standard deviation as a fraction of ``diagonal``
        (``0.003`` = 0.3 %).
    seed : int or numpy.random.Generator
        Random seed or generator.
    diagonal : float, optional
        Bounding-box diagonal to scale by; default: that of ``points``.

    Returns
    -------
    ndarray, shape (N, 3), float64
        A new array (``points`` is not modified).
    """
    pts = np.array(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise ValueError(f"points must have shape (N, 3), got {pts.shape}")
    if not (math.isfinite(level) and level >= 0):
        raise ValueError(f"noise level must be a finite number >= 0, got {level}")
    if level == 0 or len(pts) == 0:
        return pts
    if diagonal is None:
        diagonal = float(np.linalg.norm(pts.max(axis=0) - pts.min(axis=0)))
    rng = np.random.default_rng(seed)
    return pts + rng.normal(scale=level * diagonal, size=pts.shape)


# ------------------------------------------------------------------ sampling helpers


def allocate(weights, n: int, rng: np.random.Generator) -> np.ndarray:
    """Assign ``n`` samples to items proportionally to ``weights``, total exact.

    Systematic sampling: item ``i`` gets ``floor`` or ``ceil`` of
    ``n * w_i / sum(w)``, with the right expectation, and items of weight 0 get none.

    Parameters
    ----------
    weights : array_like, shape (K,)
        Non-negative weights (areas), positive sum.
    n : int
        Number of samples.
    rng : numpy.random.Generator

    Returns
    -------
    ndarray, shape (n,), int64
        Item index of each sample, non-decreasing.
    """
    w = np.asarray(weights, dtype=np.float64)
    cum = np.concatenate([[0.0], np.cumsum(w)])
    if not cum[-1] > 0:
        raise ValueError("weights must have a positive sum")
    cum *= n / cum[-1]
    cum[-1] = n  # marks are < n, so round-off cannot push one past the last item
    marks = rng.random() + np.arange(n)
    return np.searchsorted(cum, marks, side="right") - 1


def triangle_normals(triangles: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unit normals (right-hand rule) and areas of triangles.

    Parameters
    ----------
    triangles : ndarray, shape (T, 3, 3)
        Corner coordinates.

    Returns
    -------
    normals : ndarray, shape (T, 3)
        Unit normals; zero for degenerate triangles.
    areas : ndarray, shape (T,)
    """
    cross = np.cross(triangles[:, 1] - triangles[:, 0], triangles[:, 2] - triangles[:, 0])
    norm = np.linalg.norm(cross, axis=1)
    normals = np.divide(cross, norm[:, None], out=np.zeros_like(cross), where=norm[:, None] > 0)
    return normals, 0.5 * norm


def sample_triangles(triangles: np.ndarray, n: int, rng: np.random.Generator,
                     normals: np.ndarray | None = None,
                     areas: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Sample ``n`` points uniformly by area on a set of triangles.

    Parameters
    ----------
    triangles : ndarray, shape (T, 3, 3)
    n : int
    rng : numpy.random.Generator
    normals, areas : ndarray, shapes (T, 3) and (T,), optional
        Precomputed :func:`triangle_normals`.

    Returns
    -------
    points, normals : ndarray, shape (n, 3)
        Positions and the (right-hand rule) normal of their triangle, grouped by
        triangle.
    """
    if normals is None or areas is None:
        normals, areas = triangle_normals(triangles)
    face = allocate(areas, n, rng)
    u, v = rng.random((2, n))
    flip = u + v > 1  # reflect the unit square's upper half onto the triangle
    u[flip], v[flip] = 1 - u[flip], 1 - v[flip]
    tri = triangles[face]
    pts = tri[:, 0] + u[:, None] * (tri[:, 1] - tri[:, 0]) + v[:, None] * (tri[:, 2] - tri[:, 0])
    return pts, normals[face]


class _Patch(NamedTuple):
    area: float
    sample: Sampler


def _triangles_patch(triangles: np.ndarray) -> _Patch:
    normals, areas = triangle_normals(triangles)
    return _Patch(float(areas.sum()),
                  lambda m, rng: sample_triangles(triangles, m, rng, normals, areas))


def _disk_patch(radius: float, z: float, up: bool) -> _Patch:
    """Horizontal disk at height ``z`` with normal ``+z`` (``up``) or ``-z``."""
    def sample(m, rng):
        r = radius * np.sqrt(rng.random(m))  # sqrt: uniform by area
        t = 2 * np.pi * rng.random(m)
        pts = np.column_stack([r * np.cos(t), r * np.sin(t), np.full(m, z)])
        nrm = np.zeros((m, 3))
        nrm[:, 2] = 1.0 if up else -1.0
        return pts, nrm
    return _Patch(math.pi * radius ** 2, sample)


def _tube_patch(radius: float, z0: float, z1: float) -> _Patch:
    """Lateral surface of a z-aligned cylinder."""
    def sample(m, rng):
        t = 2 * np.pi * rng.random(m)
        c, s = np.cos(t), np.sin(t)
        z = z0 + (z1 - z0) * rng.random(m)
        return np.column_stack([radius * c, radius * s, z]), np.column_stack([c, s, np.zeros(m)])
    return _Patch(2 * math.pi * radius * (z1 - z0), sample)


def _patches_sampler(patches: list[_Patch]) -> Sampler:
    """One sampler over several patches, allocated by area, in random order."""
    areas = np.array([p.area for p in patches])

    def sample(m, rng):
        counts = np.bincount(allocate(areas, m, rng), minlength=len(patches))
        parts = [p.sample(int(k), rng) for p, k in zip(patches, counts)]
        pts = np.concatenate([a for a, _ in parts])
        nrm = np.concatenate([b for _, b in parts])
        order = rng.permutation(m)
        return pts[order], nrm[order]
    return sample


def density_weight(x: np.ndarray, x_range: tuple[float, float], nonuniform: float) -> np.ndarray:
    """Acceptance probability ``1 - a (0.5 + 0.5 sin(2 pi u))`` along x, in ``[1 - a, 1]``.

    Parameters
    ----------
    x : ndarray, shape (N,)
        x coordinates.
    x_range : (float, float)
        Bounding-box extent in x; ``u = (x - lo) / (hi - lo)``.
    nonuniform : float
        ``a`` in ``[0, 1)``.

    Returns
    -------
    ndarray, shape (N,)
    """
    lo, hi = x_range
    if hi <= lo:
        return np.ones_like(x)
    u = (x - lo) / (hi - lo)
    return 1.0 - nonuniform * (0.5 + 0.5 * np.sin(2 * np.pi * u))


def draw(sample: Sampler, n: int, rng: np.random.Generator, nonuniform: float,
         x_range: tuple[float, float]) -> tuple[np.ndarray, np.ndarray]:
    """Exactly ``n`` samples, thinned by :func:`density_weight` when ``nonuniform > 0``.

    Parameters
    ----------
    sample : callable
        ``sample(m, rng) -> (points (m,3), normals (m,3))``, uniform by area.
    n : int
    rng : numpy.random.Generator
    nonuniform : float
        In ``[0, 1)``; 0 means plain uniform sampling.
    x_range : (float, float)
        Bounding-box extent in x.

    Returns
    -------
    points, normals : ndarray, shape (n, 3), in random order.
    """
    pts, nrm = sample(n, rng) if nonuniform == 0 else _accept_reject(sample, n, rng, nonuniform, x_range)
    order = rng.permutation(n)  # so callers never see face-grouped output
    return pts[order], nrm[order]


def _accept_reject(sample, n, rng, nonuniform, x_range):
    kept_p, kept_n, have = [], [], 0
    while have < n:
        # The mean acceptance is >= 1 - nonuniform; oversample a little so that one
        # batch usually suffices, and loop (over batches, not points) when it does not.
        m = int((n - have) / (1.0 - nonuniform) * 1.05) + 64
        p, q = sample(m, rng)
        order = rng.permutation(m)  # batches may be face-grouped: shuffle before truncation
        p, q = p[order], q[order]
        keep = rng.random(m) < density_weight(p[:, 0], x_range, nonuniform)
        kept_p.append(p[keep])
        kept_n.append(q[keep])
        have += int(keep.sum())
    return np.concatenate(kept_p)[:n], np.concatenate(kept_n)[:n]


# ------------------------------------------------------------------------ distances


def point_segment_distance(points, seg_a, seg_b, *, chunk_elems: int = 1 << 18) -> np.ndarray:
    """Exact Euclidean distance from each point to the nearest of a set of segments.

    Brute force over all (point, segment) pairs, chunked over points to bound memory;
    meant for few segments (analytic shapes, reference values in tests). For many
    segments use :func:`featdet.mesh.near_segments`.

    Parameters
    ----------
    points : array_like, shape (N, 3)
    seg_a, seg_b : array_like, shape (E, 3)
        Segment end points (zero-length segments allowed).
    chunk_elems : int
        Upper bound on ``chunk * E`` pairs processed at once.

    Returns
    -------
    ndarray, shape (N,), float64
        ``inf`` when there are no segments.
    """
    p = np.asarray(points, dtype=np.float64)
    a = np.asarray(seg_a, dtype=np.float64).reshape(-1, 3)
    b = np.asarray(seg_b, dtype=np.float64).reshape(-1, 3)
    out = np.full(len(p), np.inf)
    if len(a) == 0:
        return out
    d = b - a
    dd = np.einsum("ij,ij->i", d, d)
    inv = np.divide(1.0, dd, out=np.zeros_like(dd), where=dd > 0)
    step = max(1, chunk_elems // len(a))
    for s in range(0, len(p), step):
        rel = p[s:s + step, None, :] - a[None]                            # (c, E, 3)
        t = np.clip(np.einsum("cej,ej->ce", rel, d) * inv, 0.0, 1.0)
        diff = rel - t[..., None] * d[None]
        out[s:s + step] = np.sqrt(np.einsum("cej,cej->ce", diff, diff).min(axis=1))
    return out


def circle_distance(points: np.ndarray, radius: float, z: float) -> np.ndarray:
    """Distance from points (N, 3) to the circle of ``radius`` around the z axis at height ``z``."""
    rho = np.hypot(points[:, 0], points[:, 1])
    return np.hypot(rho - radius, points[:, 2] - z)


# ------------------------------------------------------------------------- assembly


def check_args(n_points, noise, seed, band, nonuniform) -> None:
    """Validate the common shape-function arguments (``ValueError`` otherwise)."""
    if isinstance(n_points, bool) or not isinstance(n_points, (int, np.integer)) or n_points < 1:
        raise ValueError(f"n_points must be an integer >= 1, got {n_points!r}")
    if not (isinstance(noise, numbers.Real) and math.isfinite(noise) and noise >= 0):
        raise ValueError(f"noise must be a finite number >= 0, got {noise!r}")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed must be an integer >= 0, got {seed!r}")
    if band is not None and not (isinstance(band, numbers.Real) and math.isfinite(band) and band > 0):
        raise ValueError(f"band must be a finite number > 0 or None, got {band!r}")
    if not (isinstance(nonuniform, numbers.Real) and 0 <= nonuniform < 1):
        raise ValueError(f"nonuniform must be in [0, 1), got {nonuniform!r}")


def build_cloud(name: str, sample: Sampler, area: float, bbox: np.ndarray, n_points: int, *,
                noise: float = 0.0, seed: int = 0, band: float | None = None,
                nonuniform: float = 0.0, feature: Truth | None = None,
                boundary: Truth | None = None) -> SyntheticCloud:
    """Sample a surface and attach its ground truth (building block of every shape).

    Parameters
    ----------
    name : str
    sample : callable
        ``sample(m, rng) -> (points (m,3), normals (m,3))``, uniform by area.
    area : float
        Total surface area (sets ``spacing = sqrt(area / n_points)``).
    bbox : ndarray, shape (2, 3)
        Min and max corner of the clean shape (noise scale, density axis).
    n_points : int
    noise, seed, band, nonuniform
        As in the shape functions; ``band=None`` means ``1.0 * spacing``.
    feature, boundary : callable, optional
        ``truth(clean_points (N,3), band) -> bool (N,)``; ``None`` means all False.

    Returns
    -------
    SyntheticCloud
    """
    check_args(n_points, noise, seed, band, nonuniform)
    n = int(n_points)
    spacing = math.sqrt(area / n)
    band = DEFAULT_BAND_SPACINGS * spacing if band is None else float(band)
    bbox = np.asarray(bbox, dtype=np.float64)
    # Separate streams: the clean cloud depends on the seed only, not on the noise level.
    sample_rng, noise_rng = (np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(2))
    clean, normals = draw(sample, n, sample_rng, float(nonuniform), (bbox[0, 0], bbox[1, 0]))
    is_feat = np.zeros(n, bool) if feature is None else np.asarray(feature(clean, band), bool)
    is_bnd = np.zeros(n, bool) if boundary is None else np.asarray(boundary(clean, band), bool)
    points = add_noise(clean, noise, noise_rng, diagonal=float(np.linalg.norm(bbox[1] - bbox[0])))
    return SyntheticCloud(name, points, normals, is_feat, is_bnd, spacing)


def _segments_truth(seg_a: np.ndarray, seg_b: np.ndarray) -> Truth:
    return lambda pts, band: point_segment_distance(pts, seg_a, seg_b) < band


def _orient_outward(triangles: np.ndarray, centre) -> np.ndarray:
    """Flip triangles whose normal points towards ``centre`` (convex shapes only)."""
    normals, _ = triangle_normals(triangles)
    inward = np.einsum("ij,ij->i", normals, triangles.mean(axis=1) - np.asarray(centre)) < 0
    out = triangles.copy()
    out[inward] = out[inward][:, ::-1]
    return out


def _quads(quads: np.ndarray) -> np.ndarray:
    """Split quads (Q, 4, 3), corners in cyclic order, into triangles (2Q, 3, 3)."""
    return np.concatenate([quads[:, [0, 1, 2]], quads[:, [0, 2, 3]]])


# --------------------------------------------------------------------------- shapes


def plane(n_points: int, *, noise: float = 0.0, seed: int = 0, band: float | None = None,
          nonuniform: float = 0.0) -> SyntheticCloud:
    """Square ``[-0.5, 0.5]^2`` at ``z = 0``, normal ``+z``.

    A patch of an infinite plane: no features and no boundary truth (its rim is an
    artefact of cropping, not a boundary of the surface).
    """
    quad = np.array([[[-0.5, -0.5, 0], [0.5, -0.5, 0], [0.5, 0.5, 0], [-0.5, 0.5, 0]]], float)
    patch = _triangles_patch(_quads(quad))
    bbox = np.array([[-0.5, -0.5, 0.0], [0.5, 0.5, 0.0]])
    return build_cloud("plane", patch.sample, patch.area, bbox, n_points, noise=noise,
                       seed=seed, band=band, nonuniform=nonuniform)


def disk(n_points: int, *, noise: float = 0.0, seed: int = 0, band: float | None = None,
         nonuniform: float = 0.0, radius: float = 0.5) -> SyntheticCloud:
    """Flat open disk at ``z = 0``, normal ``+z``; boundary truth: within band of the rim."""
    if not radius > 0:
        raise ValueError(f"radius must be > 0, got {radius!r}")
    patch = _disk_patch(radius, 0.0, up=True)
    bbox = np.array([[-radius, -radius, 0.0], [radius, radius, 0.0]])
    return build_cloud("disk", patch.sample, patch.area, bbox, n_points, noise=noise, seed=seed,
                       band=band, nonuniform=nonuniform,
                       boundary=lambda pts, b: circle_distance(pts, radius, 0.0) < b)


open_disk = disk


def cube(n_points: int, *, noise: float = 0.0, seed: int = 0, band: float | None = None,
         nonuniform: float = 0.0) -> SyntheticCloud:
    """Surface of the unit cube ``[-0.5, 0.5]^3``; its 12 edges are sharp (90 degrees)."""
    corners = np.array(list(itertools.product([-0.5, 0.5], repeat=3)))
    quads = []
    for axis, side in itertools.product(range(3), [-0.5, 0.5]):
        u, v = [k for k in range(3) if k != axis]
        face = np.zeros((4, 3))
        face[:, axis] = side
        face[:, u] = [-0.5, 0.5, 0.5, -0.5]
        face[:, v] = [-0.5, -0.5, 0.5, 0.5]
        quads.append(face)
    patch = _triangles_patch(_orient_outward(_quads(np.array(quads)), [0, 0, 0]))
    # Edges join corners that differ in exactly one coordinate.
    i, j = np.triu_indices(8, 1)
    edge = (corners[i] != corners[j]).sum(axis=1) == 1
    bbox = np.array([[-0.5] * 3, [0.5] * 3])
    return build_cloud("cube", patch.sample, patch.area, bbox, n_points, noise=noise, seed=seed,
                       band=band, nonuniform=nonuniform,
                       feature=_segments_truth(corners[i[edge]], corners[j[edge]]))


def pyramid(n_points: int, *, noise: float = 0.0, seed: int = 0, band: float | None = None,
            nonuniform: float = 0.0, height: float = 1.0) -> SyntheticCloud:
    """Square pyramid: base of side 1 centred at the origin (``z = 0``), apex ``(0, 0, height)``.

    All 8 edges are sharp for any reasonable height (with ``height = 1`` the normals
    differ by 63.4 degrees at the base and 78.5 degrees at the lateral edges).
    """
    if not height > 0:
        raise ValueError(f"height must be > 0, got {height!r}")
    base = np.array([[-0.5, -0.5, 0], [0.5, -0.5, 0], [0.5, 0.5, 0], [-0.5, 0.5, 0]], float)
    apex = np.array([0.0, 0.0, height])
    sides = np.stack([np.stack([base[k], base[(k + 1) % 4], apex]) for k in range(4)])
    tris = np.concatenate([_quads(base[None]), sides])
    patch = _triangles_patch(_orient_outward(tris, [0, 0, height / 4]))  # centroid is inside
    seg_a = np.concatenate([base, base])
    seg_b = np.concatenate([np.roll(base, -1, axis=0), np.tile(apex, (4, 1))])
    bbox = np.array([[-0.5, -0.5, 0.0], [0.5, 0.5, height]])
    return build_cloud("pyramid", patch.sample, patch.area, bbox, n_points, noise=noise,
                       seed=seed, band=band, nonuniform=nonuniform,
                       feature=_segments_truth(seg_a, seg_b))


def cylinder(n_points: int, *, noise: float = 0.0, seed: int = 0, band: float | None = None,
             nonuniform: float = 0.0, radius: float = 0.5, height: float = 1.0) -> SyntheticCloud:
    """Closed cylinder around the z axis, ``z`` in ``[-height/2, height/2]``, with both caps.

    The two rim circles are sharp edges (90 degrees).
    """
    if not (radius > 0 and height > 0):
        raise ValueError(f"radius and height must be > 0, got {radius!r} and {height!r}")
    h = height / 2
    sample = _patches_sampler([_tube_patch(radius, -h, h), _disk_patch(radius, h, up=True),
                               _disk_patch(radius, -h, up=False)])
    area = 2 * math.pi * radius * height + 2 * math.pi * radius ** 2

    def feature(pts, b):
        return np.minimum(circle_distance(pts, radius, h), circle_distance(pts, radius, -h)) < b

    bbox = np.array([[-radius, -radius, -h], [radius, radius, h]])
    return build_cloud("cylinder", sample, area, bbox, n_points, noise=noise, seed=seed,
                       band=band, nonuniform=nonuniform, feature=feature)


def two_planes(n_points: int, *, noise: float = 0.0, seed: int = 0, band: float | None = None,
               nonuniform: float = 0.0, dihedral_deg: float = 90.0) -> SyntheticCloud:
    """Two unit squares meeting along the y axis (``y`` in ``[0, 1]``) at ``dihedral_deg``.

    One square is ``{(t, y, 0)}``, the other ``{t (cos φ, 0, sin φ) + (0, y, 0)}``,
    ``t`` in ``[0, 1]``; the solid side is the wedge between them, so the normals differ
    by ``|180 - φ|`` degrees and the crease is sharp when that exceeds
    :data:`SHARP_ANGLE_DEG`. ``φ = 90`` is PCEDNet's TwoPlane90 (planes ``z = 0`` and
    ``x = 0`` in ``[0, 1]^3``). A patch of an infinite dihedral: no boundary truth.
    """
    if not 0 < dihedral_deg < 360:
        raise ValueError(f"dihedral_deg must be in (0, 360), got {dihedral_deg!r}")
    phi = math.radians(dihedral_deg)
    d = np.array([math.cos(phi), 0.0, math.sin(phi)])
    d[np.abs(d) < 1e-15] = 0.0  # exact zeros for 90 / 180 / 270 degrees
    o, y = np.zeros(3), np.array([0.0, 1.0, 0.0])
    quads = np.array([[o, [1.0, 0, 0], [1.0, 1, 0], y], [o, y, y + d, d]])
    tris = _quads(quads)
    normals, _ = triangle_normals(tris)
    # Outward normals: -z for the first square, d rotated by +90 deg for the second.
    n0, n1 = [0.0, 0.0, -1.0], [-d[2], 0.0, d[0]]
    want = np.array([n0, n1, n0, n1])  # _quads order: first halves, then second halves
    flip = np.einsum("ij,ij->i", normals, want) < 0
    tris[flip] = tris[flip][:, ::-1]
    patch = _triangles_patch(tris)
    sharp = abs(180.0 - dihedral_deg) > SHARP_ANGLE_DEG
    corners = np.concatenate([quads[0], quads[1]])
    bbox = np.array([corners.min(axis=0), corners.max(axis=0)])
    return build_cloud("two_planes", patch.sample, patch.area, bbox, n_points, noise=noise,
                       seed=seed, band=band, nonuniform=nonuniform,
                       feature=_segments_truth(o[None], y[None]) if sharp else None)


#: Shape name -> function. ``open_disk`` is an alias of ``disk`` and not listed twice.
SHAPES: dict[str, Callable[..., SyntheticCloud]] = {
    "plane": plane,
    "disk": disk,
    "cube": cube,
    "pyramid": pyramid,
    "cylinder": cylinder,
    "two_planes": two_planes,
}

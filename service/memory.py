"""Memory a job will need, estimated before it runs, and the memory there is.

A job that cannot fit is refused (at upload time when the header declares the
point count, else by the worker before the detection allocates anything) instead
of letting the machine swap or the OOM killer strike.

The estimate is linear in the points N and in the expected neighbours per point K
in the radius ball (the neighbour lists are the pipeline's largest arrays)::

    bytes = SAFETY * (FIXED + N * (PER_POINT + PER_NEIGHBOUR * K)) + 2 * data_bytes

with K = pi r^2 for a radius of r spacings (the density spacing makes such a ball
hold about pi r^2 points; the nearest-neighbour spacing fewer, so this bounds it).
Noise can make the balls wider, and how wide is known only once the detection has
estimated it, so the estimate takes the largest the detector allows: with
``radius_noise`` the radius may grow to 2 r (K = 4 pi r^2), and with ``scale_noise``
a second ball of up to 4 times that radius is built, at once when all of them hold at
most ``featdet.saliency.WIDE_SINGLE_ENTRIES`` entries (PER_NEIGHBOUR bytes each), else
in chunks (WIDE_CHUNK bytes, whatever the cloud's size)::

    + SAFETY * min(N * K * 16 * PER_NEIGHBOUR, max(WIDE_SINGLE_ENTRIES * PER_NEIGHBOUR, WIDE_CHUNK))

That is the NumPy backend's cost. The Numba backend sums each wide ball in one grid
scan without storing it, O(N), which PER_POINT covers (measured on a cube with noise
of one spacing: 524 MB for 1M points against an estimate of 949 MB). Caveat: a cloud
whose grid the kernels decline (a far outlier) runs the NumPy code on either backend.
FIXED covers the chunked queries (the boundary tensor's wider ball is computed in
chunks of a fixed size, so it costs a constant, not per point).  Absolute radii
are turned into K by the worker, counting neighbours around a sample of the cloud.
``data_bytes`` is what the reader holds while reading (the file's data, or an
NPZ's uncompressed arrays).

The constants were measured on the real worker pipeline (read, detect, write the
three result files) with ``resource.getrusage`` peak RSS, by
``python -m service.memory_measure``: synthetic cubes of 50 000 and 200 000 points,
four parameter sets (the defaults with and without boundaries, the paper's
preset, radius 6), per backend; per point the largest slope at each K, FIXED the
largest intercept (docs/reliability.md has the figures).  SAFETY = 1.5 on top.

Available memory: ``MemAvailable`` of /proc/meminfo, lowered to the cgroup's
headroom (``memory.max - memory.current``) in a container, and to
``FEATDET_MAX_JOB_MEMORY_MB`` when that is set.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

# The detector's bounds on noise-grown balls, as ratios of radii, and the largest wide
# balls it builds in one pass: the estimate must follow them, so it reads them.
from featdet.detector import MAX_NOISE_RADIUS_RATIO, MAX_SCALE_RATIO
from featdet.levers.face_creases import FACE_K
from featdet.params import DetectParams, parse_params
from featdet.stages import ball_radius, wide_scale_ratio
# A tile's points per core point, the slab tiles' cells and tasks, and whether a detection tile
# grows faces: the library's figures, which the estimate follows.
from featdet.tiling.geometry import TILE_HALO_FACTOR
from featdet.tiling.slabs import SlabTask, slab_cell_points
from featdet.tiling.tile import faces_in_tiles
from featdet.saliency import WIDE_SINGLE_ENTRIES

MB = 1_000_000
SAFETY = 1.5


@dataclass(frozen=True)
class Cost:
    fixed: float  # bytes
    per_point: float  # bytes per point
    per_neighbour: float  # bytes per point and neighbour
    # Bytes of scale_noise's wide balls when built in chunks; None: the backend never
    # stores them (Numba sums each in a grid scan, inside per_point).
    wide_chunk: float | None = None


#: Measured 2026-12-14 (commit a22b21b + work in progress) with
#: ``python -m service.memory_measure``, rounded up; see docs/reliability.md.
COSTS = {
    "numpy": Cost(fixed=420 * MB, per_point=1850, per_neighbour=26, wide_chunk=900 * MB),
    # fixed re-measured 2026-12-25 (main 800918c, 30K and 200K points): the noisy path's fit reads
    # 62 MB (the declined clouds' slab fit and its chunked joins), the noise-free configs' 8-10 MB.
    "numba": Cost(fixed=70 * MB, per_point=400, per_neighbour=6),
}


def backend_cost() -> Cost:
    """The costs of the backend the detection runs on (the heavier one if unknown)."""
    try:
        from featdet import _backend

        return COSTS.get(str(_backend.BACKEND), COSTS["numpy"])
    except (ImportError, AttributeError):
        return COSTS["numpy"]


class MemoryLimitError(Exception):
    """A job's estimated memory does not fit; the message says by how much."""

    def __init__(self, message: str, need: int, available: int):
        super().__init__(message)
        self.need = need
        self.available = available


def _parsed(params):
    """``params`` as :class:`featdet.params.DetectParams` (a dict as the client gave it, or one)."""
    return params if isinstance(params, DetectParams) else parse_params(params or {})


def expected_neighbours(params: Any, *, radius_spacings: float | None = None) -> float:
    """K, the most points per radius ball to expect, for ``params`` (as the client gave them).

    ``radius_spacings`` overrides the radius in spacings (the worker's count for an
    absolute radius); otherwise an absolute radius counts as the default radius. With
    ``radius_noise`` the radius may grow to twice its value on a noisy cloud.
    """
    p = _parsed(params)
    if radius_spacings is None:
        radius_spacings = p.radius if p.length_unit == "spacing" else parse_params({}).radius
    grow = MAX_NOISE_RADIUS_RATIO if p.radius_noise > 0 else 1.0
    return max(math.pi * (float(radius_spacings) * grow) ** 2, 1.0)


def has_wide_scale(params: Any) -> bool:
    """Whether the job may build ``scale_noise``'s second, wider balls."""
    return _parsed(params).scale_noise > 0


def estimate_bytes(points: int, neighbours: float, data_bytes: int = 0, cost: Cost | None = None,
                   wide: bool = False, extra_per_point: float = 0.0) -> int:
    """Estimated peak memory of one job over the worker's idle footprint, in bytes.

    ``wide``: the job may build ``scale_noise``'s wider balls (see the module docstring).
    ``extra_per_point``: bytes per point of the process's own step after the detection
    (``service.processes.Process.memory_per_point``; counted as if held beside the
    detection's peak, an upper bound).
    """
    c = cost if cost is not None else backend_cost()
    k = min(max(float(neighbours), 0.0), max(points, 1))  # a ball holds at most the cloud
    total = c.fixed + points * (c.per_point + c.per_neighbour * k + max(float(extra_per_point), 0.0))
    if wide and c.wide_chunk is not None:
        entries = points * k * MAX_SCALE_RATIO**2
        total += min(entries * c.per_neighbour, max(WIDE_SINGLE_ENTRIES * c.per_neighbour, c.wide_chunk))
    return int(SAFETY * total + 2 * data_bytes)


def _proc_kb(path: str, key: str) -> int | None:
    """The ``key:  <n> kB`` line of a /proc file, in bytes; None if absent or unreadable."""
    try:
        with open(path) as f:
            for line in f:
                if line.startswith(key + ":"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    return None


def _meminfo_available(path: str = "/proc/meminfo") -> int | None:
    return _proc_kb(path, "MemAvailable")


def _cgroup_headroom(root: str = "/sys/fs/cgroup") -> int | None:
    # cgroup v2 (a container's memory limit); "max" means none.
    try:
        limit = Path(root, "memory.max").read_text().strip()
        if limit == "max":
            return None
        return max(int(limit) - int(Path(root, "memory.current").read_text().strip()), 0)
    except (OSError, ValueError):
        return None


def available_bytes(max_job_memory_mb: float = 0.0, memory_budget_mb: float = 0.0) -> tuple[int | None, str]:
    """Memory a new job may use, and where that bound comes from (for messages).

    The smallest of: the machine's MemAvailable, the container's headroom, the per-job
    cap ``max_job_memory_mb`` and the budget for all running jobs ``memory_budget_mb``
    (one job alone can never use more than the whole budget); 0 = no such bound.
    """
    bounds: list[tuple[int, str]] = []
    avail = _meminfo_available()
    if avail is not None:
        bounds.append((avail, "available on the machine (MemAvailable)"))
    headroom = _cgroup_headroom()
    if headroom is not None:
        bounds.append((headroom, "left under the container's memory limit"))
    if max_job_memory_mb and max_job_memory_mb > 0:
        bounds.append((int(max_job_memory_mb * MB), "allowed per job (FEATDET_MAX_JOB_MEMORY_MB)"))
    if memory_budget_mb and memory_budget_mb > 0:
        bounds.append((int(memory_budget_mb * MB),
                       "in the memory budget for all running jobs (FEATDET_MEMORY_BUDGET_MB)"))
    if not bounds:
        return None, "unknown"
    return min(bounds)


@dataclass(frozen=True)
class Estimate:
    points: int
    neighbours: float
    need: int  # bytes
    available: int | None
    source: str
    tile: int = 0  # bytes of one tile's run (a tiled job), else 0

    @property
    def fits(self) -> bool:
        return self.available is None or self.need <= self.available


#: Tiled jobs (``tile_points``): what the job's own process holds besides its tiles' runs, in
#: bytes per point of the whole cloud (N) and per point of a tile (T = ``tile_points``, the most
#: core points of a kd cell), counted from the arrays the code holds (featdet/tiling/run.py,
#: featdet/levers/face_creases.py, featdet/kernels/neighbors.py) and checked against
#: ``bench/memprofile.py`` (docs/benchmarks.md, *The tiled job's memory model with crease_faces
#: and face_edges*). The run's results, held from the tiles to the writers:
TILED_RESULTS_PER_POINT = (24  # the coordinates (float64, N x 3)
                           + 24  # their copy in the run's local frame (featdet.stages.local_frame)
                           + 24  # the normals used (float64, N x 3)
                           + 8  # delta0 (float64; also the saliency the selection returns)
                           + 4 + 1  # the boundary scores (float32) and flags (bool)
                           + 1 + 1)  # the selection's feature flags and the crease test's (bool)
#: ``crease_faces`` on a noise-free cloud: the detection tiles grow and fit the faces of their core
#: and halo (``featdet.tiling.tile.tile_face_codes``) and return a code a core point (uint8), which
#: the job holds as the tiles' results arrive; the job's own process then applies the cut's rule
#: (``featdet.levers.face_creases.face_line_rule``): the codes, the window (int64 ids, at most N),
#: the rule's three masks and its copy of the labels (bool each). No face, no k-NN row of the
#: whole cloud in the job's process.
TILED_FACE_CODES_PER_POINT = 1
TILED_CREASE_PER_POINT = TILED_FACE_CODES_PER_POINT + 8 + 3 + 1
#: A tile's faces (``tile_face_codes``, after its balls are freed), per point of the tile (core and
#: halo): the 32-NN rows (int32 x 32) and the growth's five int64 arrays (``face_planes``: the flatness
#: order, the regions' labels, the face ids, the labels' argsort and its gather), the rows read and the
#: codes (bool, uint8); beside what the tile holds for its results (``estimate_bytes``' per point).
TILE_FACES_PER_POINT = FACE_K * 4 + 5 * 8 + 1 + 1
#: While the tiles' results arrive (the peak: the crease test then asks the rows near the cut only,
#: measured below this phase on Fandisk, and ``crease_faces`` reads the tiles' codes): the results, the
#: kd cells' ids (int32), the halos' ids (int32) and normals (float32 x 3) for at most
#: TILE_HALO_FACTOR - 1 halo points a core point, and on a noisy cloud either the filtered copy of the
#: points (float64 x 3) with ``face_edges``' face-pair distances (float64) and, with ``scale_filtered``,
#: the base-scale delta0 (float64: the wide scale runs on the filtered cloud too; the filter ran) or
#: the base-scale delta0 alone (float64; the gate declined; with ``declined_lines`` also the slab
#: surfaces' face-pair distances, float64: 16 B, below the filtered case's 40) or, on a cloud
#: ``declined_walls='slabs'`` moved, the moved copy, its face-pair distances and base-scale delta0 (as the
#: filtered case) and, with ``slab_labels``, its walls (``SlabWalls``: wall ids int64 and rim flags bool,
#: 9 B), the largest counted; with ``crease_faces`` the codes (TILED_FACE_CODES_PER_POINT, counted in
#: :func:`tiled_job_bytes`).
TILED_TILES_PER_POINT = (TILED_RESULTS_PER_POINT + 4 + (TILE_HALO_FACTOR - 1) * (4 + 12)
                         + max(24 + 8 + 8, 24 + 8 + 8 + 9, 8 + 8))
#: ``slab_labels`` after the tiles (``featdet.stages.slab_labels`` on the whole cloud in the job's
#: process), beside the results: the moved copy (float64 x 3), the face-pair distances (float64), the
#: walls (9 B), then the larger of ``wall_interior``'s candidates (int64) and masks (bool x 2) and
#: ``line_band``'s copy of the features' coordinates and their skeleton (float64 x 3 each) with the
#: NumPy backend's KD-tree of the features (index intp and nodes, ~16 B; the copy and that tree are
#: freed before the skeleton's tree, no larger) and its two masks (bool), the features counted at
#: most N. Its balls and the skeleton's query are chunked (bounded whatever N: TILED_FIXED). Counted
#: from the arrays, not measured.
TILED_SLAB_LABELS_PER_POINT = 24 + 8 + 9 + max(8 + 2, 24 + 24 + 16 + 2)
#: The tiled job's constant part: the ridge test's chunked work on a noisy cloud (its 200K-row
#: query chunks' 3x3 sums, ~0.25-0.32 GB measured whatever N), the numba runtime's and the
#: pool's own, a reader's chunk, a writer's block.
TILED_FIXED = 300 * MB
#: The margin on the tiled job's own arrays: smaller than SAFETY, which covers the
#: model's extrapolation from 200K-point clouds and the neighbour counts; these are
#: fixed-size arrays per point, measured at the scale they apply to.
TILED_SAFETY = 1.15
#: Formats read chunk by chunk straight into the points array when tiled (the reader's
#: data never held whole: ``data_bytes`` does not count).
STREAMED_FORMATS = ("las", "laz")


#: A slab tile (``declined_walls='slabs'`` where the filter tiles decline,
#: :mod:`featdet.tiling.slabs`) holds its points' 65-NN rows and 17-NN rows (int32), the
#: ordered points and their tree, then the regions' growth and fits and (its second pass) the moved
#: copy: its peak measured over the process's RSS before the tile, one tile holding a 1M-point noisy
#: wall (``bench/slabmem.py``: the process's VmHWM; ``tracemalloc`` misses the numba kernels' arrays;
#: docs/benchmarks.md), 457.6 B a point in pass 1 and 507.8 B in pass 2 (since its second surface
#: pass and face lines; main 18572c5), the larger rounded up as
#: ``COSTS``' figures (to the next 50 B: 1850, 400). Above
#: the numba backend's ``per_point``: a slab tile's cells are smaller (the library's
#: :func:`featdet.tiling.slabs.slab_cell_points`, whose ``SLAB_TILE_COST_RATIO`` must be at least
#: this over the least ``per_point`` of ``COSTS``: tests/service/test_memory.py).
SLAB_TILE_PER_POINT = 550


def slab_tile_bytes(points: int) -> int:
    """Estimated peak of one slab tile's run of ``points`` points (its core and halo), in bytes:
    the backend's fixed cost and the larger of its ``per_point`` and :data:`SLAB_TILE_PER_POINT`."""
    c = backend_cost()
    return int(SAFETY * (c.fixed + points * max(c.per_point, SLAB_TILE_PER_POINT)))


def tile_bytes(points: int, neighbours: float, wide: bool = False, faces: bool = False) -> int:
    """Estimated peak of one tile's run of ``points`` points (its core and halo), in bytes:
    :func:`estimate_bytes` of that many points (no reader's data: a tile arrives as arrays); with
    ``faces`` (``crease_faces`` on a noise-free cloud: the tile grows its faces once its balls are
    freed) the larger of that and the faces' phase, the per-point cost and TILE_FACES_PER_POINT
    without the balls (measured: a 2.06M-point tile's faces peak ~160 MB above its balls' 750 MB).

    The Dask executor reserves it as each tile task's ``MEMORY`` resource
    (:func:`tile_task_bytes`); the local executor counts it in the job's estimate (its
    tiles run in the job's process, one at a time).
    """
    balls = estimate_bytes(points, neighbours, 0, wide=wide)
    return max(balls, estimate_bytes(points, 0.0, 0, extra_per_point=TILE_FACES_PER_POINT)) if faces else balls


def tiled_job_bytes(points: int, data_bytes: int = 0, extra_per_point: float = 0.0,
                    crease_faces: bool = True, slab_labels: bool = False) -> int:
    """The estimated peak of a tiled job's own process without its tiles, in bytes: the largest
    of its phases (the tiles' results arriving, ``TILED_TILES_PER_POINT``, with ``crease_faces``
    their codes; with ``crease_faces`` the cut's rule over the codes, ``TILED_CREASE_PER_POINT``
    beside the results; with ``slab_labels`` (the job may read a slab-moved cloud's labels against
    its walls: :func:`slab_labels_apply`) that stage, ``TILED_SLAB_LABELS_PER_POINT`` beside the
    results), its constant part and the process's step. Not the tiles' size: this process queries
    no kd cell's rows (the tiles grow the faces)."""
    held = points * (TILED_TILES_PER_POINT + (TILED_FACE_CODES_PER_POINT if crease_faces else 0))
    if crease_faces:
        held = max(held, points * (TILED_RESULTS_PER_POINT + TILED_CREASE_PER_POINT))
    if slab_labels:
        held = max(held, points * (TILED_RESULTS_PER_POINT + TILED_SLAB_LABELS_PER_POINT))
    # The data's bytes added as integers: their sum's float rounding would move the estimate by a byte.
    own = TILED_SAFETY * (TILED_FIXED + held) + SAFETY * points * max(float(extra_per_point), 0.0)
    return int(own) + 2 * data_bytes


def slabs_may_move(parsed: Any) -> bool:
    """Whether a job's slabs may run (and move the cloud): ``declined_walls='slabs'`` with the normal
    filter and ``denoise`` > 0."""
    return bool(parsed.declined_walls == "slabs" and parsed.denoise_mode == "normal_filter" and parsed.denoise > 0)


def slab_labels_apply(parsed: Any) -> bool:
    """Whether a tiled job may run ``slab_labels`` in its own process: the slabs may move the cloud
    (:func:`slabs_may_move`), ``face_edges`` on (the walls ride on the slabs' face-pair lines) and
    ``slab_labels`` on."""
    return bool(slabs_may_move(parsed) and parsed.face_edges != "off" and parsed.slab_labels != "off")


def tile_neighbours(params: Any, stats: Any) -> float:
    """K of a detection tile's stored balls: pi (r / spacing)^2 for the radius r the cloud's noise
    grows them to (``radius_noise``, at most MAX_NOISE_RADIUS_RATIO times the radius), as
    :func:`expected_neighbours` with the noise known. Not the widest reach
    (:func:`featdet.tiling.reach_lengths`, which also widens by ``scale_noise``): the wide balls are
    :func:`estimate_bytes`' ``wide`` term (16 K entries on NumPy; none stored on Numba), and a K of
    the wide radius counted them again (a 2.6M-point tile of a noisy 20M scene reserved 12 GB)."""
    if stats.spacing <= 0:
        return expected_neighbours(params)
    resolved = params.resolve(stats.spacing)
    r = ball_radius(resolved, params, stats.noise)
    return max(math.pi * (r / stats.spacing) ** 2, 1.0)


def tile_task_bytes(task: Any) -> int | None:
    """The ``MEMORY`` a tile task reserves on a Dask worker: :func:`tile_bytes` of its
    points (core and halo). A detection tile (:class:`featdet.tiling.TileTask`) knows the
    whole cloud's statistics, hence its balls' radius (grown with the noise: K of the stored balls,
    :func:`tile_neighbours`, the wide scale's as ``wide``); a statistics tile builds no ball (its
    k-NN rows are within the per-point cost: K = 0); a slab tile (:class:`featdet.tiling.slabs.SlabTask`)
    :func:`slab_tile_bytes`. None for anything else."""
    points, params = getattr(task, "points", None), getattr(task, "params", None)
    if points is None or params is None or not hasattr(params, "tile_points"):
        return None
    if isinstance(task, SlabTask):
        return slab_tile_bytes(int(points.shape[0]))
    stats = getattr(task, "stats", None)
    if stats is None:
        return tile_bytes(int(points.shape[0]), 0.0)
    k = tile_neighbours(params, stats)
    # The wide balls of scale_noise's second scale, on noisy clouds and (scale_filtered) filtered ones.
    wide = wide_scale_ratio(params, stats, stats.spacing) > 1.0
    return tile_bytes(int(points.shape[0]), k, wide, faces_in_tiles(params, stats))


def estimate(points: int, params: dict[str, Any] | None, max_job_memory_mb: float = 0.0, *,
             data_bytes: int = 0, radius_spacings: float | None = None,
             memory_budget_mb: float = 0.0, extra_per_point: float = 0.0,
             input_format: str | None = None, tiles_apart: bool = False) -> Estimate:
    """The job's :class:`Estimate`.

    A tiled job (more points than its ``tile_points``): :func:`tiled_job_bytes` plus, unless
    ``tiles_apart`` (a Dask cluster, where every tile task reserves its own memory), one
    tile of ``TILE_HALO_FACTOR`` × ``tile_points`` points (the local executor runs the tiles
    in the job's process, one at a time); a LAS/LAZ ``input_format`` is streamed (its
    ``data_bytes`` do not count). ``Estimate.tile`` is that tile's estimate (0 untiled).
    """
    k = min(expected_neighbours(params, radius_spacings=radius_spacings), max(points, 1))
    parsed = _parsed(params)
    tile = parsed.tile_points
    one_tile = 0
    if tile and points > tile:
        wide = has_wide_scale(parsed)
        faces = parsed.crease_faces and parsed.crease_band > 0  # face_line_features runs only then
        one_tile = tile_bytes(min(points, int(TILE_HALO_FACTOR * tile)), k, wide, faces)
        if slabs_may_move(parsed):
            # A declined noisy cloud's slab tiles run before the detection tiles, in cells sized so that
            # they never need more (slab_cell_points); the larger counted all the same.
            cell = slab_cell_points(tile, points)
            one_tile = max(one_tile, slab_tile_bytes(min(points, int(TILE_HALO_FACTOR * cell))))
        streamed = (input_format or "").lower().lstrip(".") in STREAMED_FORMATS
        need = tiled_job_bytes(points, 0 if streamed else data_bytes, extra_per_point, faces,
                               slab_labels_apply(parsed))
        if not tiles_apart:
            need += one_tile
    else:
        need = estimate_bytes(points, k, data_bytes, wide=has_wide_scale(parsed), extra_per_point=extra_per_point)
    available, source = available_bytes(max_job_memory_mb, memory_budget_mb)
    return Estimate(points, k, need, available, source, one_tile)


def remedy(params: dict[str, Any] | None, points: int | None = None) -> str:
    """A refusal's advice: what lowers this job's estimate (``points`` None: unknown, a job with
    ``tile_points`` counted as tiled)."""
    parsed = _parsed(params)
    tiled = bool(parsed.tile_points) and (points is None or points > parsed.tile_points)
    if not tiled:
        return ("send a smaller cloud or a smaller radius, or set tile_points (the memory is then "
                "bounded by the tile and the whole cloud's per-point arrays)")
    # The job's own process holds O(N) arrays (its largest phase: tiled_job_bytes); what is left to
    # lower is the tiles' part.
    slabs = TILED_RESULTS_PER_POINT + TILED_SLAB_LABELS_PER_POINT if slab_labels_apply(parsed) else 0
    per_point = max(TILED_TILES_PER_POINT + TILED_FACE_CODES_PER_POINT,
                    TILED_RESULTS_PER_POINT + TILED_CREASE_PER_POINT, slabs)
    return (f"send a smaller cloud or a smaller tile_points (the job's own process holds about "
            f"{per_point:.0f} bytes a point of the whole cloud, one tile the rest)")


def check(points: int, params: dict[str, Any] | None, max_job_memory_mb: float = 0.0, *,
          data_bytes: int = 0, radius_spacings: float | None = None,
          memory_budget_mb: float = 0.0, extra_per_point: float = 0.0,
          input_format: str | None = None) -> Estimate:
    """Raise :class:`MemoryLimitError` if the job cannot fit; else return the estimate."""
    est = estimate(points, params, max_job_memory_mb, data_bytes=data_bytes, radius_spacings=radius_spacings,
                   memory_budget_mb=memory_budget_mb, extra_per_point=extra_per_point,
                   input_format=input_format)
    if not est.fits:
        assert est.available is not None
        raise MemoryLimitError(
            f"The job would need about {est.need / MB:,.0f} MB of memory ({points:,} points, "
            f"about {est.neighbours:,.0f} neighbours per point) but only {est.available / MB:,.0f} MB "
            f"are {est.source}; {remedy(params, points)}.",
            est.need, est.available,
        )
    return est


def job_need(input_path: Path, input_format: str, params: dict[str, Any] | None,
             extra_per_point: float = 0.0, tiles_apart: bool = False) -> int | None:
    """Estimated bytes a stored job will need, from its file alone (no body is parsed):
    :func:`estimate`'s (a tiled job's too; ``tiles_apart`` as there).

    Binary formats: the point count their header declares.  Text formats: the number
    of lines, an upper bound on the points (header and blank lines count too), found
    by one pass over the file.  None when the file cannot tell (the worker will fail
    the job with the reader's message).
    """
    from featdet.io import inspect_cloud

    try:
        declared = inspect_cloud(Path(input_path), input_format)
        points = declared.points if declared is not None else count_lines(Path(input_path))
        data_bytes = declared.data_bytes if declared is not None else 0
        return estimate(points, params, data_bytes=data_bytes, extra_per_point=extra_per_point,
                        input_format=input_format, tiles_apart=tiles_apart).need
    except Exception:  # unreadable or malformed: not this function's to report
        return None


def count_lines(path: Path, chunk: int = 1 << 20) -> int:
    """Lines in a text file (a last line without a newline counts)."""
    lines, last = 0, b"\n"
    with open(path, "rb") as f:
        while block := f.read(chunk):
            lines += block.count(b"\n")
            last = block[-1:]
    return lines + (last != b"\n")


def process_rss(pid: int | None) -> int | None:
    """Resident memory of process ``pid`` in bytes (Linux /proc), None if unknown."""
    return None if pid is None else _proc_kb(f"/proc/{int(pid)}/status", "VmRSS")


def sampled_radius_spacings(points, radius_abs: float, samples: int = 256, seed: int = 0) -> float:
    """sqrt(K / pi) for an absolute radius: K counted around ``samples`` random points.

    Costs one KD-tree over the cloud (far smaller than the pipeline) and no neighbour
    lists (counts only).
    """
    import numpy as np
    from scipy.spatial import cKDTree

    n = points.shape[0]
    rng = np.random.default_rng(seed)
    idx = rng.choice(n, size=min(samples, n), replace=False)
    tree = cKDTree(points)
    counts = tree.query_ball_point(points[idx], float(radius_abs), return_length=True)
    k = float(np.mean(counts))
    return math.sqrt(k / math.pi)

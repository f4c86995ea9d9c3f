"""Load (or compile) every kernel once per process, before any job needs it.

The calls and their argument types come from the table :data:`WARM_UP` (float64
coordinates, int64 offsets, int32 kNN and CSR ids, bool masks: what the NumPy
modules' wrappers cast to), not from the public functions, so this module imports only
the kernel modules. A kernel whose wrapper passes kNN rows as given (int32 or int64:
``grow_regions``, ``line_rows``) has an entry for each type a detection passes it.
tests/test_warmup.py checks, in a fresh process, that after :func:`warm_up` a detection
of each path (the clean one; the normal filter; the declined clouds' clip and slabs; far
outliers; each tiled) compiles or loads no new signature.
"""

from __future__ import annotations

import gc
import os
import time

import numpy as np

from . import boundary, creases, facelines, faces, grid, neighbors, normals, order, saliency, sheets, sort, splitting


def _examples() -> dict[str, object]:
    """A small flat cloud and its neighbourhoods, in the kernels' argument types."""
    rng = np.random.default_rng(0)
    pts = rng.random((300, 3))
    pts[:, 2] *= 0.05
    nb = neighbors.knn(pts, 8)
    raw = normals.pca_normals(pts, nb)
    nrm = raw * normals.mst_orient_signs(pts, raw, nb)[:, None]
    ip, ind = neighbors.radius_csr(pts, 0.15, None, False)
    n = ip.size - 1
    ind = ind.astype(np.int32)
    return dict(pts=pts, nb=nb, nrm=np.ascontiguousarray(nrm), ip=ip, ind=ind, n=n,
                kmax=int(np.diff(ip).max()), mask=np.ones(ind.size, dtype=bool),
                no_mask=np.ones(1, dtype=bool), rows=np.arange(0, 300, 2, dtype=np.int64))


def _corner_args(a):
    """Arguments of creases.three_plane_rows (and its serial twin) on the examples."""
    m = a["rows"].size
    return (a["pts"], a["nrm"], a["rows"], a["nb"][a["rows"]], 0.05, 0.03, 0.98, 4, 2, 4, 0.15, 0.45, 30.0, 0.0, 1.0,
            np.zeros((m, 0, creases.KNOWN_WIDTH)), np.zeros(m, dtype=np.int64), np.zeros(m, dtype=bool),
            np.zeros(m, dtype=bool), np.ones(m, dtype=np.int8), np.zeros((m, 6)))


def _two_faces(a):
    """Two flat faces of the examples (x below / above 0.5): face, centroids, frames, coefs."""
    frames = np.ascontiguousarray(np.eye(3)[None].repeat(2, 0))
    return (a["pts"][:, 0] > 0.5).astype(np.int64), np.zeros((2, 3)), frames, np.zeros((2, 6))


def _line_args(a, row_dtype=np.int64):
    """Arguments of facelines.line_rows on the examples (:func:`_two_faces`), the kNN rows as
    ``row_dtype`` (the wrapper passes them as given: int32 kNN rows, int64 joined ones)."""
    m = a["rows"].size
    return (a["pts"], *_two_faces(a), a["rows"], a["nb"][a["rows"]].astype(row_dtype), 0.1, 30.0, 2, 0.05, 1.0,
            np.zeros(m, dtype=bool), np.zeros(m), np.zeros(m, dtype=bool))


def _smooth_args(a):
    """Arguments of facelines.smooth_rows on the examples (:func:`_two_faces`; int32 kNN rows, as
    crease_faces_smooth passes them)."""
    m = a["rows"].size
    return (a["pts"], *_two_faces(a), a["rows"], a["nb"][a["rows"]].astype(np.int32), 0.1, 30.0, 2, 1.0,
            np.zeros(m, dtype=bool), np.zeros(m, dtype=bool))


def _nearest_face_args(a):
    """Arguments of faces.nearest_row_faces on the examples (crease_faces' loose points joining the
    faces of their int32 kNN rows; :func:`_two_faces`)."""
    m = a["rows"].size
    return (a["pts"], a["rows"], a["nb"], a["nb"].shape[1], *_two_faces(a), 0.1, 1e-12,
            np.empty(m, dtype=np.int64), np.empty(m, dtype=bool))


def _cells_args(a):
    """Arguments of neighbors._cells_in_range on the examples (a tiled run's box of cells)."""
    _, _, dims, params, _, _ = grid.grid_frame(grid._bounds(a["pts"]), 0.15)
    return (a["pts"], params, dims, np.full(3, 2.0), np.full(3, 4.0), np.empty(a["n"], dtype=bool))


def _fit_args(a):
    """Arguments of faces.fit_faces on the examples (two regions: x below / above 0.5)."""
    ids = np.argsort(a["pts"][:, 0] > 0.5, kind="stable")
    counts = np.bincount((a["pts"][:, 0] > 0.5).astype(np.int64))
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]]).astype(np.int64)
    r = counts.size
    return (a["pts"], ids, starts, counts, 0.1, 0.05, 8, np.array([1.0, 0.5, 0.25]), 1e-12, np.zeros((r, 3)),
            np.zeros((r, 3, 3)), np.zeros((r, 6)), np.zeros(r), np.zeros(r, dtype=np.int8), np.zeros(a["n"], dtype=bool))


#: Every kernel entry point with example arguments (a function of :func:`_examples`).
WARM_UP = (
    (order.spatial_order, lambda a: (a["pts"],)),
    (order.morton_order, lambda a: (a["pts"],)),
    (neighbors.mean_spacing, lambda a: (a["pts"],)),
    (neighbors.knn_with_distances, lambda a: (a["pts"], 3)),
    (neighbors.knn_rows, lambda a: (a["pts"], 5, a["rows"])),
    (neighbors.knn_rows, lambda a: (a["pts"], 33, a["rows"])),
    (neighbors.leading_ties, lambda a: (a["pts"], a["nb"], 8, 1e-11, np.empty(a["n"], dtype=np.bool_))),
    (sort._radix_argsort, lambda a: (np.arange(5, dtype=np.int64)[::-1].copy(),)),
    (sort._take_rows, lambda a: (a["pts"], a["rows"])),
    (grid._same_coordinates, lambda a: (a["pts"], np.ascontiguousarray(a["pts"].T))),
    (neighbors.radius_csr, lambda a: (a["pts"], 0.15, None, True)),
    (neighbors.radius_csr, lambda a: (a["pts"], 0.15, a["pts"][:7], False)),
    (normals.local_planes, lambda a: (a["pts"], a["nb"])),
    (normals.plane_residuals, lambda a: (a["pts"], a["nb"], 5)),
    (normals.plane_residual_pair, lambda a: (a["pts"], a["nb"], 3, 5)),
    (normals.column_distances, lambda a: (a["pts"], a["nb"], 2, np.empty(a["n"]))),
    (normals.rows_plane_residuals, lambda a: (a["pts"], a["nb"][:50], 5)),
    (normals.two_scale_sig2, lambda a: (a["pts"][:, 0].copy(), a["pts"][:, 1].copy(), 8.0, 16.0, 1.5,
                                        a["mask"][: a["n"]], a["pts"][:, 2].copy(), True, np.empty(a["n"]))),
    (saliency.weight_terms_csr, lambda a: (a["pts"], a["nrm"], a["ip"], a["ind"], a["kmax"],
                                           np.empty(a["n"]), np.empty(a["n"]))),
    (saliency.centroid_projection_csr, lambda a: (a["pts"], a["nrm"], a["ip"], a["ind"], a["mask"], True,
                                                  np.empty(a["n"]))),
    (saliency.centroid_offsets_csr, lambda a: (a["pts"], a["ip"], a["ind"], a["no_mask"], False,
                                               np.empty((a["n"], 3)), np.empty(a["n"], dtype=np.int64))),
    (saliency.ball_offsets, lambda a: (a["pts"], 0.3)),
    (splitting.split_rows, lambda a: (a["pts"], a["nrm"], a["ip"], a["ind"], a["mask"], a["rows"], a["kmax"],
                                      a["mask"].copy())),
    (sheets.sheet_split_rows, lambda a: (a["pts"], a["nb"], a["rows"], 8, 0.05, 0.1, 0.2, 3, 2,
                                         np.zeros(a["n"], dtype=bool), np.zeros((a["n"], 3)),
                                         np.zeros(a["n"]), np.zeros(a["n"]))),
    (sheets.own_face_csr, lambda a: (a["pts"], a["ip"], a["ind"], a["mask"][: a["n"]], a["nrm"],
                                     np.zeros(a["n"]), a["mask"].copy())),
    (sheets.compact_csr, lambda a: (a["ip"].copy(), a["ind"].copy(), a["mask"])),
    (creases.two_plane_rows, lambda a: (a["pts"], a["nrm"], a["rows"], a["nb"][a["rows"]], 0.05, 0.98, 4, 2, 4,
                                        0.15, 0.45, 30.0, 0.0, np.zeros(a["rows"].size, dtype=bool),
                                        np.zeros(a["rows"].size), np.zeros(a["rows"].size),
                                        np.zeros(a["rows"].size, dtype=bool))),
    (creases.three_plane_rows, lambda a: _corner_args(a)),
    (creases.three_plane_rows_serial, lambda a: _corner_args(a)),
    (creases.quadric_rows, lambda a: (a["pts"], a["rows"], a["nb"][a["rows"]], np.zeros(a["rows"].size),
                                      np.zeros(a["rows"].size, dtype=bool))),
    (faces.grow_regions, lambda a: (a["pts"], a["nrm"], a["nb"], a["nb"].shape[1], np.arange(a["n"], dtype=np.int64),
                                    0.05, 0.96)),
    # int64 rows: the declined clouds' slab fit (featdet/levers/slabs.py) grows regions over its joined rows.
    (faces.grow_regions, lambda a: (a["pts"], a["nrm"], a["nb"].astype(np.int64), a["nb"].shape[1],
                                    np.arange(a["n"], dtype=np.int64), 0.05, 0.96)),
    (faces.nearest_row_faces, lambda a: _nearest_face_args(a)),
    (faces.row_agreement, lambda a: (a["nrm"], a["nb"], a["nb"].shape[1], np.empty(a["n"]))),
    (faces.key_position_order, lambda a: ((a["pts"][:, 2] * 4).astype(np.int64), a["pts"])),
    (faces.fit_faces, lambda a: _fit_args(a)),
    (facelines.line_rows, lambda a: _line_args(a)),
    (facelines.smooth_rows, lambda a: _smooth_args(a)),
    (facelines.line_rows, lambda a: _line_args(a, np.int32)),  # crease_faces' face lines over the kNN rows
    # The kNN of far outliers (beyond the grid's rings: noisy scans), by a scan of the cloud.
    (neighbors.far_rows_scan, lambda a: (a["pts"], a["rows"][:3], 4, np.empty((3, 4), dtype=np.int64),
                                         np.empty((3, 4)))),
    # Tiled runs: the kNN rows and radius balls of the cloud grid's cells one kd cell at a time.
    (neighbors._cells_in_range, lambda a: _cells_args(a)),
    (neighbors._longest_run, lambda a: (np.sort((a["pts"][:, 0] * 8).astype(np.int64)),)),
    (boundary.boundary, lambda a: (a["pts"], 0.3)),
    (boundary.boundary, lambda a: (a["pts"], 0.3, True)),
    (boundary.boundary_scores3, lambda a: (np.ascontiguousarray(np.eye(3)[None].repeat(2, 0)),)),
)

_WARM: dict[str, float] = {}


#: Seconds above which the parent's first step of :func:`warm_up` (:func:`_examples`, whose kernels it
#: runs, and the table's first entry) compiled rather than loaded: the cache is cold, so helpers are
#: worth starting. Measured on 2 shared cores: 0.55 s loaded from the cache, 59 s compiled.
COLD_FIRST_SECONDS = 5.0

#: Memory one helper interpreter of :func:`warm_up` may take (bytes). Helpers run only on a cold cache:
#: measured (VmHWM, 2 shared cores) 165 MB after the imports, 383 MB after compiling :func:`_examples`,
#: 851 MB after compiling the whole table in one process; a helper compiles at most half of it.
HELPER_BYTES = 620 * 2**20

# A helper process of warm_up(processes=N): compiles share INDEX of N into the on-disk cache.
_SHARE = ("import sys; from featdet.kernels.warmup import warm_share; "
          "warm_share(int(sys.argv[1]), int(sys.argv[2]))")


def _read_int_pair(path: str) -> tuple[int | None, int | None]:
    """The first two words of a cgroup file as integers ("max" and absent files: None)."""
    try:
        words = open(path).read().split()
    except OSError:
        return None, None
    vals = [int(w) if w.lstrip("-").isdigit() else None for w in words[:2]] + [None, None]
    return vals[0], vals[1]


def _cgroup_cpus(cgroup: str) -> int | None:
    """CPUs of the cgroup's quota (docker --cpus, Kubernetes limits), rounded up; None: no quota."""
    quota, period = _read_int_pair(os.path.join(cgroup, "cpu.max"))  # v2: "QUOTA PERIOD" or "max PERIOD"
    if period is None:
        for d in ("cpu", "cpu,cpuacct", ""):  # v1: two files, quota -1 for none
            quota, _ = _read_int_pair(os.path.join(cgroup, d, "cpu.cfs_quota_us"))
            period, _ = _read_int_pair(os.path.join(cgroup, d, "cpu.cfs_period_us"))
            if period:
                break
    if not quota or quota <= 0 or not period:
        return None
    return -(-quota // period)


def _available_bytes(proc: str, cgroup: str) -> int | None:
    """Memory this process may still use: MemAvailable, or its cgroup's limit minus usage if lower."""
    found = []
    try:
        for line in open(os.path.join(proc, "meminfo")):
            if line.startswith("MemAvailable:"):
                found.append(int(line.split()[1]) * 1024)
    except (OSError, ValueError, IndexError):
        pass
    for limit, usage in (("memory.max", "memory.current"),  # v2
                         ("memory/memory.limit_in_bytes", "memory/memory.usage_in_bytes")):  # v1
        lim, _ = _read_int_pair(os.path.join(cgroup, limit))
        use, _ = _read_int_pair(os.path.join(cgroup, usage))
        if lim is not None and use is not None and lim < 2**60:  # v1 "no limit" is ~2**63
            found.append(max(lim - use, 0))
    return min(found) if found else None


def warm_processes(proc: str = "/proc", cgroup: str = "/sys/fs/cgroup", helper_bytes: int = HELPER_BYTES,
                   cores: int | None = None) -> int:
    """Processes :func:`warm_up` should compile a cold cache on (its ``processes``), at least 1.

    The fewest of: the cores of this process's CPU affinity (``cores`` if given), the cgroup's CPU
    quota rounded up (the affinity ignores it: a container limited to 2 CPUs on a 64-core node sees
    64), the entries of :data:`WARM_UP`, and the available memory (``proc``/meminfo's MemAvailable,
    or the cgroup's limit minus usage) over ``helper_bytes`` (:data:`HELPER_BYTES`). ``proc`` and
    ``cgroup`` are the directories read (tests pass fake ones).
    """
    if cores is None:
        try:
            cores = len(os.sched_getaffinity(0))
        except AttributeError:  # not on Linux
            cores = os.cpu_count() or 1
    caps = [cores, len(WARM_UP)]
    cpus = _cgroup_cpus(cgroup)
    if cpus is not None:
        caps.append(cpus)
    avail = _available_bytes(proc, cgroup)
    if avail is not None:
        caps.append(avail // helper_bytes)
    return max(min(caps), 1)


def warm_share(index: int, count: int) -> None:
    """Load or compile the entries ``index::count`` of :data:`WARM_UP` (a helper of :func:`warm_up`)."""
    examples = _examples()
    for kernel, args in WARM_UP[index::count]:
        kernel(*args(examples))


def warm_up(omp_wait_policy: str | None = "PASSIVE", processes: int = 1) -> float:
    """Load (or compile, the first time on a machine) every kernel; seconds taken.

    Call it once per process before timing-sensitive work, e.g. in each service
    worker's initializer: afterwards no job pays for compilation or cache loading.
    Idempotent: later calls return at once.

    ``omp_wait_policy`` sets ``OMP_WAIT_POLICY`` (unless the environment already does)
    before the first parallel kernel starts the OpenMP threads. ``"PASSIVE"`` (the
    default, for service workers: several processes share the cores) makes idle
    threads sleep instead of spinning: 20K-point jobs from 4 clients on 2 workers
    went from 6.3 to 9.7 jobs/s on 2 cores. A lone process (the CLI, which does not
    call this) is ~0.1 s faster at 200K points with spinning threads; pass None to
    leave the policy alone.

    ``processes`` > 1 (e.g. :func:`warm_processes`) compiles a cold cache on that many cores:
    Numba compiles one function at a time. This process first loads or compiles
    :func:`_examples` and the table's first entry; only if that took over
    :data:`COLD_FIRST_SECONDS` (a cold cache) does it start ``processes - 1`` helper
    interpreters, each taking a share of the table (:func:`warm_share`) while it takes its own,
    then loads their shares from the cache. A warm cache starts no helper (~1 s).
    ``_WARM["helpers"]`` records how many were started.
    """
    if "seconds" in _WARM:
        return 0.0
    if omp_wait_policy:
        os.environ.setdefault("OMP_WAIT_POLICY", omp_wait_policy)
    t0 = time.perf_counter()
    examples = _examples()
    kernel, args = WARM_UP[0]
    kernel(*args(examples))
    # Decided before any helper starts: a warm cache pays no interpreter starts (~165 MB each).
    cold = time.perf_counter() - t0 > COLD_FIRST_SECONDS
    processes = min(max(processes, 1), len(WARM_UP)) if cold else 1
    helpers = []
    if processes > 1:
        import subprocess
        import sys

        helpers = [subprocess.Popen([sys.executable, "-c", _SHARE, str(i), str(processes)],
                                    stdout=subprocess.DEVNULL) for i in range(1, processes)]
    for kernel, args in WARM_UP[::processes]:
        kernel(*args(examples))
    for helper in helpers:
        helper.wait()  # a helper that failed leaves its share to the loop below, which compiles it
    for kernel, args in WARM_UP:  # the helpers' shares: loaded from the cache (compiled if not there)
        kernel(*args(examples))
    _WARM["helpers"] = len(helpers)
    # Everything loaded so far lives as long as the process: keep the cyclic GC from
    # walking it in every later full collection (a service worker's jobs run faster).
    gc.freeze()
    _WARM["seconds"] = time.perf_counter() - t0
    return _WARM["seconds"]

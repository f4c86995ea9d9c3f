"""A fresh worker's warm-up (:func:`featdet.kernels.warmup.warm_up`) loads every kernel a detection uses.

A kernel missing from the table is compiled, or loaded from the cache, inside a job instead:
seconds and tens of MB once a process, which also disturbs the service's memory admission.
"""

from __future__ import annotations

import pytest

import featdet
from featdet import _backend, synthetic

needs_numba = pytest.mark.skipif(not _backend.HAVE_NUMBA, reason="numba is not installed")


@needs_numba
def test_warm_up_loads_every_kernel_a_detection_uses(monkeypatch):
    import importlib
    import pkgutil

    import featdet.kernels
    from featdet.kernels.warmup import warm_up

    warm_up()
    assert warm_up() == 0.0  # idempotent
    monkeypatch.setattr(_backend, "BACKEND", "numba")
    modules = [importlib.import_module(f"featdet.kernels.{m.name}") for m in pkgutil.iter_modules(featdet.kernels.__path__)]

    def signatures():
        return {(m.__name__, name): len(f.signatures) for m in modules for name, f in vars(m).items()
                if hasattr(f, "signatures")}

    before = signatures()
    for params in (None, {"preset": "paper"}, {"preset": "paper", "normals": "input"}):
        c = synthetic.cube(3000, seed=4)
        featdet.detect(featdet.PointCloud.from_arrays(c.points, c.normals), params)
    after = signatures()
    assert after == before, "a detection compiled a kernel that warm_up() did not"


# A fresh worker (a new interpreter: no kernel any earlier test loaded): warm_up(), then one detection
# of each path, each checked for the kernel signatures it added (compiled, or loaded from the cache)
# beyond warm_up()'s. The clouds are small ones that reach each path (the denoising each takes is
# printed with its misses, and the test checks it).
WARM_PATHS_PROBE = """
import importlib, json, math, pkgutil
import numpy as np
import featdet, featdet.kernels
from featdet import synthetic
from featdet.kernels.warmup import warm_up

warm_up(processes=2)  # the parallel form conftest uses: a warm cache starts no helper, loads all here
modules = [importlib.import_module(f"featdet.kernels.{m.name}") for m in pkgutil.iter_modules(featdet.kernels.__path__)]

def signatures():
    return {(m.__name__, name, str(s)) for m in modules for name, f in vars(m).items()
            if hasattr(f, "signatures") and getattr(f, "__module__", None) == m.__name__ for s in f.signatures}

def wall(n):  # two sheets 2 spacings apart, noise 0.5 spacings (tests/test_slabs.py's): declined, slabs
    rng = np.random.default_rng(7)
    h = 1.0 / math.sqrt(n)
    clean = np.c_[rng.random((2 * n, 2)), np.repeat([0.0, 2.0 * h], n)]
    return clean + rng.normal(0.0, 0.5 * h, clean.shape)

def noisy_cube(n):  # noise of one spacing (service.memory_measure's): declined, no wall, clipped
    p = synthetic.cube(n, seed=1).points
    return p + np.random.default_rng(0).normal(0.0, math.sqrt(6.0 / n), p.shape)

paths = {
    "clip": (noisy_cube(1500), {}),
    "clip, a far outlier": (np.vstack([noisy_cube(1500), [[0.5, 0.5, 4.0]]]), {}),
    "slabs": (wall(1500), {}),
    "normal_filter": (synthetic.two_planes(4000, seed=3, noise=0.003).points, {}),
    "clean": (synthetic.cube(1500, seed=4).points, {}),
    "clean, narrow faces": (synthetic.cylinder(3000, seed=1).points, {}),
    "tiled clip": (noisy_cube(2000), {"tile_points": 1000}),
    "tiled slabs": (wall(1000), {"tile_points": 1000}),
    "tiled normal_filter": (synthetic.two_planes(4000, seed=3, noise=0.003).points, {"tile_points": 2000}),
    "tiled clean": (synthetic.cube(2000, seed=4).points, {"tile_points": 1000}),
}
out = {}
for name, (points, params) in paths.items():
    before = signatures()
    d = featdet.detect(points, params, map_tiles=map)
    out[name] = {"denoising": d.diagnostics["denoising"], "wide": d.params.wide_radius_abs,
                 "misses": sorted(f"{m}.{k}{s}" for m, k, s in signatures() - before)}
print(json.dumps(out))
"""


@needs_numba
def test_warm_up_loads_every_kernel_of_every_path_in_a_fresh_process():
    import json

    from test_kernel_cache import _fresh

    got = json.loads(" ".join(_fresh(WARM_PATHS_PROBE)))
    paths = {"clip": "clip", "clip, a far outlier": "clip", "slabs": "slabs", "normal_filter": "normal_filter",
             "clean": None, "clean, narrow faces": None, "tiled clip": "clip", "tiled slabs": "slabs",
             "tiled normal_filter": "normal_filter", "tiled clean": None}
    assert {name: r["denoising"] for name, r in got.items()} == paths  # each cloud takes its path
    assert got["clip"]["wide"] > 0 and got["normal_filter"]["wide"] > 0  # scale_noise, scale_filtered
    missed = {name: r["misses"] for name, r in got.items() if r["misses"]}
    assert not missed, f"detections compiled (or loaded) kernels that warm_up() did not: {missed}"


@needs_numba
def test_the_service_warms_up_on_every_core_only_where_it_is_alone(monkeypatch, tmp_path):
    """service.worker.warm_up hands its ``processes`` to featdet's (one by default: a Dask worker's
    plugin); the local executor's first worker, alone on the machine, is given the usable cores."""
    import os

    from featdet.kernels import warmup
    from service import app, worker
    from service.metrics import ServiceMetrics
    from service.settings import Settings
    from service.store import SQLiteJobStore

    seen = []
    monkeypatch.setattr(warmup, "warm_up", lambda processes=1, **_: seen.append(processes) or 0.0)
    monkeypatch.setattr(_backend, "BACKEND", "numba")
    assert worker.warm_up(processes=3) == os.getpid() and seen == [3]
    worker.warm_up()
    assert seen == [3, 1]
    settings = Settings.load({}, data_dir=tmp_path)
    ex = app.local_executor(settings, SQLiteJobStore(tmp_path / "jobs.sqlite3", tmp_path), ServiceMetrics())
    assert ex._warm_processes == app.warm_cores() == warmup.warm_processes() <= len(os.sched_getaffinity(0))


def _fake_system(root, meminfo_kb=None, files=()):
    """A fake /proc (its meminfo) and /sys/fs/cgroup under ``root``: ``files`` maps cgroup paths to text."""
    proc, cgroup = root / "proc", root / "cgroup"
    proc.mkdir()
    cgroup.mkdir()
    if meminfo_kb is not None:
        (proc / "meminfo").write_text(f"MemTotal:       99999999 kB\nMemAvailable:   {meminfo_kb} kB\n")
    for name, text in dict(files).items():
        (cgroup / name).parent.mkdir(parents=True, exist_ok=True)
        (cgroup / name).write_text(text)
    return str(proc), str(cgroup)


@needs_numba
@pytest.mark.parametrize("meminfo_kb, files, cores, expected", [
    (None, {}, 64, 45),  # nothing known but the affinity: the table's entries (45) cap it
    (None, {}, 3, 3),
    (None, {"cpu.max": "150000 100000\n"}, 64, 2),  # v2 quota 1.5 CPUs: rounded up
    (None, {"cpu.max": "max 100000\n"}, 8, 8),  # v2, no quota
    (None, {"cpu/cpu.cfs_quota_us": "200000\n", "cpu/cpu.cfs_period_us": "100000\n"}, 64, 2),  # v1
    (None, {"cpu/cpu.cfs_quota_us": "-1\n", "cpu/cpu.cfs_period_us": "100000\n"}, 6, 6),  # v1, no quota
    (3 * 1024, {}, 64, 3),  # MemAvailable: 3 helpers' worth
    (100, {}, 64, 1),  # at least 1
    (10**9, {"memory.max": str(5 * 1024**2 + 7) + "\n", "memory.current": str(1024**2) + "\n"}, 64, 4),  # v2
    (10**9, {"memory.max": "max\n", "memory.current": "5\n"}, 8, 8),
    (10**9, {"memory/memory.limit_in_bytes": str(9223372036854771712), "memory/memory.usage_in_bytes": "1"}, 5, 5),
    (10**9, {"memory/memory.limit_in_bytes": str(3 * 1024**2), "memory/memory.usage_in_bytes": "0"}, 64, 3),  # v1
])
def test_warm_processes_is_capped_by_quota_memory_and_table(tmp_path, meminfo_kb, files, cores, expected):
    from featdet.kernels.warmup import WARM_UP, warm_processes

    assert len(WARM_UP) == 45  # the cases above count on it
    proc, cgroup = _fake_system(tmp_path, meminfo_kb, files)
    assert warm_processes(proc, cgroup, helper_bytes=1024**2, cores=cores) == expected


# A fresh process: warm_up(processes=4) on the (warm) cache; "cold" makes every first step count as a cold
# cache's, which must start the 3 helpers and still load everything.
HELPERS_PROBE = """
import sys
from featdet.kernels import warmup
if sys.argv[1] == "cold":
    warmup.COLD_FIRST_SECONDS = -1.0
warmup.warm_up(processes=4)
print(warmup._WARM["helpers"])
"""


@needs_numba
def test_a_warm_cache_starts_no_helper_a_cold_one_does():
    from test_kernel_cache import _fresh

    assert _fresh(HELPERS_PROBE, "warm") == ["0"]
    assert _fresh(HELPERS_PROBE, "cold") == ["3"]

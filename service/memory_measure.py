"""Measures the memory cost model's constants (``memory.COSTS``) on the real worker pipeline.

``python -m service.memory_measure`` runs every (backend, configuration, size) in a fresh
process and writes bench/out/memory.json; round the fitted costs up into ``memory.COSTS``.
It sits above :mod:`service.worker` (it runs the pipeline), which in turn reads the
estimate from :mod:`service.memory`.
"""

from __future__ import annotations

import math
import os
from pathlib import Path

from . import memory

CONFIGS = {  # name -> params: K = 8 (radius 1.6) and 113 (radius 6), boundaries on and off
    "boundary": {"boundary_threshold": 0.45},
    "default": {},  # boundaries off
    "paper": {"preset": "paper"},
    "radius-6": {"radius": 6.0, "boundary_threshold": 1.0},
    "noisy": {},  # the defaults on a cube with Gaussian noise of one spacing: the widest balls
}
NOISY_SIGMA_SPACINGS = 1.0


def _measure_one(n: int, config: str, backend: str, out: str) -> None:
    """Peak RSS of the worker pipeline on an n-point cube, over the warm worker's RSS.

    In a fresh process: import and warm up as a worker does, then fork twice: a child
    that exits at once (its ``ru_maxrss`` is the warm process's RSS, inherited) and one
    that runs the pipeline (its ``ru_maxrss`` is that plus the job's peak); both read
    with ``resource.getrusage(RUSAGE_CHILDREN)``.
    """
    import json
    import resource
    import tempfile

    os.environ["FEATDET_BACKEND"] = backend
    # GNU OpenMP does not survive fork(); Numba's own thread pool does (same memory use).
    os.environ.setdefault("NUMBA_THREADING_LAYER", "workqueue")
    import numpy as np

    import featdet
    from featdet import synthetic

    from . import worker

    worker.warm_up()
    params = CONFIGS[config]

    def report(progress: float, message: str) -> None:
        pass

    def child_peak(task) -> int:
        pid = os.fork()
        if pid == 0:
            try:
                task()
            finally:
                os._exit(0)
        _, status = os.waitpid(pid, 0)
        if status != 0:
            raise RuntimeError(f"measurement child failed ({status})")
        return resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss * 1024

    with tempfile.TemporaryDirectory() as tmp:
        def cube(m: int):
            pts = synthetic.cube(m, seed=1).points
            if config == "noisy":  # a unit cube: spacing ~ sqrt(6 / m)
                sigma = NOISY_SIGMA_SPACINGS * math.sqrt(6.0 / m)
                pts = pts + np.random.default_rng(0).normal(0.0, sigma, pts.shape)
            return pts

        # A small cloud of the same kind first, so that its path's first-use costs are paid here and
        # not in the measured child: a warm worker's cost, as the estimate means. warm_up() loads the
        # kernels, but the pipeline's first run also imports its lazy modules (the runners, schemas,
        # applications) and first-touches memory, which a warm worker has already paid for.
        small = Path(tmp, "small.npy")
        np.save(small, cube(2000))
        worker.run_pipeline(small, Path(tmp, "small", "results"), params, None, report)
        big = Path(tmp, "big.npy")
        np.save(big, cube(n))
        base = child_peak(lambda: None)
        peak = child_peak(lambda: worker.run_pipeline(big, Path(tmp, "big", "results"), params, None, report))
    with open(out, "w") as f:
        json.dump({"n": n, "config": config, "params": params, "backend": featdet._backend.BACKEND,
                   "k": memory.expected_neighbours(params), "base": base, "peak": peak, "cost": peak - base}, f)


def measure(sizes=(50_000, 200_000), configs=tuple(CONFIGS), backends=("numpy", "numba")) -> dict:
    """Measure every (backend, config, size); fit cost = fixed + N * per_point per config,
    and per_point = PER_POINT + PER_NEIGHBOUR * K over the configs."""
    import json
    import subprocess
    import sys
    import tempfile

    rows = []
    for backend in backends:
        for config in configs:
            for n in sizes:
                with tempfile.NamedTemporaryFile(suffix=".json") as tf:
                    subprocess.run([sys.executable, "-m", "service.memory_measure", "_one", str(n), config, backend,
                                    tf.name], check=True)
                    rows.append(json.loads(Path(tf.name).read_text()))
                r = rows[-1]
                print(f"{r['backend']:6s} {config:12s} n={n:>8,} K={r['k']:6.1f} cost={r['cost'] / memory.MB:8.1f} MB "
                      f"({r['cost'] / n:7.0f} B/point)", flush=True)
    fits = []
    for backend in backends:
        for config in configs:
            pts = sorted((r["n"], r["cost"], r["k"]) for r in rows if r["backend"] == backend and r["config"] == config)
            (n0, c0, k), (n1, c1, _) = pts[0], pts[-1]
            slope = (c1 - c0) / (n1 - n0)
            fits.append({"backend": backend, "config": config, "k": k, "per_point": slope,
                         "fixed": c0 - slope * n0})
    costs = {}
    for backend in backends:
        mine = [f for f in fits if f["backend"] == backend]
        ks = sorted({f["k"] for f in mine})
        worst = [max(f["per_point"] for f in mine if f["k"] == k) for k in ks]  # largest slope at each K
        b = (worst[-1] - worst[0]) / (ks[-1] - ks[0]) if len(ks) > 1 else 0.0
        a = worst[0] - b * ks[0]
        costs[backend] = {"per_point": a, "per_neighbour": b, "fixed": max(f["fixed"] for f in mine)}
    summary = {"rows": rows, "fits": fits, "costs": costs}
    for f in fits:
        print(f"fit {f['backend']:6s} {f['config']:12s} K={f['k']:6.1f}: {f['per_point']:7.0f} B/point, "
              f"fixed {f['fixed'] / memory.MB:6.1f} MB")
    for backend, c in costs.items():
        print(f"{backend}: per point {c['per_point']:.0f} + {c['per_neighbour']:.1f} * K bytes; "
              f"fixed {c['fixed'] / memory.MB:.0f} MB")
    return summary


if __name__ == "__main__":
    import json
    import sys

    if len(sys.argv) >= 2 and sys.argv[1] == "_one":
        _measure_one(int(sys.argv[2]), sys.argv[3], sys.argv[4], sys.argv[5])
    elif len(sys.argv) == 1:
        summary = measure()
        out = Path("bench/out/memory.json")
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(json.dumps(summary, indent=2) + "\n")
        print(f"wrote {out}")
    else:
        print("usage: python -m service.memory_measure", file=sys.stderr)
        sys.exit(2)

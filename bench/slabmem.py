"""A slab tile's peak memory per point: ``python bench/slabmem.py --points 1000000``.

One slab tile (:func:`featdet.tiling.slabs.run_slab_tile`) holding a whole noisy wall (two
sheets 2 spacings apart, isotropic Gaussian noise of 0.5 spacings: the cloud the normal filter
declines and the slabs move) runs in a fresh process per pass, after a small warm-up tile that
loads the numba kernels; the process's ``VmRSS`` before the tile and its ``VmHWM`` after, and their
difference per point of the tile (``tracemalloc`` does not see the numba kernels' arrays).
The wall's statistics (the growth's limit) come from a process of their own; pass 1 (the
residuals) runs next and gives pass 2 (the moves) its σ_f. Each pass also reports the RSS around
the tile's steps and the peak during each (VmHWM reset by ``clear_refs``). JSON lines.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))


def _status(key: str) -> int:
    with open("/proc/self/status") as fh:
        for line in fh:
            if line.startswith(key + ":"):
                return int(line.split()[1]) * 1024
    return 0


def wall(points: int, seed: int = 7, gap: float = 2.0, sigma: float = 0.5):
    """Two parallel sheets of ``points // 2`` points each on the unit square, ``gap`` spacings
    apart, noise ``sigma`` spacings (tests/test_slabs.py's wall at any size)."""
    import numpy as np

    n = points // 2
    rng = np.random.default_rng(seed)
    h = 1.0 / np.sqrt(n)
    xy = rng.random((2 * n, 2))
    clean = np.c_[xy, np.repeat([0.0, gap * h], n)]
    return clean + rng.normal(0.0, sigma * h, clean.shape)


def _reset_hwm() -> bool:
    """Reset this process's VmHWM to its current RSS (Linux ``clear_refs`` 5); False if refused."""
    try:
        with open("/proc/self/clear_refs", "w") as fh:
            fh.write("5")
        return True
    except OSError:
        return False


def _phases(module, names, rows, gaps):
    """Wrap ``module``'s functions ``names``: each call appends (name, RSS on entry, VmHWM during
    the call, RSS on exit) in MB to ``rows``, and the VmHWM on its entry (bytes) to ``gaps``."""
    import functools

    for name in names:
        fn = getattr(module, name)

        @functools.wraps(fn)
        def wrapped(*a, _fn=fn, _name=name, **k):
            gaps.append(_status("VmHWM"))  # the peak since the previous step (between the steps)
            before = _status("VmRSS")
            _reset_hwm()
            out = _fn(*a, **k)
            rows.append((_name, before / 1e6, _status("VmHWM") / 1e6, _status("VmRSS") / 1e6))
            return out

        setattr(module, name, wrapped)


def one_tile(points: int, height: float | None, sigma_f: float | None) -> dict:
    """One slab tile of the wall in this process: its figures (``height`` None: the wall's
    growth limit, ``denoise`` x σ̂, is computed and returned instead)."""
    import numpy as np

    from featdet.levers.slabs import surface_noise
    from featdet.params import parse_params
    from featdet.stages import cloud_stats
    from featdet.tiling import kd_cells, slabs
    from featdet.tiling.maps import release_memory

    params = parse_params({})
    if height is None:
        stats = cloud_stats(wall(points), params)
        return {"height": params.denoise * stats.noise, "spacing": stats.spacing, "noise": stats.noise}

    def task(cloud, h, sf):
        (ids, lo, hi), = kd_cells(cloud, cloud.shape[0])
        return slabs.SlabTask(0, cloud, np.ones(cloud.shape[0], bool), lo, hi, 0.0, params, h, sf)

    small, grow = wall(5_000, seed=1), height * np.sqrt(points / 5_000)  # the kernels, the runtime
    res = slabs.run_slab_tile(task(small, grow, None))
    slabs.run_slab_tile(task(small, grow, surface_noise([res.residuals]) or 1e-3))
    t = task(wall(points), height, sigma_f)
    rows: list = []
    gaps: list = []
    _phases(slabs, ["spatially_ordered", "knn", "closure", "knn_halo_needed", "slab_regions", "slab_surfaces",
                    "kept_surfaces", "slab_moved"], rows, gaps)
    release_memory()
    rss = _status("VmRSS")
    reset = _reset_hwm()
    res = slabs.run_slab_tile(t)
    # With the HWM reset by each step, the tile's peak is the largest of the steps' and between them.
    peak = max([r[2] * 1e6 for r in rows] + gaps + [_status("VmHWM")])
    out = {"points": points, "pass": 1 if sigma_f is None else 2, "rss_before_mb": rss / 1e6, "hwm_reset": reset,
           "peak_mb": peak / 1e6, "per_point": (peak - rss) / points,
           "steps_mb": [(n, round(a), round(b), round(c)) for n, a, b, c in rows]}
    if sigma_f is None:
        out["sigma_f"] = surface_noise([res.residuals])
    else:
        out["walls"] = res.walls
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--points", type=int, default=1_000_000)
    ap.add_argument("--height", type=float, default=None, help="(internal) the growth's limit")
    ap.add_argument("--sigma-f", type=float, default=None, help="(internal) run pass 2 in this process")
    ap.add_argument("--one", action="store_true", help="(internal) one step in this process")
    a = ap.parse_args(argv)
    if a.one:
        print(json.dumps(one_tile(a.points, a.height, a.sigma_f)))
        return 0
    cmd = [sys.executable, __file__, "--one", "--points", str(a.points)]

    def child(*more):
        out = json.loads(subprocess.run(cmd + list(more), check=True, capture_output=True, text=True).stdout)
        print(json.dumps(out), flush=True)
        return out

    height = child()["height"]  # the wall's statistics in a process of their own
    first = child("--height", repr(height))
    child("--height", repr(height), "--sigma-f", repr(first["sigma_f"]))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

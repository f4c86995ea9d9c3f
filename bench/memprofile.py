"""Where a tiled job's own process holds its memory: ``python bench/memprofile.py SCENE.laz``.

Runs the service's job pipeline (:func:`service.worker.run_pipeline`: read, detect,
write the results) in this process on a LAS/LAZ scene with ``tile_points``, the tiles
on a local pool of ``--workers`` processes (so this process is the job's worker, the
tiles' memory is elsewhere, as on a Dask cluster), and prints this process's RSS over
its steps: for each wrapped step, the RSS on entry, the peak during it (sampled every
50 ms) and on exit, in MB (10⁶ bytes); then the whole run's peak (``VmHWM``) and the
largest peak RSS of the pool's tile processes (``ru_maxrss`` of the reaped children: a
tile's run, with ``--workers`` ≥ 2).
``--tile-points 0``: the untiled job (the whole pipeline in this process).
"""

from __future__ import annotations

import argparse
import functools
import json
import sys
import tempfile
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))


def _rss(key: str = "VmRSS") -> int:
    with open("/proc/self/status") as fh:
        for line in fh:
            if line.startswith(key + ":"):
                return int(line.split()[1]) * 1024
    return 0


class Sampler:
    def __init__(self):
        self.peak = 0
        self.rows: list[tuple[str, int, int, int]] = []
        self.stack: list[list] = []
        self._stop = threading.Event()
        threading.Thread(target=self._run, daemon=True).start()

    def _run(self):
        while not self._stop.is_set():
            r = _rss()
            self.peak = max(self.peak, r)
            for frame in self.stack:
                frame[1] = max(frame[1], r)
            time.sleep(0.05)

    def _drop(self, frame: list) -> None:  # by identity: two open frames may hold equal values
        self.stack[:] = [f for f in self.stack if f is not frame]

    def wrap(self, module, name: str, label: str | None = None):
        fn = getattr(module, name)
        label = label or name

        @functools.wraps(fn)
        def wrapped(*a, **k):
            frame = [_rss(), _rss()]
            self.stack.append(frame)
            try:
                return fn(*a, **k)
            finally:
                self._drop(frame)
                after = _rss()
                self.rows.append((label, frame[0], max(frame[1], after), after))

        setattr(module, name, wrapped)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("scene")
    ap.add_argument("--tile-points", type=int, default=2_000_000)
    ap.add_argument("--workers", type=int, default=1, help="tile processes (the pool)")
    ap.add_argument("--warm", action="store_true",
                    help="load the compiled kernels first (service.worker.warm_up, as a service worker starts): "
                         "'idle' is then the worker's idle footprint, what service.memory estimates over")
    ap.add_argument("--crease-steps", action="store_true",
                    help="also the crease test's parts (crease_bands, the faces of crease_faces, supported_features)")
    ap.add_argument("--params", default="{}", help="more detection params, JSON (e.g. '{\"crease_faces\": false}')")
    args = ap.parse_args(argv)

    import featdet.io
    import featdet.tiling.run as run
    import featdet.tiling.stats as stats
    from featdet.tiling import process_map
    from service import worker

    if args.warm:
        worker.warm_up()
    idle = _rss()
    s = Sampler()
    s.wrap(featdet.io, "read_cloud")
    s.wrap(stats, "tiled_cloud_stats")
    for name in ("_filtered", "auto_cut", "lean_one_round", "creases", "thinned_band", "_reconcile_signs",
                 "diagnostics_of"):
        s.wrap(run, name)
    if args.crease_steps:
        import featdet.levers.face_creases as fc
        import featdet.stages as stages

        for name in ("crease_bands", "face_line_features", "supported_features"):
            s.wrap(stages, name)
        for name in ("knn", "flatness_order", "grow_regions", "face_planes", "_join_loose", "narrow_faces"):
            s.wrap(fc, name, f"  faces: {name}")
    s.wrap(featdet.io, "write_result_ply")
    s.wrap(featdet.io, "write_result")
    s.wrap(json, "dumps")
    pool = process_map(args.workers)

    def tiles(fn, tasks):  # the tiles' map, as one step per pass (statistics, detection)
        frame = [_rss(), _rss()]
        s.stack.append(frame)
        try:
            yield from pool(fn, tasks)
        finally:
            s._drop(frame)
            after = _rss()
            s.rows.append((f"map {fn.__name__}", frame[0], max(frame[1], after), after))

    out = Path(tempfile.mkdtemp(prefix="featdet-memprofile-"))
    t = time.perf_counter()
    fmt = Path(args.scene).suffix.lstrip(".")
    params = {**json.loads(args.params), "tile_points": args.tile_points}
    message = worker.run_pipeline(Path(args.scene), out / "result", params, None,
                                  lambda p, m: None, input_format=fmt, map_tiles=tiles)
    wall = time.perf_counter() - t
    print(message)
    print(f"idle {idle / 1e6:.0f} MB; wall {wall:.0f} s")
    print(f"{'step':28s} {'in MB':>8s} {'peak MB':>8s} {'out MB':>8s}")
    for label, a, p, b in s.rows:
        print(f"{label:28s} {a / 1e6:8.0f} {p / 1e6:8.0f} {b / 1e6:8.0f}")
    hwm = _rss("VmHWM")
    print(f"peak (VmHWM) {hwm / 1e6:.0f} MB = {hwm / 2**30:.2f} GiB; over idle {(hwm - idle) / 1e6:.0f} MB")
    if args.workers > 1:
        import resource

        child = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss * 1024  # KiB on Linux
        print(f"tile processes' peak (ru_maxrss) {child / 1e6:.0f} MB")
    return 0


if __name__ == "__main__":
    sys.exit(main())

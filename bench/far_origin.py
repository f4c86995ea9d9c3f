"""The compiled face kernels' NumPy fallback far from the origin: ``python bench/far_origin.py``.

Detects Fandisk (``--points``, noise-free: ``crease_faces`` and its smooth test run) at the origin and
moved by each ``--offsets`` along every axis, and prints, per run, the share of the rows the compiled
``smooth_rows`` and ``line_rows`` kernels (featdet/kernels/facelines.py) left to the NumPy reference
(their unsure rows), and whether the labels equal the run's at the origin. ``--no-local-frame`` runs
the stages on the input coordinates (``featdet.stages.local_frame`` replaced by the identity: the
detector before the local frame).
"""

from __future__ import annotations

import argparse
import time

import numpy as np


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--points", type=int, default=100_000)
    ap.add_argument("--offsets", default="0,1e6,5e6")
    ap.add_argument("--no-local-frame", action="store_true")
    args = ap.parse_args()

    import featdet
    from featdet import detector
    from featdet.kernels import facelines as kernels
    from featdet.mesh import fandisk

    if args.no_local_frame:
        detector.local_frame = lambda cloud: (cloud, np.zeros(3))
    counts: dict[str, list[int]] = {}

    def counted(name):
        real = getattr(kernels, name)

        def wrapper(*a):
            out = real(*a)
            unsure = a[-1]
            c = counts.setdefault(name, [0, 0])
            c[0] += int(unsure.sum())
            c[1] += int(unsure.size)
            return out
        return wrapper

    kernels.smooth_rows = counted("smooth_rows")
    kernels.line_rows = counted("line_rows")
    pts = fandisk(args.points, seed=2).points
    first = None
    for off in (float(o) for o in args.offsets.split(",")):
        counts.clear()
        t = time.perf_counter()
        d = featdet.detect(pts + off)
        sec = time.perf_counter() - t
        first = d.labels if first is None else first
        shares = {k: f"{u}/{n} = {100 * u / max(n, 1):.1f} %" for k, (u, n) in counts.items()}
        print(f"offset {off:g}: {sec:.1f} s, labels equal the first run's: {bool((d.labels == first).all())} "
              f"({int((d.labels != first).sum())} differ); unsure rows {shares}", flush=True)


if __name__ == "__main__":
    main()

"""The peak of ``declined_cut='faces'``' cut (:func:`featdet.levers.nullcut.null_mixture_cut`, called as
:func:`featdet.stages.auto_cut` calls it: the null's values gathered, then the cut) over what the caller
holds (δ⁰ and the null's mask), by ``tracemalloc``, in bytes a point.

    PYTHONPATH=$PWD python bench/nullcutmem.py [--points 4000000] [--share 0.6]
"""

from __future__ import annotations

import argparse
import tracemalloc

import numpy as np

from featdet.levers.nullcut import null_mixture_cut


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--points", type=int, default=4_000_000)
    parser.add_argument("--share", type=float, default=0.6, help="the null's share of the points")
    args = parser.parse_args()
    rng = np.random.default_rng(0)
    n = args.points
    delta0 = np.r_[rng.gamma(4.0, 0.05, n - n // 50), rng.normal(1.0, 0.1, n // 50)]
    null = np.zeros(n, dtype=bool)
    null[: n - n // 50] = rng.random(n - n // 50) < args.share / (1 - 1 / 50)
    tracemalloc.start()
    base = tracemalloc.get_traced_memory()[0]
    cut, edges = null_mixture_cut(delta0, delta0[null], overwrite_null=True)
    peak = tracemalloc.get_traced_memory()[1] - base
    tracemalloc.stop()
    print(f"points {n}, null {null.mean():.3f}: cut {cut!r}, E {edges:.1f}; peak {peak / 1e6:.1f} MB, "
          f"{peak / n:.1f} B a point")


if __name__ == "__main__":
    main()

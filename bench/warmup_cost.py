"""The cost of :func:`featdet.kernels.warmup.warm_up` itself, each run in a fresh process.

    python -m bench.warmup_cost [--runs 3] [--cold] [--table FILE] [--new-since FILE]

Prints one JSON line a run: wall and CPU seconds (user + sys of the process, every thread) of the
call, the RSS before it (NumPy, featdet and Numba imported) and the peak RSS after it, MB.

--cold        each run with ``NUMBA_CACHE_DIR`` an empty temporary directory: every kernel of the
              table compiles (the first start of a fresh checkout; ~15 min on 2 busy cores).
--table FILE  another ``warmup.py`` (e.g. ``git show main:featdet/kernels/warmup.py > /tmp/w.py``)
              loaded in this one's place: an A/B of two tables on the same cache.
--new-since FILE
              on a cold cache, the examples first, then each entry of this table that FILE's table
              lacks (an entry: its kernel and its example arguments' Numba types), alone: its wall and CPU seconds and the growth of the peak RSS (the compilation
              the first job of a fresh worker paid for it before).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile

CHILD = r"""
import importlib.util, json, resource, sys, time
import numba
import featdet.kernels
import featdet.kernels.warmup as mod

def load(path):
    spec = importlib.util.spec_from_file_location("featdet.kernels._warmup_other", path)
    other = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = other
    spec.loader.exec_module(other)
    return other

def cpu():
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime

def peak():
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024

def rss():
    with open("/proc/self/status") as f:
        return next(int(line.split()[1]) / 1024 for line in f if line.startswith("VmRSS"))

mode, path = sys.argv[1], sys.argv[2]
def key(kernel, a):
    # An entry is its kernel and the Numba types of its example arguments (what a compilation is for).
    return (kernel.__module__ + "." + kernel.__name__, tuple(str(numba.typeof(x)) for x in a))

if mode == "new-since":
    t0, c0 = time.perf_counter(), cpu()
    ex = mod._examples()
    print(json.dumps({"step": "examples", "wall": round(time.perf_counter() - t0, 2), "cpu": round(cpu() - c0, 2),
                      "peak_mb": round(peak(), 1)}))
    known = {key(kernel, args(ex)) for kernel, args in load(path).WARM_UP}
    for kernel, args in mod.WARM_UP:
        a = args(ex)
        k = key(kernel, a)
        if k in known:
            continue
        known.add(k)  # a second entry of the same types compiles nothing more
        p0, t0, c0 = peak(), time.perf_counter(), cpu()
        kernel(*a)
        print(json.dumps({"step": kernel.__name__, "wall": round(time.perf_counter() - t0, 2),
                          "cpu": round(cpu() - c0, 2), "peak_growth_mb": round(peak() - p0, 1)}))
else:
    table = load(path) if path else mod
    r0, t0, c0 = rss(), time.perf_counter(), cpu()
    table.warm_up()
    print(json.dumps({"entries": len(table.WARM_UP), "wall": round(time.perf_counter() - t0, 2),
                      "cpu": round(cpu() - c0, 2), "rss_before_mb": round(r0, 1), "peak_mb": round(peak(), 1)}))
"""


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--cold", action="store_true")
    ap.add_argument("--table", default="")
    ap.add_argument("--new-since", default="")
    a = ap.parse_args(argv)
    mode, path = ("new-since", a.new_since) if a.new_since else ("table", a.table)
    for _ in range(a.runs):
        with tempfile.TemporaryDirectory() as cache:
            env = dict(os.environ)
            if a.cold or a.new_since:
                env["NUMBA_CACHE_DIR"] = cache
            out = subprocess.run([sys.executable, "-c", CHILD, mode, path], env=env, check=True,
                                 capture_output=True, text=True).stdout
        for line in out.splitlines():
            print(json.dumps({**json.loads(line), "cold": bool(a.cold or a.new_since)}), flush=True)


if __name__ == "__main__":
    main()

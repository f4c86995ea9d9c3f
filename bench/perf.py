"""Speed and memory benchmark: ``python bench/perf.py``.

Fandisk (``featdet.mesh.fandisk``, sampled uniformly by area, x y z only) at 50K,
200K, 1M, 4M and 10M points, written once to ``bench/out/fandisk_<n>.ply``. Each
measurement is a separate ``featdet detect IN.ply -o OUT.ply --json`` process:

- wall time of the whole process (interpreter start, imports, loading the compiled
  kernels, reading, detecting, writing), measured by this script;
- peak resident memory of that process (``ru_maxrss`` from ``os.wait4``);
- the time of each stage as the CLI reports it (read, spacing, neighbours, normals,
  orientation, weights, round_<z>, boundary, write); ``startup`` is the wall time
  not covered by a stage (interpreter, imports, kernel loading, exit).

Every configuration runs ``--repeat`` times (default 3; 10M once, see
``--big-repeat``) and the table shows medians. Before each run the script waits
(up to ``--wait-idle`` seconds) for the machine to be idle (CPU busy < ``--max-busy``
over one second, from /proc/stat), since the cores are shared; the busy share seen
before each run is recorded. One untimed run first compiles or loads the kernels, after
featdet and service are byte-compiled (``compileall``, as ``pip install`` does).

Configurations: ``default`` (featdet's defaults), ``paper`` (``--preset paper``:
r = 6 r̄, three rounds, bilateral weights) and ``noisy`` (the defaults on Fandisk with
Gaussian noise of 0.3 % of the diagonal, where the noise levers work: the 33-NN noise
estimate, the grown radius, the wide second scale), for every size; ``--presets`` picks.

``--service`` also measures the web service (``featdet serve`` on a free port):
upload-to-results time of a 200K cloud (vs the CLI's wall time), and the throughput
of 20K-point jobs submitted by 4 concurrent clients.

Writes ``bench/out/perf.json`` and replaces the ``## Speed and memory`` section of
``docs/benchmarks.md`` (other sections untouched; ``--no-docs`` to skip).
``--quick``: 50K and 200K only, one preset (default), two repeats.
"""

from __future__ import annotations

import argparse
import compileall
import datetime as _dt
import json
import os
import platform
import shutil
import socket
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

from report import commit_label, point_count, replace_section  # bench/report.py

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "bench" / "out"
DOCS = ROOT / "docs" / "benchmarks.md"
SECTION = "## Speed and memory"
SIZES = [50_000, 200_000, 1_000_000, 4_000_000, 10_000_000]
QUICK_SIZES = [50_000, 200_000]
PRESET_ARGS = {"default": [], "paper": ["--preset", "paper"], "noisy": []}
#: Noise of the cloud each configuration runs on (a share of Fandisk's diagonal).
CLOUD_NOISE = {"noisy": 0.003}
STAGES = ["startup", "read", "order", "spacing", "normals", "orientation", "neighbours", "weights",  # detect's order
          "wide_scale", "round_1", "round_2", "round_3", "creases", "ridge", "boundary", "write"]
#: (wall s, peak RSS MB) per size, defaults; 1M and 10M: issue #15's targets.
TARGETS = {200_000: (1.5, None), 1_000_000: (2.0, 1536.0), 10_000_000: (20.0, 3072.0)}
NOTES = [
    "### How",
    "",
    "- Backend: compiled Numba kernels (`featdet/kernels/`, cached on disk, loaded by "
    "`featdet.kernels.warmup.warm_up()` in each service worker) with the NumPy code kept as the reference "
    "(`FEATDET_BACKEND=numpy`); `tests/test_kernels.py` runs each check on both and against brute force.",
    "- The detector works on the points in grid order (`neighbors.spatial_order`) and returns results "
    "in input order: neighbours are near in memory for every kernel.",
    "- Neighbourhoods: uniform grids instead of k-d trees; each cell's candidate block is gathered once "
    "and scanned branch-free (SIMD) by all its points; radius balls in CSR (int32 ids, rows unsorted "
    "inside the detector), filled in two passes; the r_b balls of the boundary are never stored "
    "(tensor, eigenvalues and score fused per point).",
    "- 3x3 eigenproblems in closed form; MST orientation by parallel Borůvka on the kNN rows (each round "
    "resets, merges and relabels only the components' roots, and swaps the edges found inside a component "
    "out of the rows, in place on the detector's own kNN rows); short neighbourhoods split by vectorised "
    "brute force over the halves, long ones by the azimuth sweep.",
    "- Statistics pass (the `spacing` stage): one 17-NN query serves the density spacing, the noise, the "
    "thin-wall gate and the normals (with `crease_faces`, unless a 4096-row sample reads the cloud as clearly "
    "noisy, one 32-NN query whose first 17 columns are those rows, when no row ties in its first 18, and whose "
    "rows the faces read on a noise-free cloud: their codes come after the orientation and the rows go before "
    "the balls); one PCA pass gives both the 8- and the 16-NN plane residuals (the wall "
    "gate and the two-scale noise read the same 16-NN values), and the k-th neighbour distances are "
    "compiled (the same sums as NumPy's norm, bit for bit). The last round ranks only the `take` most "
    "salient points (a partition, not a sort of all of them).",
    "- Pages: NumPy's huge-page `madvise` is off while featdet works (`featdet._pages`; on the benchmark VM "
    "a huge page's first touch costs ~10x a 4 KiB page's); a binary PLY of x y z doubles is read straight into the "
    "points; the orientation and the thin-wall compaction work in place.",
    "- Memory: O(N) per stage besides the Ω⁰ CSR (4 bytes per neighbour) and the kNN array "
    "(4 bytes × k per point: int32 ids, like the CSR's); the normals and their orientation run before "
    "the balls are built (neither reads the other), so the kNN rows are freed before the CSR exists; "
    "nothing materialises the r_b balls or scale_noise's wide balls (summed in one grid scan).",
    "- Process overhead: the interpreter, NumPy, pydantic and Numba imports and the loading of the "
    "cached kernels are a fixed cost per `featdet detect` process (measured above); `gc.freeze()` "
    "before exit saves the final collection over Numba's objects (~0.15 s). The service pays it once "
    "per worker (`featdet.kernels.warmup.warm_up()` in the worker initializer). SciPy is imported on "
    "first use by featdet (`featdet --help`: 0.58 -> 0.30 CPU-s); the cached kernels load without "
    "refreshing Numba's whole target context (`featdet.kernels._jit.KernelCache`), so a detection imports "
    "neither Numba's ~70 typing and lowering modules nor `scipy.linalg` (Numba's BLAS check). A `featdet detect` "
    "process runs with one OpenBLAS thread and Numba's `workqueue` layer (`featdet/_process.py`: "
    "no spinning BLAS or OpenMP threads taking the cores from Numba's), and this script byte-compiles "
    "featdet first, as an install does.",
]


def shortfalls(result: dict) -> list[str]:
    """Sentences on the targets not met, with the numbers that explain them."""
    out = []
    rows = result["cli"].get("default", {})
    r = rows.get(200_000) or rows.get("200000")
    fixed = result.get("fixed")
    if r and r["wall"] > 1.5 and fixed:
        compute = r["wall"] - fixed["wall"]
        svc = result.get("service", {}).get("latency_200k", {}).get("total")
        # The stages that cost most beyond the fixed cost (the first stage also loads the kernels).
        stages = dict(r["stages"])  # the kernels load in the first two stages (order, spacing)
        stages["spacing"] = stages.get("spacing", 0.0) + stages.pop("order", 0.0)
        own = {k: v - (fixed["spacing"] if k == "spacing" else 0.0) for k, v in stages.items()
               if k != "startup"}
        refs = result.get("reference", {}).get("default", {})
        ref = refs.get(200_000) or refs.get("200000")
        top = ", ".join(f"{k} {v:.2f} s" for k, v in sorted(own.items(), key=lambda kv: -kv[1])[:3])
        out.append(
            f"- **200K ≤ 1.5 s is not met** ({r['wall']:.2f} s, best run {min(r['wall_all']):.2f} s). "
            f"A `featdet detect` process costs {fixed['wall']:.2f} s before any real work (the 2K-point "
            f"run: ~{fixed['spacing']:.2f} s importing Numba and loading its cached kernels, "
            f"{fixed['startup']:.2f} s interpreter start, imports and exit); the detection of 200K "
            f"points adds {compute:.2f} s, most of it {top} (the first stage less the kernel loading). "
            + (f"The NumPy reference path takes {ref['wall']:.2f} s." if ref else "")
            + (f" Through the service, where workers are warm, the same cloud takes {svc:.2f} s." if svc else "")
        )
    return out


def _env(backend: str | None = None) -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    if backend:
        env["FEATDET_BACKEND"] = backend
    return env


# ----------------------------------------------------------------------------- clouds


def cloud_path(n: int, noise: float = 0.0) -> Path:
    """bench/out/fandisk_<n>[_noise<noise>].ply, generated (in a subprocess) when absent."""
    path = OUT / (f"fandisk_{n}.ply" if not noise else f"fandisk_{n}_noise{noise:g}.ply")
    if not path.exists():
        OUT.mkdir(parents=True, exist_ok=True)
        code = (
            "import sys; from featdet.mesh import fandisk; from featdet.cloud import PointCloud; "
            "from featdet.io import write_cloud_ply; "
            f"c = fandisk({n}, seed=0, noise={noise!r}); write_cloud_ply(sys.argv[1], PointCloud.from_arrays(c.points))"
        )
        print(f"generating {path.name} ...", flush=True)
        subprocess.run([sys.executable, "-c", code, str(path)], check=True, env=_env())
    return path


# ----------------------------------------------------------------------------- idle check


def _cpu_times() -> tuple[int, int]:
    with open("/proc/stat") as fh:
        fields = [int(v) for v in fh.readline().split()[1:]]
    idle = fields[3] + (fields[4] if len(fields) > 4 else 0)
    return sum(fields), idle


def busy_share(interval: float = 1.0) -> float:
    """Share of all CPUs busy over ``interval`` seconds (0..1)."""
    try:
        t0, i0 = _cpu_times()
        time.sleep(interval)
        t1, i1 = _cpu_times()
    except OSError:
        return 0.0
    return 1.0 - (i1 - i0) / max(t1 - t0, 1)


def wait_idle(max_busy: float, timeout: float) -> float:
    """Wait until the machine is idle (or ``timeout``); return the last busy share."""
    deadline = time.monotonic() + timeout
    busy = busy_share()
    while busy > max_busy and time.monotonic() < deadline:
        busy = busy_share()
    return busy


# ----------------------------------------------------------------------------- one run


def run_detect(path: Path, preset: str, extra: list[str] | None = None, backend: str | None = None) -> dict:
    """One ``featdet detect`` process: wall, peak RSS, CPU and the CLI's stage timings."""
    out = OUT / f"result_{path.stem}_{preset}.ply"
    cmd = [sys.executable, "-m", "featdet.cli", "detect", str(path), "-o", str(out), "--json",
           "--no-progress", *PRESET_ARGS[preset], *(extra or [])]
    with tempfile.TemporaryFile() as err:
        t0 = time.perf_counter()
        proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=err, env=_env(backend))
        data = proc.stdout.read()
        _, status, usage = os.wait4(proc.pid, 0)
        wall = time.perf_counter() - t0
        proc.returncode = os.waitstatus_to_exitcode(status)
        proc.stdout.close()
        if proc.returncode != 0:
            err.seek(0)
            raise RuntimeError(f"{' '.join(cmd)} failed ({proc.returncode}): {err.read().decode()[-2000:]}")
    report = json.loads(data)
    timings = dict(report["timings"])
    total = timings.pop("total", sum(timings.values()))
    timings["startup"] = wall - total
    return {
        "wall": wall,
        "maxrss_mb": usage.ru_maxrss / 1024.0,
        "cpu": usage.ru_utime + usage.ru_stime,
        "timings": timings,
        "counts": report["counts"],
    }


def summarise(runs: list[dict]) -> dict:
    stages = sorted({k for r in runs for k in r["timings"]})
    return {
        "runs": len(runs),
        "wall": statistics.median(r["wall"] for r in runs),
        "wall_all": [round(r["wall"], 3) for r in runs],
        "maxrss_mb": statistics.median(r["maxrss_mb"] for r in runs),
        "maxrss_max_mb": max(r["maxrss_mb"] for r in runs),
        "cpu": statistics.median(r["cpu"] for r in runs),
        "busy_before": [round(r["busy_before"], 2) for r in runs],
        "stages": {s: statistics.median(r["timings"].get(s, 0.0) for r in runs) for s in stages},
        "counts": runs[-1]["counts"],
    }


# ----------------------------------------------------------------------------- service


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Service:
    """``featdet serve`` in a subprocess on a free port, with its own data dir."""

    def __init__(self, workers: int | None = None):
        self.port = _free_port()
        self.dir = Path(tempfile.mkdtemp(prefix="featdet-bench-"))
        cmd = [sys.executable, "-m", "featdet.cli", "serve", "--port", str(self.port),
               "--data-dir", str(self.dir), "--log-level", "warning"]
        if workers:
            cmd += ["--workers", str(workers)]
        self.log = open(self.dir / "server.log", "wb")
        self.proc = subprocess.Popen(cmd, stdout=self.log, stderr=subprocess.STDOUT, env=_env())
        self.base = f"http://127.0.0.1:{self.port}"

    def __enter__(self):
        import httpx

        deadline = time.monotonic() + 900  # a cold kernel cache compiles first (minutes)
        while time.monotonic() < deadline:
            try:
                r = httpx.get(self.base + "/ready", timeout=2)
                if r.status_code == 200:
                    return self
            except httpx.HTTPError:
                pass
            if self.proc.poll() is not None:
                break
            time.sleep(0.2)
        self.log.flush()
        text = (self.dir / "server.log").read_text(errors="replace")[-3000:]
        self.__exit__()
        raise RuntimeError(f"the service did not become ready:\n{text}")

    def __exit__(self, *exc):
        self.proc.terminate()
        try:
            self.proc.wait(30)
        except subprocess.TimeoutExpired:
            self.proc.kill()
        self.log.close()
        shutil.rmtree(self.dir, ignore_errors=True)


def service_job(client, path: Path, poll: float = 0.01) -> dict:
    """Upload ``path``, poll until done, fetch the results; times in seconds."""
    t0 = time.perf_counter()
    with open(path, "rb") as fh:
        r = client.post("/jobs", files={"file": (path.name, fh)})
    r.raise_for_status()
    t_up = time.perf_counter() - t0
    url = r.headers.get("location") or f"/jobs/{r.json()['jobID']}"
    info = r.json()
    while info["status"] in ("accepted", "running"):
        time.sleep(poll)
        info = client.get(url).json()
    if info["status"] != "successful":
        raise RuntimeError(f"job {url} {info['status']}: {info.get('message')}")
    res = client.get(url + "/results")
    res.raise_for_status()
    return {"total": time.perf_counter() - t0, "upload": t_up}


def bench_service(cli_200k_wall: float | None, repeat: int, max_busy: float, wait: float) -> dict:
    import httpx

    out: dict = {}
    big, small = cloud_path(200_000), cloud_path(20_000)
    with Service() as svc, httpx.Client(base_url=svc.base, timeout=600) as client:
        service_job(client, small)  # the first job of a fresh server is not timed
        lat = []
        for _ in range(repeat):
            wait_idle(max_busy, wait)
            lat.append(service_job(client, big))
        out["latency_200k"] = {
            "total": statistics.median(x["total"] for x in lat),
            "upload": statistics.median(x["upload"] for x in lat),
            "all": [round(x["total"], 3) for x in lat],
            "cli_wall": cli_200k_wall,
        }
        # Throughput: 4 clients, each submitting jobs back to back.
        n_clients, per_client = 4, 6
        wait_idle(max_busy, wait)
        times: list[float] = []
        lock = threading.Lock()

        def client_loop():
            with httpx.Client(base_url=svc.base, timeout=600) as c:
                for _ in range(per_client):
                    t = service_job(c, small)["total"]
                    with lock:
                        times.append(t)

        t0 = time.perf_counter()
        threads = [threading.Thread(target=client_loop) for _ in range(n_clients)]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        span = time.perf_counter() - t0
        ready = httpx.get(svc.base + "/ready").json()
        out["throughput_20k"] = {
            "clients": n_clients,
            "jobs": len(times),
            "seconds": span,
            "jobs_per_s": len(times) / span,
            "latency_median": statistics.median(times),
            "latency_max": max(times),
            "workers": ready.get("workers") if isinstance(ready, dict) else None,
        }
    return out


# ----------------------------------------------------------------------------- report


def machine() -> dict:
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as fh:
            cpu = next((l.split(":", 1)[1].strip() for l in fh if l.startswith("model name")), cpu)
    except OSError:
        pass
    try:
        mem_gb = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES") / 2**30
    except (ValueError, OSError):
        mem_gb = float("nan")
    import numpy

    info = {
        "date": _dt.date.today().isoformat(),
        "commit": commit_label(ROOT),
        "cpu": cpu,
        "cores": os.cpu_count(),
        "memory_gb": round(mem_gb, 1),
        "python": platform.python_version(),
        "numpy": numpy.__version__,
    }
    try:
        import numba

        info["numba"] = numba.__version__
    except ImportError:
        info["numba"] = None
    info["backend"] = os.environ.get("FEATDET_BACKEND", "numba" if info["numba"] else "numpy")
    return info


def _fmt_n(n: int) -> str:
    return f"{n // 1_000_000}M" if n % 1_000_000 == 0 else f"{n // 1000}K"


TITLES = {
    "default": "featdet's defaults",
    "paper": "`--preset paper` (r = 6 r̄, 3 rounds, bilateral weights)",
    "noisy": "featdet's defaults on Fandisk with noise 0.3 % of the diagonal (the noise levers at work)",
}


def markdown(result: dict) -> str:
    m = result["machine"]
    lines = [SECTION, ""]
    lines.append(
        f"Generated by `python bench/perf.py{' ' + result['argv'] if result['argv'] else ''}` on {m['date']} "
        f"at commit `{m['commit']}` ({m['cpu']}, {m['cores']} cores, {m['memory_gb']} GiB; Python "
        f"{m['python']}, NumPy {m['numpy']}, Numba {m['numba']}, backend `{m['backend']}`). "
        "Machine-readable: `bench/out/perf.json`."
    )
    lines.append("")
    lines.append(
        "Each cell is the median of separate `featdet detect IN.ply -o OUT.ply --json` processes "
        "(runs per configuration in brackets) on Fandisk sampled uniformly (x y z, binary PLY). "
        "*wall* is the whole process; *startup* is what no stage covers (interpreter, imports, "
        "loading the compiled kernels, exit); *peak RSS* is the process's `ru_maxrss`. The 2 cores "
        "are shared with other work: each run waited for an idle machine first (busy share seen "
        "before the runs in the last column)."
    )
    fixed = result.get("fixed")
    if fixed:
        lines.append("")
        lines.append(
            f"Fixed cost of a `featdet detect` process (a {fixed['points'] // 1000}K-point cloud, median of "
            f"{fixed['runs']}): **{fixed['wall']:.2f} s** wall, of which {fixed['startup']:.2f} s outside the "
            f"stages (interpreter start, imports, exit) and ~{fixed['spacing']:.2f} s in the first stage "
            "(importing Numba and loading its cached kernels; ~0 with the NumPy backend)."
        )
    tables = [(f"`featdet detect`, {TITLES.get(p, p)}", rows) for p, rows in result["cli"].items()]
    tables += [(f"NumPy reference path (`FEATDET_BACKEND=numpy`, i.e. without the compiled kernels), {p}", rows)
               for p, rows in result.get("reference", {}).items()]
    for title, rows in tables:
        lines.append("")
        lines.append(f"### {title}")
        lines.append("")
        present = [s for s in STAGES if any(s in r["stages"] and r["stages"][s] > 0 for r in rows.values())]
        head = ["points", "wall s", "peak RSS MB", "µs/point"] + present + ["CPU s", "busy before"]
        lines.append("| " + " | ".join(head) + " |")
        lines.append("|" + "---|" * len(head))
        for n, r in sorted(rows.items(), key=lambda kv: int(kv[0])):
            n = int(n)
            cells = [f"{_fmt_n(n)} ({r['runs']})", f"{r['wall']:.2f}", f"{r['maxrss_mb']:.0f}",
                     f"{1e6 * r['wall'] / n:.2f}"]
            cells += [f"{r['stages'].get(s, 0.0):.3f}" for s in present]
            cells += [f"{r['cpu']:.2f}", ", ".join(f"{b:.0%}" for b in r["busy_before"])]
            lines.append("| " + " | ".join(cells) + " |")
    targets = result.get("targets")
    if targets:
        lines.append("")
        lines.append("### Targets (defaults, this machine)")
        lines.append("")
        lines.append("| target | measured | met |")
        lines.append("|---|---|---|")
        for t in targets:
            lines.append(f"| {t['target']} | {t['measured']} | {'yes' if t['met'] else '**no**'} |")
    svc = result.get("service")
    if svc:
        lines.append("")
        lines.append("### Through the service (`featdet serve`, warm workers)")
        lines.append("")
        lat = svc["latency_200k"]
        cli = lat.get("cli_wall")
        ratio = f" = {lat['total'] / cli:.2f} × the CLI's {cli:.2f} s" if cli else ""
        lines.append(
            f"- 200K cloud, upload to results (median of {len(lat['all'])}: {lat['all']}): "
            f"**{lat['total']:.2f} s**{ratio} (upload {lat['upload']:.2f} s)."
        )
        th = svc["throughput_20k"]
        lines.append(
            f"- 20K-point jobs from {th['clients']} concurrent clients: {th['jobs']} jobs in "
            f"{th['seconds']:.1f} s = **{th['jobs_per_s']:.2f} jobs/s**; latency median "
            f"{th['latency_median']:.2f} s, max {th['latency_max']:.2f} s."
        )
        if svc.get("note"):
            lines.append(f"- {svc['note']}")
    short = shortfalls(result)
    if short:
        lines.append("")
        lines.append("### What is short")
        lines.append("")
        lines.extend(short)
    notes = result.get("notes")
    if notes:
        lines.append("")
        lines.extend(notes)
    return "\n".join(lines) + "\n"


def check_targets(cli: dict) -> list[dict]:
    rows = cli.get("default", {})
    out = []
    for n, (t_max, m_max) in TARGETS.items():
        r = rows.get(n) or rows.get(str(n))
        if r is None:
            continue
        if t_max is not None:
            out.append({"target": f"{_fmt_n(n)}: wall ≤ {t_max:g} s", "measured": f"{r['wall']:.2f} s",
                        "met": r["wall"] <= t_max})
        if m_max is not None:
            out.append({"target": f"{_fmt_n(n)}: peak RSS ≤ {m_max / 1024:g} GB",
                        "measured": f"{r['maxrss_mb'] / 1024:.2f} GB", "met": r["maxrss_mb"] <= m_max})
    return out


def idle_run(args, path: Path, preset: str, **kwargs) -> dict:
    """One ``featdet detect`` process once the machine is idle, with the busy share seen before it."""
    busy = wait_idle(args.max_busy, args.wait_idle)
    return run_detect(path, preset, **kwargs) | {"busy_before": busy}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="50K and 200K only, default preset, 2 repeats")
    ap.add_argument("--sizes", help="comma-separated point counts (default 50K,200K,1M,4M,10M)")
    ap.add_argument("--presets", help="comma-separated: default, paper, noisy (default all three; --quick: default)")
    ap.add_argument("--repeat", type=int, help="runs per configuration, median shown (default 3; --quick: 2)")
    ap.add_argument("--big-repeat", type=int, default=1, help="runs at 10M points and more")
    ap.add_argument("--max-busy", type=float, default=0.15, help="idle = CPU busy share below this")
    ap.add_argument("--wait-idle", type=float, default=120.0, help="seconds to wait for idle per run")
    ap.add_argument("--service", action="store_true", help="also benchmark the web service")
    ap.add_argument("--reference-sizes", default="",
                    help="also run these sizes once with FEATDET_BACKEND=numpy (the reference path)")
    ap.add_argument("--no-docs", action="store_true", help="do not touch docs/benchmarks.md")
    ap.add_argument("--from-json", type=Path, help="only re-render docs from a saved perf.json")
    args = ap.parse_args(argv)
    argv_text = " ".join(argv if argv is not None else sys.argv[1:])
    if args.from_json:
        result = json.loads(args.from_json.read_text())
        result["notes"] = NOTES
        for table in ("cli", "reference"):  # JSON keys are strings
            for preset, rows in result.get(table, {}).items():
                result[table][preset] = {int(n): r for n, r in rows.items()}
        replace_section(DOCS, SECTION, markdown(result))
        print(f"re-rendered {DOCS}")
        return 0

    sizes = QUICK_SIZES if args.quick else SIZES
    if args.sizes:
        sizes = [point_count(s) for s in args.sizes.split(",")]
    presets = args.presets.split(",") if args.presets else (["default"] if args.quick else ["default", "paper", "noisy"])
    repeat = args.repeat or (2 if args.quick else 3)

    result = {"machine": machine(), "argv": argv_text, "cli": {}, "notes": NOTES}
    paths = {(p, n): cloud_path(n, CLOUD_NOISE.get(p, 0.0)) for p in presets for n in sizes}
    for package in ("featdet", "service"):  # the .pyc an install has (PYTHONDONTWRITEBYTECODE is set here)
        compileall.compile_dir(str(ROOT / package), quiet=1)
    print("warm-up run (compiles the kernels the first time) ...", flush=True)
    run_detect(paths[presets[0], min(sizes)], presets[0])
    tiny = cloud_path(2_000)
    fixed = []
    for _ in range(repeat):
        fixed.append(idle_run(args, tiny, "default"))
    fs = summarise(fixed)
    result["fixed"] = {"points": 2000, "runs": fs["runs"], "wall": fs["wall"],
                       "startup": fs["stages"].get("startup", 0.0), "spacing": fs["stages"].get("order", 0.0) + fs["stages"].get("spacing", 0.0)}  # the first stages
    print(f"fixed cost: {fs['wall']:.2f} s", flush=True)
    for preset in presets:
        rows = result["cli"].setdefault(preset, {})
        for n in sizes:
            runs = []
            reps = args.big_repeat if n >= 10_000_000 else repeat
            for i in range(reps):
                runs.append(r := idle_run(args, paths[preset, n], preset))
                print(f"{preset:7s} {_fmt_n(n):>4s} run {i + 1}/{reps}: wall {r['wall']:.2f} s, "
                      f"peak {r['maxrss_mb']:.0f} MB (busy before {r['busy_before']:.0%})", flush=True)
            rows[n] = summarise(runs)
    ref_sizes = [point_count(x) for x in args.reference_sizes.split(",") if x]
    for preset in presets if ref_sizes else []:
        rows = result.setdefault("reference", {}).setdefault(preset, {})
        for n in ref_sizes:
            r = idle_run(args, cloud_path(n, CLOUD_NOISE.get(preset, 0.0)), preset, backend="numpy")
            print(f"numpy {preset:7s} {_fmt_n(n):>4s}: wall {r['wall']:.2f} s, peak {r['maxrss_mb']:.0f} MB", flush=True)
            rows[n] = summarise([r])
    result["targets"] = check_targets(result["cli"])
    if args.service:
        cli_200k = result["cli"].get("default", {}).get(200_000, {}).get("wall")
        result["service"] = bench_service(cli_200k, repeat, args.max_busy, args.wait_idle)
        print("service:", json.dumps(result["service"]), flush=True)

    OUT.mkdir(parents=True, exist_ok=True)
    (OUT / "perf.json").write_text(json.dumps(result, indent=2, default=str))
    text = markdown(result)
    print(text)
    if not args.no_docs:
        replace_section(DOCS, SECTION, text)
        print(f"wrote {OUT / 'perf.json'} and {DOCS}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

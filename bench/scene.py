"""A LAZ scene through the service on a local Dask cluster: ``python bench/scene.py``.

1. A synthetic LAZ scene of ``--points`` (default 20M) points, ``bench/out/scene_<n>.laz``
   (cached): Fandisk scaled to a 100 m object in UTM coordinates on a 0.1 mm grid,
   point format 7 (intensity, returns, classification, GPS time, RGB), written in chunks
   of 1M uniformly sampled points (independent seeds: a uniform sample of the whole).
2. ``dask scheduler`` and two ``dask worker --nworkers 1 --nthreads 1`` (each with a nanny)
   on loopback, ``featdet serve --executor dask`` on them (under ``nice``).
3. The scene is uploaded (``POST /jobs``, params ``{"tile_points": --tile-points}``) and
   the job awaited; its labelled LAZ result is checked (every point, in order).

Measured: each worker process's peak RSS (``VmHWM`` from /proc, read before shutdown,
and the RSS sampled every 0.2 s), the service's, the job's wall time and stage timings,
the CPU time of the workers, and the machine's busy share and load. Writes
``bench/out/scene.json`` and the ``## A LAZ scene on a Dask cluster`` section of
``docs/benchmarks.md`` (``--no-docs`` to skip).
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from perf import DOCS, OUT, ROOT, _env, _fmt_n, machine  # noqa: E402
from report import replace_section  # noqa: E402
from tiles import _children, _cpu  # noqa: E402

SECTION = "## A LAZ scene on a Dask cluster"
DASK = Path(sys.executable).with_name("dask")
CHUNK = 1_000_000
#: Target of issue 15: peak memory per worker (20M points, tiles of 2M).
TARGET_MB = 2500.0


def scene_path(n: int, noise: float = 0.0) -> Path:
    """bench/out/scene_<n>[_noise<noise>].laz, written in chunks when absent (``noise``: as
    :func:`featdet.mesh.sample_mesh`'s, a fraction of the mesh's diagonal)."""
    path = OUT / (f"scene_{n}.laz" if not noise else f"scene_{n}_noise{noise:g}.laz")
    if path.exists():
        return path
    import laspy
    import numpy as np

    from featdet.mesh import fandisk

    OUT.mkdir(parents=True, exist_ok=True)
    print(f"writing {path.name} ...", flush=True)
    shift = np.array([500_000.0, 4_000_000.0, 100.0])
    header = laspy.LasHeader(point_format=7, version="1.4")
    header.offsets = np.floor(shift - 100.0)
    header.scales = np.array([1e-4, 1e-4, 1e-4])
    tmp = path.with_suffix(".tmp")
    with laspy.open(str(tmp), mode="w", header=header, do_compress=True) as writer:
        for i, start in enumerate(range(0, n, CHUNK)):
            m = min(CHUNK, n - start)
            pts = fandisk(m, seed=1000 + i, noise=noise).points * 100 + shift
            rec = laspy.ScaleAwarePointRecord.zeros(m, header=header)
            rec.x, rec.y, rec.z = pts[:, 0], pts[:, 1], pts[:, 2]
            rng = np.random.default_rng(i)
            rec.intensity = rng.integers(0, 65535, m, dtype=np.uint16)
            rec.classification = rng.integers(0, 20, m).astype(np.uint8)
            rec.return_number = np.ones(m, dtype=np.uint8)
            rec.number_of_returns = np.ones(m, dtype=np.uint8)
            rec.gps_time = (start + np.arange(m)) * 1e-5
            rec.red = rng.integers(0, 65535, m, dtype=np.uint16)
            rec.green = rec.red
            rec.blue = rec.red
            writer.write_points(rec)
    tmp.rename(path)
    return path


def _port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _status(pid: int, key: str) -> int:
    try:
        with open(f"/proc/{pid}/status") as fh:
            for line in fh:
                if line.startswith(key + ":"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    return 0


def _cpu_s(pid: int) -> float:
    try:
        with open(f"/proc/{pid}/stat") as fh:
            fields = fh.read().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    except OSError:
        return 0.0


def _worker_pid(nanny: int) -> int | None:
    """The worker process a ``dask worker`` (nanny) started: its Python child that is
    not the multiprocessing resource tracker."""
    for pid in _children(nanny):
        try:
            cmd = Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
        except OSError:
            continue
        if "resource_tracker" not in cmd:
            return pid
    return None


def run(n: int, tile_points: int, memory_limit: str, memory_resource: float = 2.5e9,
        noise: float = 0.0) -> dict:
    import httpx

    path = scene_path(n, noise)
    tmp = Path(tempfile.mkdtemp(prefix="featdet-scene-"))
    env = {**_env(), "DASK_DISTRIBUTED__SCHEDULER__ALLOWED_FAILURES": "1", "PYTHONPATH": str(ROOT)}
    procs: dict[str, subprocess.Popen] = {}
    sched = f"tcp://127.0.0.1:{_port()}"

    def spawn(name: str, cmd: list[str], extra: dict | None = None) -> None:
        log = open(tmp / f"{name}.log", "wb")
        procs[name] = subprocess.Popen(["nice", "-n", "10", *cmd], cwd=ROOT, env={**env, **(extra or {})},
                                       stdout=log, stderr=subprocess.STDOUT)

    result: dict = {"points": n, "tile_points": tile_points, "noise": noise, "laz_mb": path.stat().st_size / 1e6,
                    "memory_limit": memory_limit, "memory_resource": memory_resource}
    try:
        spawn("scheduler", [str(DASK), "scheduler", "--host", "127.0.0.1", "--port", sched.rsplit(":", 1)[1],
                            "--no-dashboard"])
        for name in ("w1", "w2"):
            spawn(name, [str(DASK), "worker", sched, "--name", name, "--nworkers", "1", "--nthreads", "1",
                         "--host", "127.0.0.1", "--no-dashboard", "--memory-limit", memory_limit,
                         "--resources", f"MEMORY={memory_resource:.0f}"])
        port = _port()
        spawn("service", [sys.executable, "-m", "featdet.cli", "serve", "--executor", "dask", "--dask-scheduler",
                          sched, "--port", str(port), "--data-dir", str(tmp / "data"), "--max-upload-mb", "4000",
                          "--max-points", str(max(n, 20_000_000)), "--log-format", "text", "--log-level", "warning",
                          "--job-timeout", "7200"])
        url = f"http://127.0.0.1:{port}"
        with httpx.Client(base_url=url, timeout=600) as c:
            deadline = time.monotonic() + 300
            while True:
                try:
                    if c.get("/ready").status_code == 200 and len(c.get("/ready").json().get("worker_names", [])) == 2:
                        break
                except httpx.HTTPError:
                    pass
                if time.monotonic() > deadline:
                    raise RuntimeError("the service or the cluster did not get ready:\n" + "\n".join(
                        (tmp / f"{k}.log").read_text(errors="replace")[-2000:] for k in procs))
                time.sleep(0.5)
            workers = {name: _worker_pid(procs[name].pid) for name in ("w1", "w2")}
            peaks = {name: 0 for name in workers}
            cpu0 = {name: _cpu_s(pid) for name, pid in workers.items()}
            done = threading.Event()

            def sample():
                while not done.is_set():
                    for name, pid in workers.items():
                        peaks[name] = max(peaks[name], _status(pid, "VmRSS"))
                    time.sleep(0.2)

            th = threading.Thread(target=sample, daemon=True)
            th.start()
            load0, c0, t0 = os.getloadavg(), _cpu(), time.perf_counter()
            with open(path, "rb") as fh:
                r = c.post("/jobs", files={"file": (path.name, fh)},
                           data={"params": json.dumps({"tile_points": tile_points})})
            r.raise_for_status()
            job = r.json()["jobID"]
            t_up = time.perf_counter() - t0
            while True:
                info = c.get(f"/jobs/{job}").json()
                if info["status"] in ("successful", "failed", "dismissed"):
                    break
                time.sleep(1.0)
            wall = time.perf_counter() - t0
            c1, load1 = _cpu(), os.getloadavg()
            done.set()
            th.join()
            hwm = {name: _status(pid, "VmHWM") for name, pid in workers.items()}
            result.update(status=info["status"], message=info.get("message"), worker=info.get("worker"),
                          wall=wall, upload=t_up, busy=1.0 - (c1[1] - c0[1]) / max(c1[0] - c0[0], 1),
                          load=[round(load0[0], 2), round(load1[0], 2)],
                          worker_peak_mb={k: v / 1e6 for k, v in hwm.items()},
                          worker_sampled_mb={k: v / 1e6 for k, v in peaks.items()},
                          worker_cpu_s={k: _cpu_s(pid) - cpu0[k] for k, pid in workers.items()},
                          service_peak_mb=_status(procs["service"].pid, "VmHWM") / 1e6)
            if info["status"] == "successful":
                doc = c.get(f"/jobs/{job}/results").json()
                result.update(timings=doc["timings"], counts=doc["counts"], diagnostics=doc["diagnostics"])
                result["laz_checked"] = _check_laz(c, job, path, tmp)
    finally:
        for name in ("service", "w1", "w2", "scheduler"):
            proc = procs.get(name)
            if proc is not None and proc.poll() is None:
                proc.send_signal(signal.SIGTERM)
        for proc in procs.values():
            try:
                proc.wait(timeout=30)
            except subprocess.TimeoutExpired:
                proc.kill()
        result["logs_dir"] = str(tmp)
    return result


def _check_laz(c, job: str, source: Path, tmp: Path) -> bool:
    """The labelled LAZ keeps every point in order with its dimensions, plus the labels."""
    import laspy
    import numpy as np

    out = tmp / "result.laz"
    with c.stream("GET", f"/jobs/{job}/results", params={"format": "laz"}) as r:
        r.raise_for_status()
        with open(out, "wb") as fh:
            for block in r.iter_bytes(1 << 20):
                fh.write(block)
    labels = np.load(__import__("io").BytesIO(c.get(f"/jobs/{job}/results", params={"format": "npy"}).content))
    start = 0
    with laspy.open(str(source)) as a, laspy.open(str(out)) as b:
        for ca, cb in zip(a.chunk_iterator(CHUNK), b.chunk_iterator(CHUNK)):
            for d in ("X", "Y", "Z", "intensity", "gps_time", "red", "classification"):
                if not np.array_equal(np.asarray(ca[d]), np.asarray(cb[d])):
                    return False
            if not np.array_equal(np.asarray(cb["label"]), labels[start:start + len(ca)]):
                return False
            start += len(ca)
    return start == labels.size


def markdown(result: dict) -> str:
    m = result["machine"]
    lines = [SECTION, "",
             f"Generated by `python bench/scene.py {result['args']}` on {m['date']} at `{m['commit']}` "
             f"({m['cpu']}, {m['cores']} cores, {m['memory_gb']} GiB; Python {m['python']}, backend "
             f"`{m['backend']}`). Machine-readable: `bench/out/scene.json`.", "",
             "A synthetic LAZ scene (Fandisk scaled to 100 m, UTM coordinates on a 0.1 mm grid, point format 7) "
             "uploaded to `featdet serve --executor dask` on `dask scheduler` and two `dask worker --nworkers 1 "
             "--nthreads 1 --resources MEMORY=…` on loopback (all under `nice`), featdet's defaults with "
             "`tile_points`. "
             "The job runs on one worker, its tiles (statistics, then detection) wherever their `MEMORY` "
             "reservations fit (here: all on the other worker; see the notes). *peak* is each worker process's "
             "`VmHWM` (peak RSS, from /proc; the nanny excluded); *busy* the share of both cores in use during "
             "the job, by anything; *load* the 1-min load average at the start and the end.", "",
             "| points | LAZ MB | tile_points | status | wall s | peak w1 MB | peak w2 MB | CPU s w1 + w2 | "
             "busy | load | labelled LAZ checked |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in result["rows"]:
        pk, cpu = r.get("worker_peak_mb", {}), r.get("worker_cpu_s", {})
        lines.append(f"| {_fmt_n(r['points'])} | {r['laz_mb']:.0f} | {_fmt_n(r['tile_points'])} | {r['status']} | "
                     f"{r.get('wall', 0):.0f} | {pk.get('w1', 0):.0f} | {pk.get('w2', 0):.0f} | "
                     f"{cpu.get('w1', 0):.0f} + {cpu.get('w2', 0):.0f} | {100 * r.get('busy', 0):.0f}% | "
                     f"{r.get('load', ['?', '?'])[0]} → {r.get('load', ['?', '?'])[1]} | "
                     f"{'yes' if r.get('laz_checked') else 'no'} |")
    lines += ["", *result.get("notes", NOTES), ""]
    return "\n".join(lines)


NOTES = [
    "### Notes",
    "",
    "- Target of issue 15: peak ≤ 2.5 GB per worker (aim ≤ 2.1 GB). 2026-12-24, AMD EPYC VM, load "
    "3.0 → 6.1 (other helpers' work, hence the wall): the job's worker (here w2) peaked at 1.69 GB "
    "(10⁹ bytes) and the tile worker at 0.71 GB, at `86699ef` (branch `scenemem`: the crease test's "
    "k-NN rows from the cloud grid one kd box at a time, no base δ⁰ when it is δ⁰, a lean Otsu); the "
    "labels are main's, byte for byte. Before, on the same VM: 2.47 GB and 0.70 GB at `f6e3af4` (idle, "
    "96 s wall), 2.92 GB and 1.26 GB at `978781b`. The same `978781b`-era code had peaked at 1.99 GB "
    "and 0.74 GB on the Xeon VM of 2026-12-18 (`d3db52f`, load 7.4 → 5.8; `1fa80d9`: 1.98 GB): the "
    "host moves this peak by ~0.5–0.9 GB. Before that round (2026-12-18, `abef85a`): 2.61 GB and "
    "0.92 GB.",
    "- The workers declare `MEMORY=2.5e9` (`--memory-resource`, issue 15's budget, ~3/4 of their "
    "`--memory-limit` 3.3GB as the README advises; before: 100 GB, since the tiled estimate was 11.7 GB). "
    "The job reserves its estimate (`service/memory.py`, `tiled_job_bytes`: 2.42 GB at 20M points then, "
    "crease_faces off; with crease_faces on, the default since, 5.53 GB, which no 2.5 GB worker admits: "
    "*The tiled job's memory model with crease_faces and face_edges*), each "
    "tile task its own (`tile_task_bytes`: ~1.8-1.9 GB for a 2M-point tile with its halo on this clean cloud, where one measured 0.74 GB); "
    "the job's worker has no room left for a tile, so the scheduler runs every tile on the other worker. "
    "On larger workers the job's worker takes tiles too (a seceded task keeps its reservation).",
    "- Where the job's worker memory is (`python bench/memprofile.py bench/out/scene_20000000.laz "
    "--workers 2`: the same pipeline in one process, the tiles on a local pool, its RSS per step; "
    "peak 1.87–1.91 GB there, 2.51 GB at main): the coordinates (480 MB), the tiles' results (δ⁰, "
    "normals, boundary scores: ~37 bytes per point; a base δ⁰ too, +8, only when the wide scale ran) "
    "and the halos' ids and float32 normals for the sign reconciliation; the peak comes as the tiles' "
    "last results arrive (with the tiles in flight). What came down: the crease test's kNN grid of "
    "the whole cloud on the numba backend (~1 GB: its rows now come from the whole grid's cells one "
    "kd box at a time, the same rows bit for bit), the auto cut's Otsu temporaries (+361 → +196 MB: "
    "the classes once, the variance in place, held equal to `separated_otsu_reference`), the base "
    "δ⁰ (160 MB), the PLY writer's whole-column copies (1.1 GB; now cast a block at a time), the "
    "one-round selection's copies of δ⁰ and int64 candidate ids (0.5 GB; `lean_one_round`, held "
    "equal to `one_round_selection`), the crease test's KD-tree of the whole cloud (0.3-0.5 GB on "
    "the NumPy backend; asked tile by tile, `TiledTree`), the tiles' index (ids and core masks: the "
    "halo ids only), the freed tiles' heap pages (`malloc_trim` after each result: ~0.3 GB kept "
    "otherwise). The LAZ reader holds ~80 MB beyond the coordinates (read chunk by chunk straight "
    "into the (N, 3) array).",
    "- Time: the statistics take two passes over the tiles (the spacing, then σ̂, which needs the "
    "spacing for the thin walls; a third for a noisy cloud's wide-noise sample), each repeating the "
    "tile's 17-NN query, so a tiled run makes three k-NN queries per point where an untiled one makes "
    "one (not shared yet: σ̂ needs the whole cloud's spacing first, so a tile's rows would have to stay "
    "on its worker between the passes, or travel back to the job: O(N) rows there); the machine is shared (*busy*, *load*), so the wall is not a speed figure. *CPU s* is each "
    "worker's own user + system time (the job's worker: reading, the selection with the crease test's "
    "per-tile trees, the writing; the other: every tile).",
    "- Left at the peak: the float64 normals (480 MB) and the tiles in flight. (A noisy scene's ridge "
    "test, `thinned_band`, asks its balls tile by tile too, `TiledTree`: no whole-cloud grid, ~1 GB at 20M.)",
]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--points", type=int, default=20_000_000)
    ap.add_argument("--tile-points", type=int, default=2_000_000)
    ap.add_argument("--memory-limit", default="3.3GB",
                    help="each dask worker's --memory-limit (its MEMORY resource ~3/4 of it, as the README advises)")
    ap.add_argument("--memory-resource", type=float, default=TARGET_MB * 1e6,
                    help="each dask worker's MEMORY resource, bytes (default: issue 15's 2.5 GB per worker): "
                         "the job and each tile task reserve their estimates of it")
    ap.add_argument("--noise", type=float, default=0.0,
                    help="isotropic Gaussian noise, per-coordinate standard deviation as a fraction of Fandisk's "
                         "diagonal (0.003: 0.3 %%, as the noisy Fandisk bench clouds); the scene is "
                         "bench/out/scene_<n>_noise<noise>.laz")
    ap.add_argument("--build-only", action="store_true",
                    help="only write the scene (bench/out/scene_<n>[_noise<noise>].laz) and print its path")
    ap.add_argument("--no-docs", action="store_true")
    ap.add_argument("--render", action="store_true", help="only re-render the docs from bench/out/scene.json")
    args = ap.parse_args(argv)
    if args.build_only:
        print(scene_path(args.points, args.noise))
        return 0
    saved = OUT / "scene.json"
    if args.render:
        replace_section(DOCS, SECTION, markdown(json.loads(saved.read_text())))
        return 0
    old = json.loads(saved.read_text()) if saved.exists() else {}
    rows = {(r["points"], r["tile_points"], r.get("noise", 0.0)): r for r in old.get("rows", [])}
    row = run(args.points, args.tile_points, args.memory_limit, args.memory_resource, args.noise)
    row["commit"] = machine()["commit"]
    print(json.dumps(row, indent=1), flush=True)
    rows[(row["points"], row["tile_points"], row["noise"])] = row
    result = {"machine": machine(), "args": " ".join(argv if argv is not None else sys.argv[1:]),
              "rows": [rows[k] for k in sorted(rows)], "notes": NOTES}
    saved.write_text(json.dumps(result, indent=1))
    if not args.no_docs:
        replace_section(DOCS, SECTION, markdown(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())

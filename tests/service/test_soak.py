"""Soak: 250 jobs from 8 concurrent clients, bad inputs mixed in, a worker SIGKILLed and
the server SIGKILLed and restarted during the run.

Afterwards every accepted job is in a final state, every good input ended
``successful`` (a client resubmits a job that a fault interrupted, as a CI client
would), every successful result equals ``featdet.detect`` run in-process on the
same file with the same parameters, results finished before the restart are still
served after it, and no result is lost.  The figures go to bench/out/soak.json
(``python tests/service/soak_report.py`` renders them into docs/reliability.md).
Bounded: about a minute on two cores.
"""

from __future__ import annotations

import io
import json
import os
import queue
import random
import signal
import subprocess
import threading
import time
from collections import Counter
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path

import httpx
import numpy as np
from clouds import cube, npy, ply_ascii, ply_binary, xyz
from svc_helpers import REPO, SAMPLE, Server

import featdet
from featdet.io import read_cloud
from service.problems import TYPES
from service.store import SQLiteJobStore

JOBS = int(os.environ.get("FEATDET_SOAK_JOBS", "250"))
CLIENTS = 8
BAD_EVERY = 5  # one spec in five is a bad input
SUMMARY = REPO / "bench" / "out" / "soak.json"
FAULT_MESSAGES = ("restarted while this job was running", "exited unexpectedly")


@dataclass(frozen=True)
class Spec:
    index: int
    name: str
    filename: str
    content: bytes
    params: dict | str | None
    good: bool
    expected: tuple | None = None  # labels, for good specs (a tuple: hashable)


@dataclass
class Outcome:
    spec: Spec
    attempts: int = 0
    status: str = ""  # "successful", "failed", "refused"
    http: list[int] = field(default_factory=list)
    problem: str | None = None
    message: str = ""
    job_ids: list[str] = field(default_factory=list)
    latency_s: float = 0.0
    matched: bool | None = None
    resubmitted: int = 0
    connection_errors: int = 0
    throttled: int = 0


def _inputs(tmp: Path) -> list[tuple[str, str, bytes, dict | None, np.ndarray]]:
    """Good inputs with their expected labels from featdet.detect in-process."""
    clouds = {
        "cube-400.ply": ply_binary(cube(400, seed=11)),
        "cube-700.xyz": xyz(cube(700, seed=12)),
        "cube-500.npy": npy(cube(500, seed=13)),
        "cube-300-ascii.ply": ply_ascii([f"{x!r} {y!r} {z!r}" for x, y, z in cube(300, seed=14).tolist()]),
        "sample.ply": SAMPLE.read_bytes(),
    }
    param_sets = [None, {"rounds": 2}, {"radius": 3.0, "alpha_mode": "fixed"}, {"preset": "paper"}]
    out = []
    for name, content in clouds.items():
        path = tmp / name
        path.write_bytes(content)
        cloud = read_cloud(path)
        for params in param_sets:
            labels = np.asarray(featdet.detect(cloud, params).labels, dtype=np.uint8)
            out.append((name, name, content, params, labels))
    return out


def _bad() -> list[tuple[str, str, bytes, dict | str | None]]:
    rng = np.random.default_rng(99)
    sample = SAMPLE.read_bytes()
    return [
        ("random-bytes", "r.ply", rng.bytes(3000), None),
        ("truncated-ply", "t.ply", sample[:15_000], None),
        ("alpha-out-of-range", "a.ply", sample, {"alpha": 7}),
        ("unknown-parameter", "a.ply", sample, {"colour": 1}),
        ("bad-json", "a.ply", sample, '{"alpha": '),
        ("unsupported-format", "a.docx", sample, None),
        ("nan-coordinates", "n.xyz", b"1 2 3\n" * 20 + b"nan 1 2\n", None),
        ("too-few-points", "f.xyz", b"1 2 3\n4 5 6\n7 8 9\n", None),
        ("all-points-equal", "e.xyz", b"1 2 3\n" * 40, None),
        ("empty", "e.ply", b"", None),
        ("claims-1e12-vertices", "h.ply", b"ply\nformat binary_little_endian 1.0\nelement vertex 1000000000000\n"
         b"property float x\nproperty float y\nproperty float z\nend_header\n" + b"\0" * 64, None),
        ("missing-truth-property", "m.ply", sample, {"truth": "no_such_property"}),
    ]


class Soak:
    def __init__(self, server: Server, specs: list[Spec]):
        self.server = server
        self.todo: queue.Queue[Spec] = queue.Queue()
        for s in specs:
            self.todo.put(s)
        self.outcomes: list[Outcome] = []
        self.lock = threading.Lock()
        self.submitted = 0  # POSTs that reached a decision (201 or 4xx)
        self.faults: list[dict] = []
        self.finished_before_restart: dict[str, bytes] = {}

    # -- a client -----------------------------------------------------------------------
    def client(self, seed: int) -> None:
        rnd = random.Random(seed)
        with httpx.Client(base_url=self.server.url, timeout=30) as c:
            while True:
                try:
                    spec = self.todo.get_nowait()
                except queue.Empty:
                    return
                out = self.run(c, spec, rnd)
                with self.lock:
                    self.outcomes.append(out)

    def _request(self, c: httpx.Client, out: Outcome, method: str, url: str, **kw) -> httpx.Response:
        deadline = time.monotonic() + 90
        while True:
            try:
                r = c.request(method, url, **kw)
            except httpx.TransportError:  # the server is being restarted
                out.connection_errors += 1
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.25)
                continue
            if r.status_code == 429:
                out.throttled += 1
                time.sleep(min(float(r.headers.get("retry-after", "1")), 0.5))
                continue
            return r

    def run(self, c: httpx.Client, spec: Spec, rnd: random.Random) -> Outcome:
        out = Outcome(spec)
        t0 = time.monotonic()
        while True:
            out.attempts += 1
            data = None
            if spec.params is not None:
                data = {"params": spec.params if isinstance(spec.params, str) else json.dumps(spec.params)}
            r = self._request(c, out, "POST", "/jobs", files={"file": (spec.filename, spec.content)}, data=data)
            out.http.append(r.status_code)
            with self.lock:
                self.submitted += 1
            if r.status_code != 201:
                body = r.json()
                out.status, out.problem, out.message = "refused", body.get("type"), body.get("detail", "")
                break
            job_id = r.json()["jobID"]
            out.job_ids.append(job_id)
            while True:
                info = self._request(c, out, "GET", f"/jobs/{job_id}").json()
                if info["status"] not in ("accepted", "running"):
                    break
                time.sleep(0.05 + rnd.random() * 0.1)
            out.status, out.message = info["status"], info["message"]
            # What a CI client does with an interrupted job, good input or bad: it cannot tell which it sent
            # (the injected worker kill may hit a bad input's job while it is read).
            if out.status == "failed" and any(m in out.message for m in FAULT_MESSAGES) and out.resubmitted < 3:
                out.resubmitted += 1
                continue
            if out.status == "successful":
                r = self._request(c, out, "GET", f"/jobs/{job_id}/results", params={"format": "npy"})
                labels = np.load(io.BytesIO(r.content), allow_pickle=False) if r.status_code == 200 else None
                out.matched = labels is not None and spec.expected is not None and \
                    tuple(labels.tolist()) == spec.expected
            break
        out.latency_s = time.monotonic() - t0
        return out

    # -- faults ---------------------------------------------------------------------------
    def running_worker(self) -> tuple[str, int] | None:
        store = SQLiteJobStore(self.server.data_dir / "jobs.sqlite3", self.server.data_dir)
        try:
            row = store._conn().execute(
                "SELECT job_id, worker_pid FROM jobs WHERE status = 'running' AND worker_pid IS NOT NULL "
                "ORDER BY started DESC LIMIT 1").fetchone()
            return None if row is None else (row[0], int(row[1]))
        finally:
            store.close()

    def inject(self, total: int) -> None:
        """Kill a worker at 30 % of the submissions, the server at 60 %."""
        def wait_for_share(share: float) -> None:
            while self.submitted < share * total and not self.todo.empty():
                time.sleep(0.05)

        wait_for_share(0.3)
        deadline = time.monotonic() + 20
        while (victim := self.running_worker()) is None and time.monotonic() < deadline:
            time.sleep(0.02)
        if victim is not None:
            os.kill(victim[1], signal.SIGKILL)
            self.faults.append({"fault": "worker SIGKILL", "job": victim[0], "pid": victim[1],
                                "at_submission": self.submitted})
        wait_for_share(0.6)
        with httpx.Client(base_url=self.server.url, timeout=30) as c:  # what must survive the restart
            for out in list(self.outcomes):
                if out.status == "successful" and out.matched:
                    r = c.get(f"/jobs/{out.job_ids[-1]}/results", params={"format": "npy"})
                    if r.status_code == 200:
                        self.finished_before_restart[out.job_ids[-1]] = r.content
        t0 = time.monotonic()
        self.server.kill()
        self.server.start(same_port=True)
        self.faults.append({"fault": "server SIGKILL + restart", "at_submission": self.submitted,
                            "restart_s": round(time.monotonic() - t0, 2)})


def _commit() -> str:
    try:
        sha = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=REPO, capture_output=True,
                             text=True).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain"], cwd=REPO, capture_output=True,
                               text=True).stdout.strip()
        return sha + ("+dirty" if dirty else "")
    except OSError:
        return "unknown"


def test_soak(tmp_path):
    good = _inputs(tmp_path)
    bad = _bad()
    specs = []
    for i in range(JOBS):
        if i % BAD_EVERY == BAD_EVERY - 1:
            name, filename, content, params = bad[(i // BAD_EVERY) % len(bad)]
            specs.append(Spec(i, name, filename, content, params, good=False))
        else:
            name, filename, content, params, labels = good[i % len(good)]
            specs.append(Spec(i, name, filename, content, params, good=True, expected=tuple(labels.tolist())))
    random.Random(6).shuffle(specs)

    server = Server(tmp_path / "data", env={"FEATDET_WORKERS": "2", "FEATDET_MAX_QUEUE": "4",
                                            "FEATDET_MAX_UPLOAD_MB": "2"})
    server.start()
    soak = Soak(server, specs)
    t0 = time.monotonic()
    try:
        clients = [threading.Thread(target=soak.client, args=(i,), name=f"soak-client-{i}") for i in range(CLIENTS)]
        faults = threading.Thread(target=soak.inject, args=(JOBS,), name="soak-faults")
        for t in (*clients, faults):
            t.start()
        for t in clients:
            t.join(timeout=600)
        faults.join(timeout=120)
        wall = time.monotonic() - t0
        assert not any(t.is_alive() for t in clients), "a soak client is stuck"

        outcomes = sorted(soak.outcomes, key=lambda o: o.spec.index)
        assert len(outcomes) == JOBS
        with httpx.Client(base_url=server.url, timeout=30) as c:
            # Every job the store knows (those whose 201 was lost in the restart too) is final.
            listing = c.get("/jobs", params={"limit": 1000}).json()
            unfinished = [j for j in listing["jobs"] if j["status"] in ("accepted", "running")]
            deadline = time.monotonic() + 60
            while unfinished and time.monotonic() < deadline:
                time.sleep(0.2)
                listing = c.get("/jobs", params={"limit": 1000}).json()
                unfinished = [j for j in listing["jobs"] if j["status"] in ("accepted", "running")]
            assert not unfinished, unfinished
            # Results finished before the restart are served after it, byte for byte.
            survived = sum(c.get(f"/jobs/{j}/results", params={"format": "npy"}).content == content
                           for j, content in soak.finished_before_restart.items())
        store_jobs = listing["numberMatched"]
    finally:
        server.stop()

    good_out = [o for o in outcomes if o.spec.good]
    bad_out = [o for o in outcomes if not o.spec.good]
    lost = [o for o in good_out if o.status != "successful" or not o.matched]
    internal = [o for o in outcomes if o.message.startswith("Internal error")]
    bad_wrong = [o for o in bad_out if not (
        (o.status == "refused" and o.problem in TYPES and all(400 <= h < 500 for h in o.http))
        or (o.status == "failed" and o.message and not any(m in o.message for m in FAULT_MESSAGES)))]
    assert not [o for o in outcomes for h in o.http if h >= 500]
    latencies = sorted(o.latency_s for o in good_out)
    summary = {
        "date": datetime.now(timezone.utc).strftime("%Y-%m-%d %H:%M UTC"),
        "commit": _commit(),
        "backend": featdet._backend.BACKEND if hasattr(featdet, "_backend") else "numpy",
        "machine": f"{os.cpu_count()} cores",
        "clients": CLIENTS, "workers": 2,
        "specs": JOBS, "good_inputs": len(good_out), "bad_inputs": len(bad_out),
        "jobs_submitted": sum(len(o.http) for o in outcomes),
        "jobs_accepted": sum(len(o.job_ids) for o in outcomes),
        "jobs_in_store": store_jobs,
        "successful": sum(o.status == "successful" for o in outcomes),
        "matched_in_process_detect": sum(bool(o.matched) for o in good_out),
        "bad_refused_4xx": Counter(o.problem.rsplit("/", 1)[-1] for o in bad_out if o.status == "refused"),
        "bad_failed_jobs": sum(o.status == "failed" for o in bad_out),
        "faults": soak.faults,
        "resubmitted_after_fault": sum(o.resubmitted for o in outcomes),
        "connection_errors_during_restart": sum(o.connection_errors for o in outcomes),
        "throttled_429": sum(o.throttled for o in outcomes),
        "results_checked_across_restart": len(soak.finished_before_restart),
        "results_intact_after_restart": survived,
        "lost_results": len(lost),
        "internal_errors": len(internal),
        "wall_s": round(wall, 1),
        "job_latency_s": {"p50": round(latencies[len(latencies) // 2], 3),
                          "p95": round(latencies[int(len(latencies) * 0.95)], 3),
                          "max": round(latencies[-1], 3)},
    }
    SUMMARY.parent.mkdir(parents=True, exist_ok=True)
    SUMMARY.write_text(json.dumps(summary, indent=2, default=dict) + "\n")
    print(json.dumps(summary, indent=2, default=dict))

    assert not lost, [(o.spec.name, o.spec.params, o.status, o.message, o.matched) for o in lost[:5]]
    assert not internal, [(o.spec.name, o.message) for o in internal[:5]]
    assert not bad_wrong, [(o.spec.name, o.status, o.http, o.problem, o.message) for o in bad_wrong[:5]]
    assert len(soak.faults) == 2, soak.faults
    assert survived == len(soak.finished_before_restart) > 0
    assert summary["jobs_submitted"] >= 200

"""The service on a real Dask cluster: a scheduler and two workers on loopback, started here.

``dask scheduler`` (with ``allowed-failures`` 1, as the README recommends) and two
``dask worker`` processes (one thread each, ``--resources MEMORY=...``), and ``featdet
serve --executor dask`` pointed at them.  Jobs spread over both workers, a DELETE frees
its worker for the next job, and a worker SIGKILLed mid-job has its job run again on
the other one.  What happened where is read from the workers' task events on the
scheduler (the topic the service follows), not from timings.
"""

from __future__ import annotations

import operator
import os
import re
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import httpx
import numpy as np
import pytest
from clouds import ply_binary
from prometheus_client.parser import text_string_to_metric_families
from svc_helpers import REPO, SAMPLE, Server, assert_problem, submit, wait, wait_for

pytest.importorskip("distributed", reason="the cluster extra (distributed) is not installed")

import dask  # noqa: E402
from distributed import Client  # noqa: E402

from service.dask_executor import TOPIC, _cluster_map  # noqa: E402
from service.make_sample import cube_surface  # noqa: E402
from service.store import SQLiteJobStore  # noqa: E402

DASK = Path(sys.executable).with_name("dask")
WORKERS = ("w1", "w2")
MEMORY_BYTES = 1_500_000_000  # each worker's MEMORY resource (the large cloud needs ~0.75 GB)
#: Connect and handshake timeouts of every process of the cluster, the service and this
#: client. On a loaded machine a scheduler that misses the 30 s default handshake closes
#: the stream ("Stream is closed"), so a slow CI run must not fail at set-up.
DASK_TIMEOUTS = {"DASK_DISTRIBUTED__COMM__TIMEOUTS__CONNECT": "180s",
                 "DASK_DISTRIBUTED__COMM__TIMEOUTS__TCP": "180s"}
START_TIMEOUT_S = 300.0  # a process's start, a worker's joining: generous, for loaded machines
WAIT_S = 240.0  # a job's or a task's change of state: minutes, for a machine several times slower
SCHEDULER_AT = re.compile(r"Scheduler at:\s+(tcp://\S+)")


@dataclass
class Cluster:
    tmp: Path
    address: str = ""
    procs: dict[str, subprocess.Popen] = field(default_factory=dict)

    def spawn(self, name: str, *args: str) -> None:
        env = {**os.environ, "PYTHONPATH": str(REPO), **DASK_TIMEOUTS,
               # The README's recommendation: a task whose worker dies twice is failed, so an
               # out-of-memory job cannot take down the cluster one worker at a time.
               "DASK_DISTRIBUTED__SCHEDULER__ALLOWED_FAILURES": "1"}
        with open(self.tmp / f"{name}.log", "wb") as log:
            self.procs[name] = subprocess.Popen([str(DASK), *args], cwd=REPO, env=env, stdout=log,
                                                stderr=subprocess.STDOUT)

    def start_scheduler(self) -> None:
        """Start the scheduler on a port it picks itself and read its address from its log
        (no race for a port picked here beforehand)."""
        self.spawn("scheduler", "scheduler", "--host", "127.0.0.1", "--port", "0", "--no-dashboard")
        deadline = time.monotonic() + START_TIMEOUT_S
        while time.monotonic() < deadline:
            found = SCHEDULER_AT.search(self.log("scheduler"))
            if found:
                self.address = found.group(1)
                return
            if self.procs["scheduler"].poll() is not None:
                raise RuntimeError(f"the Dask scheduler exited with {self.procs['scheduler'].returncode}")
            time.sleep(0.2)
        raise RuntimeError(f"the Dask scheduler did not start within {START_TIMEOUT_S:g} s")

    def log(self, name: str) -> str:
        path = self.tmp / f"{name}.log"
        return path.read_text(errors="replace")[-3000:] if path.exists() else ""

    def logs(self) -> str:
        return "\n".join(f"--- {name}.log ---\n{self.log(name)}" for name in self.procs)

    def stop(self) -> None:
        for proc in self.procs.values():
            if proc.poll() is None:
                proc.terminate()
        for proc in self.procs.values():
            try:
                proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()


@pytest.fixture(scope="module", autouse=True)
def patient_dask() -> Iterator[None]:
    """This process's Dask clients wait as long as the cluster's processes do."""
    with dask.config.set({"distributed.comm.timeouts.connect": DASK_TIMEOUTS["DASK_DISTRIBUTED__COMM__TIMEOUTS__CONNECT"],
                          "distributed.comm.timeouts.tcp": DASK_TIMEOUTS["DASK_DISTRIBUTED__COMM__TIMEOUTS__TCP"]}):
        yield


@pytest.fixture(scope="module")
def cluster(tmp_path_factory, patient_dask) -> Iterator[Cluster]:
    if not DASK.exists():
        pytest.skip(f"the dask command is not installed beside {sys.executable}")
    c = Cluster(tmp_path_factory.mktemp("dask"))
    try:
        try:
            c.start_scheduler()
            for name in WORKERS:
                c.spawn(name, "worker", c.address, "--name", name, "--nthreads", "1", "--no-nanny",
                        "--host", "127.0.0.1", "--no-dashboard", "--resources", f"MEMORY={MEMORY_BYTES}")
            with Client(c.address, timeout=START_TIMEOUT_S) as client:
                client.wait_for_workers(len(WORKERS), timeout=START_TIMEOUT_S)
        except (OSError, TimeoutError, RuntimeError) as exc:  # CommClosedError is an OSError
            raise RuntimeError(f"the test cluster did not come up ({exc!r}):\n{c.logs()}") from exc
        yield c
    finally:
        c.stop()


@pytest.fixture(scope="module")
def events(cluster: Cluster) -> Iterator[Client]:
    """A client of the cluster, for reading the task events."""
    with Client(cluster.address, timeout=START_TIMEOUT_S) as client:
        yield client


@pytest.fixture(scope="module")
def server(cluster: Cluster, tmp_path_factory) -> Iterator[Server]:
    root = tmp_path_factory.mktemp("dask-srv")
    # As the README advises: the job store outside the (shared) data dir.
    srv = Server(root / "data", env={**DASK_TIMEOUTS, "FEATDET_EXECUTOR": "dask", "FEATDET_DASK_SCHEDULER": cluster.address,
                                     "FEATDET_STORE_PATH": str(root / "local" / "jobs.sqlite3"),
                                     "FEATDET_JOB_ATTEMPTS": "2", "FEATDET_MAX_UPLOAD_MB": "100"})
    srv.start()
    yield srv
    srv.stop()


@pytest.fixture(scope="module")
def c(server: Server) -> Iterator[httpx.Client]:
    with httpx.Client(base_url=server.url, timeout=120) as client:
        yield client


def _cloud(tmp: Path, n: int) -> Path:
    """A noisy cube surface of 6 n^2 points, as binary PLY."""
    path = tmp / f"cube{n}.ply"
    if not path.exists():
        points, _ = cube_surface(n)
        points = points + np.random.default_rng(n).normal(0, 0.05 / n, points.shape)
        path.write_bytes(ply_binary(points))
    return path


@pytest.fixture(scope="module")
def medium(tmp_path_factory) -> Path:
    return _cloud(tmp_path_factory.mktemp("clouds"), 180)  # 194,400 points: ~1.5 s of detection


@pytest.fixture(scope="module")
def large(tmp_path_factory) -> Path:
    return _cloud(tmp_path_factory.mktemp("clouds"), 360)  # 777,600 points: ~3 s (defaults), ~6 s (paper)


def _task_events(client: Client, job_id: str | None = None) -> list[dict]:
    """The task events workers logged (start, progress, end), in the scheduler's order."""
    out = [msg for _t, msg in client.get_events(TOPIC)]
    return [m for m in out if job_id is None or m["job"] == job_id]


def _names(label: str) -> str:
    return label.split(" ", 1)[0]  # "w1 (tcp://...)" -> "w1"


def test_jobs_spread_over_both_workers_and_the_service_names_them(c, server, cluster, events, medium):
    ready = c.get("/ready").json()
    assert ready["executor"] == "dask" and ready["cluster"] == cluster.address
    assert sorted(_names(w) for w in ready["worker_names"]) == list(WORKERS)
    jobs = [submit(c, medium).json()["jobID"] for _ in WORKERS]
    infos = [wait_for(c, j, timeout=WAIT_S) for j in jobs]
    assert [i["status"] for i in infos] == ["successful"] * 2, infos
    # Both handed over at once, one thread per worker: one job on each.
    assert sorted(_names(i["worker"]) for i in infos) == list(WORKERS), infos
    assert all(i["cluster"] == cluster.address for i in infos)
    labels = c.get(f"/jobs/{jobs[0]}/results", params={"format": "npy"})
    assert labels.status_code == 200
    assert c.get(f"/jobs/{jobs[0]}/results").json()["counts"]["points"] == 6 * 180**2
    samples = {(s.name, tuple(sorted(s.labels.items()))): s.value
               for f in text_string_to_metric_families(c.get("/metrics").text) for s in f.samples}
    assert samples[("featdet_executor_info", (("cluster", cluster.address), ("executor", "dask")))] == 1
    per_worker = sorted(_names(dict(labels)["worker"]) for name, labels in samples
                        if name == "featdet_worker_jobs_running")
    assert per_worker == list(WORKERS)
    for job in jobs:  # the service saw every stage through the events, not the store
        actions = [m["action"] for m in _task_events(events, job)]
        assert actions[0] == "start" and actions[-1] == "end" and "progress" in actions


def test_delete_of_a_running_job_frees_its_worker_for_the_next(c, server, events, medium, large):
    # The paper preset keeps the other worker busy meanwhile (>= 6 s; the defaults take ~3 s).
    busy = submit(c, large, params={"preset": "paper"}).json()["jobID"]
    wait_for(c, busy, statuses=("running",), timeout=WAIT_S)
    doomed = submit(c, medium).json()["jobID"]
    running = wait_for(c, doomed, statuses=("running", "successful", "failed"), timeout=WAIT_S)
    assert running["status"] == "running", running
    freed = _names(running["worker"])
    assert freed != _names(c.get(f"/jobs/{busy}").json()["worker"])
    nxt = submit(c, SAMPLE).json()["jobID"]
    assert c.get(f"/jobs/{nxt}").json()["status"] == "accepted"  # no free worker: queued in the service
    r = c.delete(f"/jobs/{doomed}")
    assert r.status_code == 200 and r.json()["status"] == "dismissed"
    done = wait_for(c, nxt, timeout=WAIT_S)
    assert done["status"] == "successful", done
    assert _names(done["worker"]) == freed  # the next job ran on the worker the DELETE freed...
    log = [(m["job"], m["action"], m.get("status")) for m in _task_events(events) if m["name"] == freed]
    end = log.index((doomed, "end", "cancelled"))  # ...which stopped the dismissed job first
    assert log.index((nxt, "start", None)) > end
    assert c.get(f"/jobs/{busy}").json()["status"] == "running"  # the other worker was busy all along
    assert c.delete(f"/jobs/{busy}").json()["status"] == "dismissed"
    wait(lambda: any(m["action"] == "end" for m in _task_events(events, busy)), WAIT_S, "the large job to stop")
    wait(lambda: not (server.data_dir / "jobs" / doomed).exists(), 10, "the dismissed job's files to go")


def test_memory_admission_uses_the_workers_memory_resource(c, server, medium, tmp_path):
    too_big = {"radius": 10}  # about 2.4 GB for this cloud: more than a worker's MEMORY
    r = submit(c, medium, params=too_big)
    assert_problem(r, 413, "cloud-too-large", field="file")
    assert "MEMORY" in r.json()["detail"]
    # A text cloud declares nothing: the service finds out before handing it to Dask.
    xyz = tmp_path / "cloud.xyz"
    from featdet.io import read_cloud

    np.savetxt(xyz, np.asarray(read_cloud(medium).points), fmt="%.6f")
    job = submit(c, xyz, params=too_big).json()["jobID"]
    info = wait_for(c, job, timeout=WAIT_S)
    assert info["status"] == "failed" and "more than any Dask worker offers" in info["message"], info
    assert info["worker"] is None  # it never reached one


def test_sub_tasks_of_a_task_run_on_the_same_cluster(events):
    # TaskContext.map on a worker: the sub-tasks are tasks of the cluster, results in order.
    # Lazily: the results come as the caller takes them (collected here, inside the task).
    task = events.submit(lambda: list(_cluster_map(operator.neg, [1, 2, 3])), pure=False)
    assert task.result(timeout=WAIT_S) == [-1, -2, -3]


def test_tile_tasks_reserve_their_memory_estimate(events):
    # The workers declare MEMORY: each tile task (here a statistics tile) reserves its
    # estimate (service.memory.tile_task_bytes) as a Dask resource.
    from featdet.params import parse_params
    from featdet.tiling.stats import StatsTask
    from service.memory import tile_task_bytes

    def _reservation(task):  # (nested: pickled by value, the workers cannot import this module)
        from distributed import get_worker

        w = get_worker()
        return dict(w.state.tasks[w.get_current_task()].resource_restrictions or {})

    task = StatsTask(0, np.zeros((5000, 3)), np.ones(5000, bool), np.zeros(3), np.ones(3), 0.1,
                     parse_params({"tile_points": 1000}))
    got = events.submit(lambda: list(_cluster_map(_reservation, [task])), pure=False).result(timeout=WAIT_S)
    assert got == [{"MEMORY": float(tile_task_bytes(task))}]


def test_filter_tiles_bring_the_face_lines_back_from_the_cluster(events):
    # face_edges in a tiled run: the filter tiles' results (featdet.tiling.filter.FilterResult)
    # carry the core's face-pair distances and noise figures back from the cluster's workers.
    import featdet
    from featdet import synthetic

    pts = synthetic.two_planes(8_000, seed=3, noise=0.003).points
    params = {"face_edges": "tangential", "tile_points": 2_000}

    def _labels():  # (nested: pickled by value)
        d = featdet.detect(pts, params, map_tiles=_cluster_map)
        return d.labels, d.diagnostics["tangential_noise_spacings"]

    labels, t_noise = events.submit(_labels, pure=False).result(timeout=2 * WAIT_S)
    here = featdet.detect(pts, params, map_tiles=map)
    np.testing.assert_array_equal(labels, here.labels)
    assert t_noise == here.diagnostics["tangential_noise_spacings"] > 0
    assert (here.labels != featdet.detect(pts, {"face_edges": "off", "tile_points": 2_000}, map_tiles=map).labels).any()


def test_a_tiled_job_runs_its_tiles_as_cluster_tasks(c, events, medium):
    # Before the tests that kill workers and stop the service: it needs both workers.
    import io

    import featdet

    # Without the face projection, whose faces each tile fits to its own part (a few labels
    # at the cut differ: tests/test_tiling.py), so that the tiled labels are exactly untiled.
    exact = {"denoise_faces": "off"}
    job = submit(c, medium, params={"tile_points": 50_000, **exact}).json()["jobID"]
    info = wait_for(c, job, timeout=2 * WAIT_S)
    assert info["status"] == "successful", info
    assert "tiles" in c.get(f"/jobs/{job}/results").json()["timings"]
    # The job's task ran its tiles as sub-tasks of the cluster (each worker's state log
    # names the keys it ran). Which workers run them is the scheduler's choice: the tiles
    # are scattered round robin, yet it has been seen to run all of them on one worker.
    ran = events.run(lambda dask_worker: len({str(e[0]) for e in dask_worker.state.log
                                              if "run_tile" in str(e[0])}))
    assert sum(ran.values()) >= 4, ran
    labels = np.load(io.BytesIO(c.get(f"/jobs/{job}/results", params={"format": "npy"}).content))
    untiled = featdet.detect(featdet.read_cloud(medium), exact)
    np.testing.assert_array_equal(labels, untiled.labels)


def test_delete_of_a_tiled_job_stops_it_between_tiles(c, events, medium):
    # The cancel is checked as each tile's result comes in (not only at the ends of the
    # stages): the job stops during its statistics pass, its remaining tiles never run.
    job = submit(c, medium, params={"tile_points": 10_000}).json()["jobID"]
    wait(lambda: "(statistics done)" in (c.get(f"/jobs/{job}").json().get("message") or ""), 120,
         "the job's first statistics tiles")
    assert c.delete(f"/jobs/{job}").json()["status"] == "dismissed"
    wait(lambda: any(m["action"] == "end" for m in _task_events(events, job)), WAIT_S, "the tiled job to stop")
    ends = [m for m in _task_events(events, job) if m["action"] == "end"]
    assert [m["status"] for m in ends] == ["cancelled"]
    messages = [m.get("message") or "" for m in _task_events(events, job) if m["action"] == "progress"]
    assert not any("(tiles done)" in m or "selection" in m for m in messages), messages


def test_worker_sigkilled_mid_job_is_run_again_on_the_other(c, server, cluster, events, medium):
    job = submit(c, medium).json()["jobID"]
    info = wait_for(c, job, statuses=("running", "successful", "failed"), timeout=WAIT_S)
    assert info["status"] == "running", info
    victim = _names(info["worker"])
    cluster.procs[victim].send_signal(signal.SIGKILL)
    cluster.procs[victim].wait()
    done = wait_for(c, job, timeout=WAIT_S)  # never left running
    survivor = next(n for n in WORKERS if n != victim)
    assert done["status"] == "successful", done
    assert _names(done["worker"]) == survivor
    starts = [m["name"] for m in _task_events(events, job) if m["action"] == "start"]
    assert starts == [victim, survivor]
    assert not (server.data_dir / "jobs.sqlite3").exists()
    store = SQLiteJobStore(Path(server.env["FEATDET_STORE_PATH"]), server.data_dir)
    try:
        assert store.get(job).attempts == 2
    finally:
        store.close()
    ready = c.get("/ready").json()
    assert [_names(w) for w in ready["worker_names"]] == [survivor]
    # Each attempt wrote its own scratch directory; one result was published, no scratch is left.
    left = sorted(p.name for p in (server.data_dir / "jobs" / job).iterdir())
    assert left == ["input.ply", "results"], left


def _ends(events: Client, job_id: str) -> list[str]:
    return [m.get("status") for m in _task_events(events, job_id) if m["action"] == "end"]


def test_stop_restart_time_limit_and_a_last_attempt_losing_its_worker(c, server, cluster, events, medium,
                                                                       large):
    # The paper preset (r = 6 r̄, three rounds): the large cloud's detection takes >= 6 s
    # on 2 threads, so the 3 s time limit below always stops it (the defaults take ~3 s).
    slow = submit(c, large, params={"preset": "paper"}).json()["jobID"]
    assert wait_for(c, slow, statuses=("running", "successful", "failed"), timeout=WAIT_S)["status"] == "running"
    server.stop()  # graceful: the running job is queued again and its task told to stop
    store = SQLiteJobStore(Path(server.env["FEATDET_STORE_PATH"]), server.data_dir)
    try:
        job = store.get(slow)
        assert (job.status.value, job.message) == (
            "accepted", "Queued again: the service stopped while this job was running."), job
    finally:
        store.close()
    wait(lambda: _ends(events, slow) == ["cancelled"], 60, "the stopped service's task to stop")
    # Never start a job twice from now on; a time limit the slow job always passes and
    # the medium one does not reach before its worker is killed.
    server.env.update(FEATDET_JOB_ATTEMPTS="1", FEATDET_JOB_TIMEOUT="3")
    server.start(same_port=True)
    info = wait_for(c, slow, timeout=WAIT_S)  # the queued job runs again, on the restarted service
    assert info["status"] == "failed" and "time limit of 3 s" in info["message"], info
    # Stopped, not left running on its worker: the task ended, cancelled.
    wait(lambda: _ends(events, slow) == ["cancelled", "cancelled"], 60, "the timed-out task to stop")
    job = submit(c, medium).json()["jobID"]
    info = wait_for(c, job, statuses=("running", "successful", "failed"), timeout=WAIT_S)
    assert info["status"] == "running", info
    victim = _names(info["worker"])
    cluster.procs[victim].send_signal(signal.SIGKILL)  # the last worker: nowhere to run it again
    cluster.procs[victim].wait()
    done = wait_for(c, job, timeout=WAIT_S)
    assert done["status"] == "failed", done
    assert f"The worker running this job, {victim} (tcp://127.0.0.1:" in done["message"], done
    assert "was lost" in done["message"] and "FEATDET_JOB_ATTEMPTS = 1" in done["message"], done
    r = c.get("/ready")
    assert r.status_code == 503 and "No Dask worker is connected" in r.json()["detail"], r.text

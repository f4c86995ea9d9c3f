"""Faults: a worker SIGKILLed mid-job, the server SIGKILLed and restarted, the disk full.

Real servers and real worker processes throughout; the disk fills for real on a
small tmpfs (we are root in CI), and, at each rename of a result file, through an
injected ENOSPC in a test-only task that wraps the real worker code.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import socket
import subprocess
import uuid
from pathlib import Path

import httpx
import pytest
import svc_fake_tasks
from svc_helpers import SAMPLE, SLOW, Server, assert_problem, submit, wait, wait_for

from service import files
from service.executor import LocalProcessExecutor
from service.recovery import interrupted_message
from service.store import Job, JobStatus, SQLiteJobStore
from service.worker import DISK_FULL, WorkerConfig


def _job(server: Server, job_id: str) -> Job | None:
    store = SQLiteJobStore(server.data_dir / "jobs.sqlite3", server.data_dir)
    try:
        return store.get(job_id)
    finally:
        store.close()


def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:
            state = f.read().rsplit(")", 1)[1].split()[0]
    except (FileNotFoundError, ProcessLookupError):
        return False
    return state not in ("Z", "X")


def _results(c: httpx.Client, job_id: str) -> dict[str, bytes]:
    out = {}
    for fmt in ("json", "ply", "npy"):
        r = c.get(f"/jobs/{job_id}/results", params={"format": fmt})
        assert r.status_code == 200, r.text
        out[fmt] = r.content
    return out


# -- a worker killed mid-job --------------------------------------------------------------
def test_worker_sigkilled_mid_job(client, server):
    slow = submit(client, params=SLOW).json()["jobID"]
    wait_for(client, slow, statuses=("running",), timeout=30)
    pid = _job(server, slow).worker_pid
    others = [submit(client, params={"truth": "label"}).json()["jobID"] for _ in range(4)]
    os.kill(pid, signal.SIGKILL)
    info = wait_for(client, slow, timeout=30)
    assert info["status"] == "failed", info
    assert "killed by SIGKILL" in info["message"] and "submit it again" in info["message"], info["message"]
    assert_problem(client.get(f"/jobs/{slow}/results"), 404, "job-failed")
    for job_id in others:  # the other jobs finish, on the other worker and the new one
        assert wait_for(client, job_id, timeout=60)["status"] == "successful"
    wait(lambda: client.get("/ready").json().get("live_workers") == 2, 60, "the pool to be rebuilt")
    after = submit(client).json()["jobID"]
    assert wait_for(client, after)["status"] == "successful"
    assert _job(server, after).worker_pid != pid and not _alive(pid)


# -- the server killed and restarted --------------------------------------------------------
def _start_cut_off_upload(port: int) -> socket.socket:
    """Send the start of a multipart upload and stop sending (the server is killed meanwhile)."""
    sock = socket.create_connection(("127.0.0.1", port))
    head = (b"--B\r\nContent-Disposition: form-data; name=\"file\"; filename=\"a.ply\"\r\n\r\n")
    sock.sendall(b"POST /jobs HTTP/1.1\r\nHost: 127.0.0.1\r\n"
                 b"Content-Type: multipart/form-data; boundary=B\r\nContent-Length: 500000\r\n\r\n"
                 + head + SAMPLE.read_bytes()[:20_000])
    return sock


def test_server_sigkilled_and_restarted(tmp_path):
    data = tmp_path / "data"
    # One attempt per job: the interrupted SLOW job (minutes of work) fails instead of being
    # started again ahead of the queued ones (re-runs are tested in test_restart.py).
    srv = Server(data, env={"FEATDET_WORKERS": "1", "FEATDET_JOB_ATTEMPTS": "1"}).start()
    sock = None
    try:
        with httpx.Client(base_url=srv.url, timeout=30) as c:
            done = submit(c, params={"truth": "label"}).json()["jobID"]
            assert wait_for(c, done)["status"] == "successful"
            before = _results(c, done)
            running = submit(c, params=SLOW).json()["jobID"]
            wait_for(c, running, statuses=("running",), timeout=30)
            queued = [submit(c, params={"rounds": r}).json()["jobID"] for r in (1, 2, 3)]
            known = {done, running, *queued}
            worker = _job(srv, running).worker_pid
            sock = _start_cut_off_upload(srv.port)
            wait(lambda: set(os.listdir(data / "jobs")) - known, 10, "the cut-off upload's directory")
            (cut_off,) = set(os.listdir(data / "jobs")) - known
        srv.kill()  # SIGKILL: no shutdown code runs
        # The orphaned worker dies with it (it watches the server) instead of running on alone.
        wait(lambda: not _alive(worker), 15, "the orphaned worker to die")
        srv.start(same_port=True)
        with httpx.Client(base_url=srv.url, timeout=30) as c:
            assert _results(c, done) == before  # finished results intact, byte for byte
            info = c.get(f"/jobs/{running}").json()
            assert info["status"] == "failed" and info["message"] == interrupted_message(1)
            for job_id in queued:  # queued jobs run after the restart
                assert wait_for(c, job_id, timeout=60)["status"] == "successful"
            assert not (data / "jobs" / cut_off).exists()  # the cut-off upload left nothing
            assert {j["jobID"] for j in c.get("/jobs").json()["jobs"]} == known
    finally:
        if sock is not None:
            sock.close()
        srv.stop()


# -- disk full, for real: a small tmpfs under the jobs directory ------------------------------
@pytest.fixture
def small_disk(tmp_path):
    jobs = tmp_path / "data" / "jobs"
    jobs.mkdir(parents=True)
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=1m", "tmpfs", str(jobs)], capture_output=True)
    if r.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here ({r.stderr.decode().strip()}); "
                    "test_enospc_at_every_rename covers disk full by injection")
    try:
        yield jobs
    finally:
        subprocess.run(["umount", "-l", str(jobs)], check=False)


def _fill(jobs: Path, leave: int) -> Path:
    filler = jobs / "filler.bin"  # a file: recovery only removes directories
    st = os.statvfs(jobs)
    free = st.f_bavail * st.f_frsize
    with open(filler, "ab") as f:
        try:
            f.write(b"\0" * max(free - leave, 0))
            f.flush()
        except OSError:
            pass
    return filler


def test_disk_full_while_writing_results_and_uploads(small_disk):
    jobs = small_disk
    srv = Server(jobs.parent, env={"FEATDET_WORKERS": "1", "FEATDET_LOG_LEVEL": "info"}).start()
    try:
        with httpx.Client(base_url=srv.url, timeout=30) as c:
            done = submit(c).json()["jobID"]
            assert wait_for(c, done)["status"] == "successful"
            before = _results(c, done)

            # Room for the upload (38 kB), not for its results (~130 kB of PLY).
            filler = _fill(jobs, leave=64 * 1024)
            r = submit(c)
            assert r.status_code == 201, r.text
            failed = r.json()["jobID"]
            info = wait_for(c, failed)
            assert info["status"] == "failed" and info["message"] == DISK_FULL, info
            assert_problem(c.get(f"/jobs/{failed}/results"), 404, "job-failed")
            assert not (jobs / failed / "results").exists()
            assert not (jobs / failed / ".results-partial").exists()

            # No room for the upload either: 507, nothing left behind.
            with open(filler, "ab") as f:
                try:
                    f.write(b"\0" * (1 << 20))
                    f.flush()
                except OSError:
                    pass
            listed = set(os.listdir(jobs))
            r = submit(c)
            body = assert_problem(r, 507, "insufficient-storage")
            assert "disk is full" in body["detail"] and int(r.headers["retry-after"]) > 0
            assert set(os.listdir(jobs)) == listed

            # Space again: the service goes on, the earlier result was never touched.
            filler.unlink()
            ok = submit(c).json()["jobID"]
            assert wait_for(c, ok)["status"] == "successful"
            assert _results(c, done) == before
            assert c.get("/ready").status_code == 200
        # The worker's log line says what happened, with the job it concerns.
        lines = [json.loads(x) for x in srv.log().split("\n") if x.startswith("{")]
        assert any(x["message"].startswith("disk full") and x.get("job_id") == failed for x in lines)
    finally:
        srv.stop()


# -- disk full at each rename, by injection (the real worker code, a wrapped os.rename) ------
def test_enospc_at_every_rename(tmp_path):
    store = SQLiteJobStore(tmp_path / "jobs.sqlite3", tmp_path)
    ex = LocalProcessExecutor(store, WorkerConfig(str(store.db_path), str(tmp_path)), tmp_path / "jobs",
                              workers=1, max_queue=8, job_timeout_s=120, task=svc_fake_tasks.run_real_with_enospc)
    ex.start()
    try:
        ids = {}
        for at in (1, 2, 3, 4, 99):  # result.ply, labels.npy, result.json, the directory; 99: never
            job_id = str(uuid.uuid4())
            jobs = tmp_path / "jobs"
            inp = files.input_path(jobs, job_id, "ply")
            inp.parent.mkdir(parents=True)
            shutil.copy(SAMPLE, inp)
            (inp.parent / "enospc_at").write_text(str(at))
            store.create(Job(job_id=job_id, status=JobStatus.accepted, input_path=inp,
                             result_dir=files.result_dir(jobs, job_id), input_format="ply",
                             input_bytes=inp.stat().st_size))
            ex.submit(job_id)
            ids[at] = job_id
        wait(lambda: all(store.get(j).status.finished for j in ids.values()), 120, "the jobs")
        for at, job_id in ids.items():
            job = store.get(job_id)
            partial = files.partial_result_dir(job.result_dir)
            if at == 99:
                assert job.status == JobStatus.successful, job.message
                assert sorted(os.listdir(job.result_dir)) == ["labels.npy", "result.json", "result.ply"]
            else:
                assert job.status == JobStatus.failed and job.message == DISK_FULL, (at, job.message)
                assert not job.result_dir.exists() and not partial.exists(), at
    finally:
        ex.shutdown()
        store.close()

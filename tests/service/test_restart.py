"""Restart on the same data dir: finished jobs keep their results, queued ones run,
interrupted ones run again while they have attempts left, else fail with a message
saying so."""

from __future__ import annotations

import shutil
import uuid

import httpx
from svc_helpers import SAMPLE, Server, submit, wait_for

from service import files
from service.recovery import REQUEUED, interrupted_message
from service.store import Job, JobStatus, SQLiteJobStore


def _row(data_dir, status: JobStatus, with_input: bool, attempts: int = 0) -> str:
    store = SQLiteJobStore(data_dir / "jobs.sqlite3", data_dir)
    job_id = str(uuid.uuid4())
    jobs = data_dir / "jobs"
    inp = files.input_path(jobs, job_id, "ply")
    inp.parent.mkdir(parents=True)
    if with_input:
        shutil.copy(SAMPLE, inp)
    store.create(Job(job_id=job_id, status=status, input_path=inp, result_dir=files.result_dir(jobs, job_id),
                     input_format="ply", input_bytes=inp.stat().st_size if with_input else 0,
                     params={"rounds": 1}, truth="label", message="Queued.", attempts=attempts))
    store.close()
    return job_id


def test_restart_keeps_results_requeues_and_fails_interrupted(tmp_path):
    data = tmp_path / "data"
    first = Server(data).start()
    try:
        with httpx.Client(base_url=first.url, timeout=30) as client:
            done = submit(client, params={"truth": "label"}).json()["jobID"]
            assert wait_for(client, done)["status"] == "successful"
            before = {fmt: client.get(f"/jobs/{done}/results", params={"format": fmt}).content
                      for fmt in ("json", "ply", "npy")}
    finally:
        first.stop()

    # What a crash would leave: a job marked running, a queued job, an orphan upload dir.
    running = _row(data, JobStatus.running, with_input=True, attempts=1)  # started once
    exhausted = _row(data, JobStatus.running, with_input=True, attempts=2)  # the default allows 2
    leftover = files.result_dir(data / "jobs", running)  # what the interrupted run had written
    leftover.mkdir()
    (leftover / "labels.npy").write_bytes(b"half")
    queued = _row(data, JobStatus.accepted, with_input=True)
    orphan = data / "jobs" / "cut-off-upload"
    orphan.mkdir()

    # Start the second server the other documented way: uvicorn service.app:app.
    second = Server(data, use_uvicorn_cli=True).start()
    try:
        with httpx.Client(base_url=second.url, timeout=30) as client:
            for fmt, content in before.items():
                r = client.get(f"/jobs/{done}/results", params={"format": fmt})
                assert r.status_code == 200 and r.content == content, fmt
            info = client.get(f"/jobs/{exhausted}").json()
            assert info["status"] == "failed" and info["message"] == interrupted_message(2)
            assert "restarted" in info["message"] and "FEATDET_JOB_ATTEMPTS" in info["message"]
            info = client.get(f"/jobs/{running}").json()
            assert info["status"] in ("accepted", "running", "successful"), info
            assert info["status"] != "accepted" or info["message"] == REQUEUED
            info = wait_for(client, running)
            assert info["status"] == "successful", info  # run again, from the start
            assert client.get(f"/jobs/{running}/results").json()["metrics"] is not None
            info = wait_for(client, queued)
            assert info["status"] == "successful", info
            body = client.get(f"/jobs/{queued}/results").json()
            assert body["metrics"] is not None and body["parameters"]["rounds"] == 1
            assert not orphan.exists()
    finally:
        second.stop()


def test_a_graceful_stop_queues_the_running_job_again(tmp_path):
    from svc_helpers import SLOW

    data = tmp_path / "data"
    srv = Server(data, env={"FEATDET_WORKERS": "1"}).start()
    try:
        with httpx.Client(base_url=srv.url, timeout=30) as client:
            slow = submit(client, params=SLOW).json()["jobID"]
            wait_for(client, slow, statuses=("running",), timeout=60)
    finally:
        srv.stop()  # SIGTERM: the lifespan shutdown runs
    store = SQLiteJobStore(data / "jobs.sqlite3", data)
    job = store.get(slow)
    store.close()
    assert (job.status, job.attempts, job.started) == (JobStatus.accepted, 1, None)
    assert job.message == "Queued again: the service stopped while this job was running."

"""Helpers for tests of the executor: a job store, executors with stand-in tasks, polling."""

from __future__ import annotations

from pathlib import Path

import svc_fake_tasks
from svc_helpers import wait

from service import files
from service.executor import LocalProcessExecutor
from service.store import Job, JobStatus, SQLiteJobStore
from service.worker import WorkerConfig


def make_executor(store: SQLiteJobStore, tmp_path: Path, **kw) -> LocalProcessExecutor:
    finished: list[Job] = []
    ex = LocalProcessExecutor(
        store, WorkerConfig(str(store.db_path), str(tmp_path)), tmp_path / "jobs",
        workers=kw.pop("workers", 2), max_queue=kw.pop("max_queue", 4),
        job_timeout_s=kw.pop("job_timeout_s", 60), task=svc_fake_tasks.run,
        on_finished=finished.append, **kw,
    )
    ex.finished = finished  # type: ignore[attr-defined]
    ex.start()
    wait(lambda: ex.stats().live_workers == ex.workers, 30, "workers to start")
    return ex


def new_job(store: SQLiteJobStore, tmp_path: Path, **params) -> str:
    import uuid

    job_id = str(uuid.uuid4())
    jobs = tmp_path / "jobs"
    inp = files.input_path(jobs, job_id, "ply")
    inp.parent.mkdir(parents=True)
    inp.write_bytes(b"ply\n")
    store.create(Job(job_id=job_id, status=JobStatus.accepted, input_path=inp,
                     result_dir=files.result_dir(jobs, job_id), input_format="ply",
                     input_bytes=4, params=params))
    return job_id


def status(store: SQLiteJobStore, job_id: str) -> JobStatus:
    job = store.get(job_id)
    assert job is not None
    return job.status

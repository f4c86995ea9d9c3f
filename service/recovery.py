"""What the service does with the jobs it finds in the store when it starts."""

from __future__ import annotations

import logging
from pathlib import Path

from . import files
from .executor import Executor
from .store import JobStatus, JobStore

log = logging.getLogger("featdet.service")

INTERRUPTED = "The service restarted while this job was running; submit it again."


def fail_interrupted(store: JobStore) -> list[str]:
    """Fail the jobs left ``running`` by a previous run (call before any worker starts)."""
    failed = []
    for job_id in store.ids_with_status(JobStatus.running):
        if store.finish(job_id, JobStatus.failed, INTERRUPTED, from_status=[JobStatus.running]):
            job = store.get(job_id)
            if job is not None:
                files.remove_results(job.result_dir)
            failed.append(job_id)
    return failed


def requeue_accepted(store: JobStore, executor: Executor) -> list[str]:
    """Queue the jobs left ``accepted`` by a previous run, oldest first."""
    ids = store.ids_with_status(JobStatus.accepted)
    for job_id in ids:
        executor.submit(job_id, recovered=True)
    return ids


def remove_orphans(store: JobStore, jobs_dir: Path) -> list[str]:
    """Remove job directories that have no job (uploads cut off by a crash)."""
    known = set()
    offset = 0
    while True:
        page, total = store.list(limit=1000, offset=offset)
        known.update(j.job_id for j in page)
        offset += len(page)
        if not page or offset >= total:
            break
    return files.remove_orphans(jobs_dir, known)


def recover(store: JobStore, executor: Executor, jobs_dir: Path) -> None:
    """Run at start-up, with the executor started."""
    failed = fail_interrupted(store)
    orphans = remove_orphans(store, jobs_dir)
    queued = requeue_accepted(store, executor)
    if failed or queued or orphans:
        log.info("recovered jobs: %d failed as interrupted, %d queued again, %d orphan dirs removed",
                 len(failed), len(queued), len(orphans))

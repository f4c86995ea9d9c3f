"""Jobs a run of the service leaves behind: what a start does with them, and how a cut-off
run is queued again or failed (also at a graceful stop)."""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Protocol

from . import files
from .store import Job, JobStatus, JobStore

log = logging.getLogger("featdet.service")

#: The message of a job queued again after a restart interrupted it.
REQUEUED = "Queued again: the service restarted while this job was running."


class Submits(Protocol):
    """What recovery asks of an executor (``service.executor.Executor`` has it): the
    executor applies this module's policy, so this module does not import it."""

    def submit(self, job_id: str, *, recovered: bool = False) -> None: ...


def interrupted_message(attempts: int) -> str:
    """The failure message of a job interrupted on its last allowed attempt."""
    times = "once" if attempts == 1 else f"on each of its {attempts} attempts"
    return (f"The service restarted while this job was running ({times}; FEATDET_JOB_ATTEMPTS = "
            f"{attempts}); it was not started again. Submit it again.")


def requeue_or_fail(store: JobStore, job: Job, max_attempts: int, requeued: str, failed: str) -> bool:
    """A job whose run was cut off (by a restart or a stop): back to ``accepted`` with
    message ``requeued`` while it has been started fewer than ``max_attempts`` times,
    else ``failed`` with message ``failed``; whatever the run had written is removed.
    True if it was queued again."""
    files.remove_results(job.result_dir)
    if job.attempts < max_attempts:
        return store.requeue(job.job_id, requeued)
    store.finish(job.job_id, JobStatus.failed, failed, from_status=[JobStatus.running])
    return False


def requeue_or_fail_interrupted(store: JobStore, max_attempts: int) -> tuple[list[str], list[str]]:
    """Jobs left ``running`` by a previous run: queued again while they have attempts
    left, else failed (call before any worker starts).  Returns (requeued, failed) ids."""
    requeued, failed = [], []
    for job_id in store.ids_with_status(JobStatus.running):
        job = store.get(job_id)
        if job is None:
            continue
        if requeue_or_fail(store, job, max_attempts, REQUEUED, interrupted_message(max_attempts)):
            requeued.append(job_id)
        else:
            failed.append(job_id)
    return requeued, failed


def requeue_accepted(store: JobStore, executor: Submits) -> list[str]:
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


def recover(store: JobStore, executor: Submits, jobs_dir: Path, max_attempts: int = 1) -> None:
    """Run at start-up, with the executor started."""
    again, failed = requeue_or_fail_interrupted(store, max_attempts)
    orphans = remove_orphans(store, jobs_dir)
    queued = requeue_accepted(store, executor)  # the interrupted ones are older: first in line
    if again or failed or queued or orphans:
        log.info("recovered jobs: %d interrupted queued again, %d failed as interrupted, %d queued "
                 "in all, %d orphan dirs removed", len(again), len(failed), len(queued), len(orphans))

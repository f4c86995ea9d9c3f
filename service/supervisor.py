"""What both executors share: the job queue, its bookkeeping, and one supervisor thread
that owns their state.

:class:`~service.executor.LocalProcessExecutor` and :class:`~service.dask_executor.DaskExecutor`
both run every decision (start a job, record its end, cancel, time out, stop) in one
thread, fed by a queue of events, so that no state is shared between callbacks. The
loop, the event queue, the FIFO of queued jobs with ``submit`` and ``cancel``, the
Retry-After estimate, and what happens to a job's files and status at its end live
here; each executor says how it handles an event (:meth:`Supervised._handle`), what it
checks after each one (:meth:`Supervised._after_event`: time limits, dispatching) and
how many jobs it runs at once (:meth:`Supervised._capacity_locked`).
"""

from __future__ import annotations

import logging
import math
import queue
import threading
from collections import deque
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

from . import files
from .recovery import requeue_or_fail
from .store import Job, JobStatus, JobStore

if TYPE_CHECKING:
    from .worker import WorkerConfig

log = logging.getLogger("featdet.service.executor")

#: Called in the supervisor thread once a job reached a final status through the executor.
FinishedHook = Callable[[Job], None]


class QueueFull(Exception):
    """The job queue is full; retry after ``retry_after`` seconds."""

    def __init__(self, retry_after: int, limit: int):
        super().__init__(f"queue full ({limit} jobs)")
        self.retry_after = retry_after
        self.limit = limit


class ExecutorStopped(Exception):
    """The executor is not running (starting up or shutting down)."""


class Supervised:
    """Base of the executors: the queue of jobs and the supervisor thread with its events.

    Events are tuples, ``(kind, ...)``: ``("stop",)`` ends the loop after
    :meth:`_stop_all`; ``("tick",)`` comes every :attr:`TICK_S` without events; any
    other kind goes to :meth:`_handle`. Subclasses call :meth:`_init_supervisor` in
    their ``__init__``.
    """

    TICK_S = 0.25
    #: The supervisor thread's name (and what its errors are logged as).
    THREAD_NAME = "featdet-executor"

    def _init_supervisor(
        self,
        store: JobStore,
        config: WorkerConfig,
        jobs_dir: Path,
        *,
        max_queue: int,
        job_timeout_s: float,
        on_finished: FinishedHook | None,
        need: Callable[[Job], int | None] | None,
        max_attempts: int,
    ) -> None:
        self.store = store
        self.config = config
        self.jobs_dir = jobs_dir
        self.max_queue = max_queue
        self.job_timeout_s = job_timeout_s
        self.max_attempts = max_attempts  # a graceful stop queues a job again while it has attempts left
        self._need = need or (lambda job: None)
        self._on_finished = on_finished
        self._events: queue.Queue[tuple] = queue.Queue()
        self._thread: threading.Thread | None = None
        self._lock = threading.Lock()  # guards _pending, _accepting and what stats() reads
        self._pending: deque[str] = deque()  # queued job ids, first in, first out
        self._accepting = False
        self._mean_s: float | None = None  # running mean job duration, for Retry-After

    # -- the subclass's part ------------------------------------------------------------
    def _handle(self, event: tuple) -> None:
        raise NotImplementedError

    def _after_event(self) -> None:
        """Run after every event (and tick): check deadlines, start what can start."""
        raise NotImplementedError

    def _stop_all(self) -> None:
        raise NotImplementedError

    def _capacity_locked(self) -> int:
        """How many jobs run at once (worker processes, or the cluster's threads)."""
        raise NotImplementedError

    def _running_locked(self) -> int:
        """How many jobs are handed over to workers."""
        raise NotImplementedError

    # -- shared ---------------------------------------------------------------------------
    def submit(self, job_id: str, *, recovered: bool = False) -> None:
        with self._lock:
            if not self._accepting:
                raise ExecutorStopped("the executor is not running")
            limit = self._capacity_locked() + self.max_queue
            if not recovered and len(self._pending) + self._running_locked() >= limit:
                raise QueueFull(self._retry_after_locked(), limit)
            self._pending.append(job_id)
        self._events.put(("wake",))

    def cancel(self, job_id: str) -> None:
        self._events.put(("cancel", job_id))

    def _start_supervisor(self) -> None:
        """Accept jobs from now on, and start the supervisor thread."""
        with self._lock:
            self._accepting = True
        self._thread = threading.Thread(target=self._run, name=self.THREAD_NAME, daemon=True)
        self._thread.start()

    def _stop_supervisor(self, timeout: float = 30.0) -> None:
        """Stop accepting jobs, then let the supervisor stop everything and end."""
        with self._lock:
            self._accepting = False
        if self._thread is not None:
            self._events.put(("stop",))
            self._thread.join(timeout=timeout)
            self._thread = None

    def _run(self) -> None:
        while True:
            try:
                event = self._events.get(timeout=self.TICK_S)
            except queue.Empty:
                event = ("tick",)
            try:
                if event[0] == "stop":
                    self._stop_all()
                    return
                self._handle(event)
                self._after_event()
            except Exception:  # the supervisor must survive anything
                log.exception("%s supervisor error on %r", self.THREAD_NAME, event)

    def _finished(self, job_id: str) -> None:
        if self._on_finished is None:
            return
        job = self.store.get(job_id)
        if job is not None and job.status.finished:
            try:
                self._on_finished(job)
            except Exception:
                log.exception("on_finished hook failed for job %s", job_id)

    def _cancel_queued(self, job_id: str) -> bool:
        """Drop ``job_id`` from the queue with its files; False if it was not queued."""
        with self._lock:
            queued = job_id in self._pending
            if queued:
                self._pending.remove(job_id)
        if queued:
            files.remove_job_files(self.jobs_dir, job_id)
            self._finished(job_id)
        return queued

    def _refuse(self, job: Job, message: str) -> None:
        """Fail a queued job that can never run here (more memory than there is)."""
        if self.store.finish(job.job_id, JobStatus.failed, message, from_status=[JobStatus.accepted]):
            log.warning("job %s: %s", job.job_id, message)
        files.remove_results(job.result_dir)
        self._finished(job.job_id)

    def _time_out(self, job_id: str) -> None:
        self.store.finish(job_id, JobStatus.failed,
                          f"The job ran longer than the time limit of {self.job_timeout_s:g} s "
                          "(FEATDET_JOB_TIMEOUT) and was stopped.")

    def _internal_error(self, job_id: str, exc: BaseException) -> str:
        """The failure message of a job whose task raised ``exc`` (logged as an error)."""
        message = f"Internal error: the job could not be run ({type(exc).__name__}: {exc})."
        log.error("job %s: %s", job_id, message)
        return message

    def _requeue_interrupted(self, job: Job) -> None:
        """A job running when the service stopped: queued again while it has attempts left."""
        requeue_or_fail(self.store, job, self.max_attempts,
                        "Queued again: the service stopped while this job was running.",
                        "The service stopped while this job was running; submit it again.")

    def _after_task(self, job_id: str) -> None:
        """Files of a job after its task: all of them if dismissed, the results if failed;
        a success's duration goes into the Retry-After estimate."""
        job = self.store.get(job_id)
        if job is None:
            return
        if job.status == JobStatus.dismissed:
            files.remove_job_files(self.jobs_dir, job_id)
        elif job.status == JobStatus.failed:
            files.remove_results(job.result_dir)
        elif job.status == JobStatus.successful and job.duration_s is not None:
            d = job.duration_s
            self._mean_s = d if self._mean_s is None else 0.8 * self._mean_s + 0.2 * d

    def _retry_after_locked(self) -> int:
        # Seconds until a place is likely to free up: with every worker busy, one
        # finishes about every mean/capacity seconds (5 s until a job has been timed).
        mean = self._mean_s if self._mean_s is not None else 5.0
        return int(min(3600, max(1, math.ceil(mean / max(1, self._capacity_locked())))))

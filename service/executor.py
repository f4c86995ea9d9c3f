"""Running jobs: the :class:`Executor` interface and its local process-pool implementation.

The API talks to an ``Executor`` only through ``submit`` / ``cancel`` / ``stats`` /
``start`` / ``shutdown``; the cluster executor (:mod:`service.dask_executor`)
implements the same five methods.  The local pool's workers report progress and final
status to the job store, so this executor itself only decides *when* a job runs and
*when it must be stopped*.

:class:`LocalProcessExecutor` design
-------------------------------------
* ``workers`` slots, each a ``ProcessPoolExecutor(max_workers=1)`` with a warm,
  long-lived worker process.  One pool per slot (rather than one pool of N) means a
  worker that crashes, or that we kill, breaks only its own pool: the jobs in the
  other slots are untouched, and the slot gets a fresh pool.
* A bounded FIFO of job ids waits for free slots; ``submit`` refuses with
  :class:`QueueFull` once ``workers + max_queue`` jobs are unfinished.
* Cancelling a queued job drops it from the FIFO; cancelling a running job, or
  hitting the time limit, kills that slot's worker process (SIGKILL): immediate, and
  nothing the job might still write is kept (its files are removed).
* One supervisor thread owns the slots and handles every event (submit, cancel,
  job done, warm-up done, time-outs), so no state is shared between callbacks.
* Memory-aware admission (optional ``gate``): the job at the head of the queue starts
  only when its estimated memory fits beside what the running jobs have reserved
  (:mod:`service.admission`); otherwise it waits there, first in, first out.
"""

from __future__ import annotations

import logging
import multiprocessing
import os
import signal
import time
from collections.abc import Callable
from concurrent.futures import Future, ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

from . import files
from .admission import Decision, MemoryGate, Reservation, Verdict
from .store import Job, JobStatus, JobStore
from .supervisor import ExecutorStopped, FinishedHook, QueueFull, Supervised  # noqa: F401 (re-exported)
from .worker import WorkerConfig, init_worker, run_job, warm_up

log = logging.getLogger("featdet.service.executor")

_KILL = getattr(signal, "SIGKILL", signal.SIGTERM)


@dataclass(frozen=True)
class ExecutorStats:
    workers: int  # configured worker processes
    live_workers: int  # warm and able to take a job
    busy: int  # jobs handed to a worker
    queued: int  # jobs waiting for a worker
    accepting: bool  # started and not shutting down
    reserved_bytes: int = 0  # estimated memory of the running jobs
    waiting_for_memory: bool = False  # the queue's head waits for memory, not for a worker
    retry_after_s: int = 5  # seconds until a place in the queue is likely to free up
    executor: str = "local"  # "local" (this machine's pool) or "dask"
    cluster: str | None = None  # the Dask scheduler's address
    worker_jobs: tuple[tuple[str, int], ...] = ()  # (worker, jobs it runs now) for every live worker
    cluster_error: str | None = None  # why the cluster cannot be reached, if it cannot
    max_job_bytes: int | None = None  # most memory one job can get (a cluster's largest MEMORY resource)


class Executor(Protocol):
    """Runs jobs from the store.  Implementations must be thread-safe."""

    def start(self) -> None: ...

    def submit(self, job_id: str, *, recovered: bool = False) -> None:
        """Queue an ``accepted`` job; raise :class:`QueueFull` (unless ``recovered``) or
        :class:`ExecutorStopped`."""
        ...

    def cancel(self, job_id: str) -> None:
        """Stop a job the caller has already marked ``dismissed`` in the store."""
        ...

    def stats(self) -> ExecutorStats: ...

    def shutdown(self) -> None:
        """Stop workers; running jobs are queued again while they have attempts left (else
        failed), queued ones stay ``accepted``."""
        ...




@dataclass
class _Slot:
    index: int
    generation: int = 0
    pool: ProcessPoolExecutor | None = None
    pid: int | None = None  # the worker's pid once warm
    # Its multiprocessing.Process, kept once warm: the pool drops its own reference when it
    # breaks, and the exit status that names a kill would be lost with it.
    process: multiprocessing.process.BaseProcess | None = None
    warm_future: Future | None = None
    job_id: str | None = None
    future: Future | None = None
    deadline: float = float("inf")
    warm_failures: int = 0
    retry_at: float = 0.0
    idle_rss: int | None = None  # the warm worker's resident memory before any job
    reserved: int = 0  # the running job's estimated memory


def default_mp_context() -> multiprocessing.context.BaseContext:
    # forkserver: new workers fork from a clean server process that has already
    # imported NumPy/SciPy/featdet, so replacing a killed worker is cheap; spawn
    # where forkserver does not exist.  Never plain fork: the API process has threads.
    if "forkserver" in multiprocessing.get_all_start_methods():
        ctx = multiprocessing.get_context("forkserver")
        ctx.set_forkserver_preload(["service.worker", "featdet", "featdet.io", "featdet.metrics"])
        return ctx
    return multiprocessing.get_context("spawn")


class LocalProcessExecutor(Supervised):
    """:class:`Executor` over local worker processes (see the module docstring)."""

    THREAD_NAME = "featdet-executor"

    def __init__(
        self,
        store: JobStore,
        config: WorkerConfig,
        jobs_dir: Path,
        *,
        workers: int,
        max_queue: int,
        job_timeout_s: float,
        task: Callable[[WorkerConfig, str], str] = run_job,
        warm: Callable[[int], int] = warm_up,
        warm_processes: int = 1,
        mp_context: multiprocessing.context.BaseContext | None = None,
        on_finished: FinishedHook | None = None,
        initializer: Callable[..., None] | None = init_worker,
        initargs: tuple = (),
        gate: MemoryGate | None = None,
        need: Callable[[Job], int | None] | None = None,
        max_attempts: int = 1,
    ):
        self._init_supervisor(store, config, jobs_dir, max_queue=max_queue, job_timeout_s=job_timeout_s,
                              on_finished=on_finished, need=need, max_attempts=max_attempts)
        self.workers = workers
        self._task = task
        self._warm = warm
        self._warm_processes = max(int(warm_processes), 1)
        self._ctx = mp_context or default_mp_context()
        self._initializer = initializer
        self._initargs = initargs
        self._gate = gate
        self._needs: dict[str, int | None] = {}  # job id -> estimate, computed once
        self._waiting: str | None = None  # id of the queue's head while it waits for memory
        self._busy = 0  # under _lock, as _live
        self._live = 0
        self._slots = [_Slot(i) for i in range(workers)]

    # -- Executor interface (any thread) ------------------------------------------
    def start(self) -> None:
        # One worker first: on a fresh install it compiles the Numba kernels and caches
        # them; the others start when it is warm and only load them (instead of each
        # compiling the same code at once).
        # That first worker is the machine's one warm-up: it may compile on every core
        # (warm_processes), the others not started yet. Every later start (the other slots, a
        # restarted worker beside running jobs) loads the cache alone (processes 1): N workers
        # each starting N compilers would compete with the jobs, for a cache that is warm.
        self._new_pool(self._slots[0], warm_processes=self._warm_processes)
        for slot in self._slots[1:]:
            slot.retry_at = float("inf")  # see _release_waiting
        self._start_supervisor()

    def stats(self) -> ExecutorStats:
        with self._lock:
            return ExecutorStats(self.workers, self._live, self._busy, len(self._pending), self._accepting,
                                 sum(s.reserved for s in self._slots if s.job_id is not None),
                                 self._waiting is not None, self._retry_after_locked(),
                                 worker_jobs=tuple((f"local pid {s.pid}", int(s.job_id is not None))
                                                   for s in self._slots if s.pid is not None))

    def shutdown(self) -> None:
        self._stop_supervisor()

    def _capacity_locked(self) -> int:
        return self.workers

    def _running_locked(self) -> int:
        return self._busy

    # -- supervisor thread (service.supervisor.Supervised runs the loop) -------------
    def _after_event(self) -> None:
        self._check_slots()
        self._dispatch()

    def _handle(self, event: tuple) -> None:
        kind = event[0]
        if kind == "done":
            _, index, generation = event
            slot = self._slots[index]
            if generation == slot.generation:
                self._job_done(slot)
        elif kind == "warm":
            _, index, generation = event
            slot = self._slots[index]
            if generation == slot.generation:
                self._warm_done(slot)
        elif kind == "cancel":
            self._cancel(event[1])

    def _new_pool(self, slot: _Slot, warm_processes: int = 1) -> None:
        if slot.pool is not None:
            slot.pool.shutdown(wait=False, cancel_futures=True)
        if slot.pid is not None:
            with self._lock:
                self._live -= 1
        slot.generation += 1
        slot.pid, slot.idle_rss, slot.process = None, None, None
        slot.pool = ProcessPoolExecutor(max_workers=1, mp_context=self._ctx,
                                        initializer=self._initializer, initargs=self._initargs)
        generation, index = slot.generation, slot.index
        slot.warm_future = slot.pool.submit(self._warm, warm_processes)
        slot.warm_future.add_done_callback(lambda _f: self._events.put(("warm", index, generation)))

    def _warm_done(self, slot: _Slot) -> None:
        assert slot.warm_future is not None
        exc = slot.warm_future.exception()
        self._release_waiting()
        if exc is None:
            slot.pid = int(slot.warm_future.result())
            slot.idle_rss = self._gate_rss(slot.pid)
            slot.process = (getattr(slot.pool, "_processes", None) or {}).get(slot.pid)  # private: best effort
            slot.warm_failures = 0
            with self._lock:
                self._live += 1
            return
        # A worker that cannot even start (broken install, no memory): retry with
        # back-off; /ready reports the pool unusable meanwhile.
        slot.warm_failures += 1
        delay = min(60.0, 2.0**slot.warm_failures)
        log.error("worker %d failed to start (%s: %s); retrying in %.0f s",
                  slot.index, type(exc).__name__, exc, delay)
        if slot.pool is not None:
            slot.pool.shutdown(wait=False, cancel_futures=True)
        slot.pool, slot.retry_at = None, time.monotonic() + delay

    def _release_waiting(self) -> None:
        """Start the workers held back until the first one had warmed up (see start)."""
        for slot in self._slots:
            if slot.pool is None and slot.retry_at == float("inf"):
                slot.retry_at = 0.0
                self._new_pool(slot)

    def _check_slots(self) -> None:
        now = time.monotonic()
        for slot in self._slots:
            if slot.job_id is not None and now > slot.deadline:
                self._time_out(slot.job_id)
                slot.deadline = float("inf")
                self._kill(slot)
            elif slot.pool is None and now >= slot.retry_at:
                self._new_pool(slot)

    def _dispatch(self) -> None:
        while True:
            slot = next((s for s in self._slots
                         if s.pool is not None and s.pid is not None and s.job_id is None), None)
            if slot is None:
                return
            job = self._head_job()
            if job is None:
                self._waiting = None
                return
            decision = self._admit(job)
            if decision.verdict == Verdict.wait:
                if self._waiting != job.job_id:  # log once per job
                    log.info("job %s waits for memory: %s", job.job_id, decision.reason)
                self._waiting = job.job_id
                return
            self._waiting = None
            with self._lock:
                if not self._pending or self._pending[0] != job.job_id:
                    continue  # cancelled meanwhile
                self._pending.popleft()
            need = self._needs.pop(job.job_id, None) or 0
            if decision.verdict == Verdict.never:
                self._refuse(job, decision.reason)
                continue
            self._start(slot, job.job_id, need)

    def _start(self, slot: _Slot, job_id: str, need: int) -> None:
        try:
            fut = slot.pool.submit(self._task, self.config, job_id)
        except (BrokenProcessPool, RuntimeError):
            # The idle worker died: put the job back first in line, renew the slot.
            with self._lock:
                self._pending.appendleft(job_id)
            self._needs[job_id] = need
            self._new_pool(slot)
            return
        generation, index = slot.generation, slot.index
        slot.job_id, slot.future, slot.reserved = job_id, fut, need
        slot.deadline = time.monotonic() + self.job_timeout_s
        with self._lock:
            self._busy += 1
        fut.add_done_callback(lambda _f: self._events.put(("done", index, generation)))

    def _admit(self, job: Job) -> Decision:
        if self._gate is None:
            return Decision(Verdict.start, None, "no memory admission")
        if job.job_id not in self._needs:
            self._needs[job.job_id] = self._need(job)
        running = [Reservation(s.reserved, s.pid, s.idle_rss) for s in self._slots if s.job_id is not None]
        return self._gate.decide(self._needs[job.job_id], running)

    def _gate_rss(self, pid: int | None) -> int | None:
        return self._gate.rss(pid) if self._gate is not None else None

    def _head_job(self) -> Job | None:
        """The first queued job still ``accepted`` (left in the queue); stale ids are dropped."""
        while True:
            with self._lock:
                if not self._pending:
                    return None
                job_id = self._pending[0]
            job = self.store.get(job_id)
            if job is not None and job.status == JobStatus.accepted:
                return job
            with self._lock:
                if self._pending and self._pending[0] == job_id:
                    self._pending.popleft()
            self._needs.pop(job_id, None)
            if job is not None and job.status == JobStatus.dismissed:
                files.remove_job_files(self.jobs_dir, job_id)

    def _cancel(self, job_id: str) -> None:
        if self._cancel_queued(job_id):
            self._needs.pop(job_id, None)
            return
        for slot in self._slots:
            if slot.job_id == job_id:
                self._kill(slot)  # its done event cleans up

    def _kill(self, slot: _Slot) -> None:
        if slot.pid is not None:
            try:
                os.kill(slot.pid, _KILL)
            except ProcessLookupError:
                pass

    def _job_done(self, slot: _Slot) -> None:
        job_id, fut = slot.job_id, slot.future
        assert job_id is not None and fut is not None
        slot.job_id, slot.future, slot.deadline, slot.reserved = None, None, float("inf"), 0
        with self._lock:
            self._busy -= 1
        exc = fut.exception()
        try:
            self._record_end(slot, job_id, exc)
        finally:
            if isinstance(exc, BrokenProcessPool):
                self._new_pool(slot)
        self._finished(job_id)

    def _record_end(self, slot: _Slot, job_id: str, exc: BaseException | None) -> None:
        if exc is not None:
            if isinstance(exc, BrokenProcessPool):
                message = self._death_message(slot)
                log.warning("job %s: %s", job_id, message)
            else:
                message = self._internal_error(job_id, exc)
            self.store.finish(job_id, JobStatus.failed, message)
        self._after_task(job_id)

    @staticmethod
    def _death_message(slot: _Slot) -> str:
        """Why the slot's worker died, as precisely as its exit status tells."""
        code = None
        try:  # the Process kept when the worker became warm, else the pool's own
            procs = getattr(slot.pool, "_processes", None) or {}
            proc = slot.process or (procs.get(slot.pid) if slot.pid is not None else None)
            # The broken pool's manager thread joins its processes too, and two threads
            # polling one forkserver Process race for its status (the loser reads EOF and
            # records 255): let that thread finish first (bounded: the supervisor must not
            # hang on it), then read the status it cached.
            manager = getattr(slot.pool, "_executor_manager_thread", None)
            if manager is not None and manager.is_alive():
                manager.join(timeout=5.0)
            if proc is not None:
                proc.join(timeout=1.0)
                code = proc.exitcode
        except Exception:
            code = None
        if code is not None and code < 0:
            try:
                name = signal.Signals(-code).name
            except ValueError:
                name = f"signal {-code}"
            why = ("killed by SIGKILL: the out-of-memory killer or an operator"
                   if -code == getattr(signal, "SIGKILL", 9) else f"killed by {name}")
        elif code is not None:
            why = f"exit status {code}"
        else:
            why = "it may have run out of memory"
        return (f"The worker process running this job exited unexpectedly ({why}); the job was "
                "stopped and a fresh worker took its place. Other jobs are not affected; submit it again.")

    def _stop_all(self) -> None:
        # Stop the running jobs' workers first, so none of them writes after we decide.
        interrupted = [slot.job_id for slot in self._slots if slot.job_id is not None]
        for slot in self._slots:
            if slot.job_id is not None:
                self._kill(slot)
        for slot in self._slots:
            if slot.pool is not None:
                slot.pool.shutdown(wait=True, cancel_futures=True)
                slot.pool = None
        for job_id in interrupted:
            job = self.store.get(job_id)
            if job is None or job.status != JobStatus.running:
                continue  # it finished (or was dismissed) before its worker stopped
            self._requeue_interrupted(job)
        with self._lock:
            self._live = 0
            self._busy = 0

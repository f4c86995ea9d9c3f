"""Running jobs on a Dask cluster: :class:`DaskExecutor`, the second :class:`~service.executor.Executor`.

``featdet serve --executor dask --dask-scheduler tcp://HOST:PORT``.  The service keeps
what the local pool keeps (the job store, the FIFO of queued jobs, ``QueueFull``, the
time limit); the cluster's workers run the jobs.  Needs ``distributed`` (the
``cluster`` extra) and a data dir every worker reads and writes at the same path.

How a job runs
--------------
* The service hands a job to Dask only when a worker thread is free (the workers'
  ``nthreads`` summed, minus our tasks in flight), so the queue stays first in, first
  out, a queued job is cancelled without Dask, and Dask places each task on an idle
  worker.  The task is :func:`run_remote` on a :class:`~service.worker.JobSpec`
  (paths and parameters, never arrays), with the job's estimated memory as the Dask
  resource ``MEMORY`` when the workers declare it (``dask worker --resources
  MEMORY=<bytes>``): Dask's scheduler does the admission the local ``MemoryGate`` does.
* Only the service writes the job store (SQLite must not be shared over a network
  file system).  The worker logs ``start``, ``progress`` and ``end`` events on the
  topic :data:`TOPIC` (``Worker.log_event``); the service subscribes to it, and takes
  the outcome from the future's result (a small dict).  One supervisor thread handles
  every event, so no state is shared between callbacks.
* A lost worker (the scheduler's ``remove-worker`` event, or a start elsewhere seen
  first): the job is queued again while it has been started fewer than
  ``FEATDET_JOB_ATTEMPTS`` times (Dask reschedules the task itself), else failed with a
  message naming the worker, and its task cancelled.  Dask's ``KilledWorker`` (past
  ``distributed.scheduler.allowed-failures``) fails it naming the last worker.  A job
  is never left ``running`` on a worker that is gone.
* A task may run twice (a worker cut off but not dead): every attempt writes its own
  scratch directory, publishing is one rename that only the first attempt makes
  (:func:`service.files.publish_results`), and every status change is compare-and-set.
* Cancel (DELETE, the time limit, shutdown): a Dask ``Event`` per task, checked at every
  progress report of the task (between stages and inside long ones), so the worker
  thread is free within a stage; the future is cancelled only after
  :attr:`DaskExecutor.CANCEL_GRACE_S` without the task's end, because ``Future.cancel``
  alone leaves a running task running while the scheduler shows its worker idle.
* Sub-tasks: the task's :class:`~service.worker.TaskContext` ``map`` runs sub-tasks on
  the same cluster (``worker_client``: the parent's thread secedes while they run), so
  a job split into tiles spreads them over the cluster: each tile task reserves its
  estimated memory as ``MEMORY`` when the workers declare it (the job's own worker then
  takes tiles too when its ``MEMORY`` has room beside the job's reservation), else the
  tiles run on the other workers (the job's own holds the whole-cloud arrays, unaccounted
  for; it runs tiles only on a one-worker cluster).
"""

from __future__ import annotations

import logging
import shutil
import threading
import time
import uuid
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from distributed.diagnostics.plugin import WorkerPlugin

from . import files, memory
from .executor import ExecutorStats
from .recovery import requeue_or_fail
from .supervisor import FinishedHook, Supervised
from .store import Job, JobStatus, JobStore
from .worker import JobCancelled, JobSpec, TaskContext, WorkerConfig, failure_message, run_task

log = logging.getLogger("featdet.service.executor")

#: Dask event topic of the task events (start, progress, end) workers log for the service.
TOPIC = "featdet-jobs"
#: The worker resource the memory estimates are admitted against (``--resources MEMORY=<bytes>``).
MEMORY = "MEMORY"


def cancel_event_name(key: str) -> str:
    """The Dask ``Event`` a task polls to learn it was cancelled (one per submission)."""
    return f"featdet-cancel-{key}"


def worker_label(name: Any, address: str | None) -> str:
    """How a worker is named in job status and messages: ``w1 (tcp://10.0.0.5:4001)``."""
    name = str(name) if name not in (None, "") else None
    if name is None or name == address:
        return str(address)
    return f"{name} ({address})" if address else name


# -- the worker side ----------------------------------------------------------------------
def _cluster_map(fn: Callable[[Any], Any], items: Iterable[Any]) -> Iterator[Any]:
    """TaskContext.map on a Dask worker: sub-tasks on the same cluster, results in order
    as they come (a few in flight: the job holds a few tiles' results, not all, and its
    progress reports, hence its cancel checks, come between tiles); the items (a tiled
    job's tiles) scattered first, not put in the graph (``dask_map``).

    Where the tiles run: when the workers declare ``MEMORY``, each tile task reserves its
    estimate (:func:`service.memory.tile_task_bytes`) and runs on any worker with room for
    it, this one included (whose room is its ``MEMORY`` less this job's own reservation,
    which the seceded task keeps); else on the other workers while there are any (this one
    holds the job's whole-cloud arrays, and nothing would account for a tile beside them).
    """
    from distributed import get_worker, worker_client
    from featdet.tiling import dask_map

    from .memory import tile_task_bytes

    worker = get_worker()
    own = worker.address
    state = getattr(worker, "state", None)
    ts = state.tasks.get(worker.get_current_task()) if state is not None else None
    held = float((getattr(ts, "resource_restrictions", None) or {}).get(MEMORY, 0.0))
    with worker_client() as client:  # secedes this thread while the sub-tasks run
        yield from dask_map(client, exclude=(own,), memory=tile_task_bytes, reserved={own: held})(fn, items)


def run_remote(spec: JobSpec) -> dict[str, Any]:
    """The Dask task of one job: :func:`service.worker.run_task` with reports as Dask events.

    Returns ``{"status": "successful"|"failed"|"cancelled", "message", "worker", "address"}``;
    never raises for a failure of the job itself (that is its outcome).
    """
    from distributed import Event, get_worker

    worker = get_worker()
    key = worker.get_current_task()
    name, address = str(worker.name), worker.address

    def emit(action: str, **fields: Any) -> None:
        # The scheduler overwrites "worker" with the worker's address: the name goes in "name".
        worker.log_event(TOPIC, {"job": spec.job_id, "key": str(key), "action": action,
                                 "name": name, "address": address, **fields})

    emit("start")
    cancel = Event(cancel_event_name(str(key)))
    last = {"p": -1, "message": "", "checked": 0.0, "cancelled": False}

    def cancelled() -> bool:
        # One round trip to the scheduler, at most every 0.2 s (reports come per stage).
        now = time.monotonic()
        if not last["cancelled"] and now - last["checked"] >= 0.2:
            last["checked"] = now
            last["cancelled"] = bool(cancel.is_set())
        return bool(last["cancelled"])

    def report(progress: float, message: str) -> None:
        p = int(progress)
        if p != last["p"] or message != last["message"]:
            last.update(p=p, message=message)
            emit("progress", progress=p, message=message)

    tag = uuid.uuid4().hex[:12]
    ctx = TaskContext(report, cancelled, _cluster_map, scratch_tag=tag)
    try:
        message = run_task(spec, ctx)
        status = "successful"
    except JobCancelled:
        status, message = "cancelled", "Cancelled."
    except Exception as exc:  # the job's failure is its outcome, not the task's
        status, message = "failed", failure_message(exc)
    finally:
        # Only this attempt's scratch: another attempt may be writing (or have published).
        shutil.rmtree(files.partial_result_dir(Path(spec.result_dir), tag), ignore_errors=True)
    emit("end", status=status)
    return {"status": status, "message": message, "worker": name, "address": address}


class WarmUp(WorkerPlugin):
    """Worker plugin: load featdet and its compiled kernels when a worker joins, in a thread
    (a cold Numba cache compiles for a minute; the worker's event loop must not wait)."""

    name = "featdet-warm-up"
    idempotent = True

    def setup(self, worker: Any) -> None:
        from .worker import warm_up

        # Serial (processes 1): a machine may run several Dask workers (--nworkers), each joining and
        # warming at once, some already running tasks; N workers each starting N compilers would
        # oversubscribe the cores. The image's cache is compiled at build time on every core (Dockerfile).
        threading.Thread(target=warm_up, name="featdet-warm-up", daemon=True).start()


# -- the service side ---------------------------------------------------------------------
@dataclass
class _Run:
    """A job handed to Dask (one submission; a rescheduled task keeps its key)."""

    job_id: str
    key: str
    future: Any
    need: int
    address: str | None = None  # the worker it runs on, once its start event came
    name: str | None = None
    deadline: float = float("inf")
    cancel_at: float | None = None  # cancel requested at (monotonic)
    ended: bool = False  # the worker logged the task's end (its thread is free)

    @property
    def label(self) -> str:
        return worker_label(self.name, self.address)


class DaskExecutor(Supervised):
    """:class:`~service.executor.Executor` on a Dask ``distributed`` cluster (see the module docstring)."""

    THREAD_NAME = "featdet-dask-executor"
    REFRESH_S = 1.0  # how often the scheduler's worker list is read
    CANCEL_GRACE_S = 10.0  # a cancelled task that has not ended by then: Future.cancel

    def __init__(
        self,
        store: JobStore,
        config: WorkerConfig,
        jobs_dir: Path,
        *,
        scheduler: str,
        max_queue: int,
        job_timeout_s: float,
        on_finished: FinishedHook | None = None,
        need: Callable[[Job], int | None] | None = None,
        max_attempts: int = 1,
        connect_timeout_s: float | None = None,
    ):
        self._init_supervisor(store, config, jobs_dir, max_queue=max_queue, job_timeout_s=job_timeout_s,
                              on_finished=on_finished, need=need, max_attempts=max_attempts)
        self.scheduler = scheduler
        self.connect_timeout_s = connect_timeout_s
        self.client: Any = None  # the distributed.Client, once started
        self._runs: dict[str, _Run] = {}  # under _lock, as _workers and _cluster_error
        self._workers: dict[str, dict[str, Any]] = {}  # address -> scheduler_info entry
        self._refreshed = 0.0
        self._cluster_error: str | None = None

    # -- Executor interface (any thread) ----------------------------------------------
    def start(self) -> None:
        from distributed import Client

        try:
            # None: Dask's own setting (distributed.comm.timeouts.connect, 30 s unless
            # DASK_DISTRIBUTED__COMM__TIMEOUTS__CONNECT says otherwise).
            timeout = {} if self.connect_timeout_s is None else {"timeout": self.connect_timeout_s}
            self.client = Client(self.scheduler, set_as_default=False, **timeout)
        except (OSError, TimeoutError) as exc:
            raise RuntimeError(f"cannot connect to the Dask scheduler at {self.scheduler} "
                               f"(FEATDET_DASK_SCHEDULER): {exc}") from exc
        self.client.subscribe_topic(TOPIC, lambda event: self._events.put(("task", event[1])))
        self.client.subscribe_topic("all", self._on_cluster_event)
        try:
            self.client.register_plugin(WarmUp(), name=WarmUp.name)
        except Exception as exc:  # only a head start for the first job
            log.warning("could not register the warm-up plugin on the Dask workers: %s", exc)
        self._refresh(force=True)
        self._start_supervisor()
        log.info("Dask executor: scheduler %s, %d workers", self.scheduler, len(self._workers))

    def stats(self) -> ExecutorStats:
        with self._lock:
            slots = self._capacity_locked()
            started = [r for r in self._runs.values() if r.address is not None]
            by_worker = {worker_label(w.get("name"), a): 0 for a, w in self._workers.items()}
            for r in started:
                by_worker[r.label] = by_worker.get(r.label, 0) + 1
            return ExecutorStats(
                workers=slots, live_workers=slots, busy=len(started),
                queued=len(self._pending) + len(self._runs) - len(started), accepting=self._accepting,
                reserved_bytes=sum(r.need for r in started), waiting_for_memory=False,
                retry_after_s=self._retry_after_locked(), executor="dask", cluster=self.scheduler,
                worker_jobs=tuple(sorted(by_worker.items())), cluster_error=self._cluster_error,
                max_job_bytes=int(max(offered)) if (offered := self._memory_offered_locked()) else None,
            )

    def shutdown(self) -> None:
        self._stop_supervisor()
        if self.client is not None:
            try:
                self.client.close(timeout=10)
            except Exception:
                log.exception("closing the Dask client")
            self.client = None

    # -- callbacks (the client's event loop): only enqueue ------------------------------
    def _on_cluster_event(self, event: tuple) -> None:
        msg = event[1]
        if isinstance(msg, dict) and msg.get("action") == "remove-worker":
            self._events.put(("lost", msg.get("worker")))

    # -- supervisor thread (service.supervisor.Supervised runs the loop) -----------------
    def _after_event(self) -> None:
        self._refresh()
        self._check_runs()
        self._dispatch()

    def _handle(self, event: tuple) -> None:
        kind = event[0]
        if kind == "task":
            self._task_event(event[1])
        elif kind == "done":
            self._done(event[1], event[2])
        elif kind == "lost":
            self._refresh(force=True)
            for run in list(self._runs.values()):
                if run.address is not None and run.address == event[1]:
                    self._worker_lost(run)
        elif kind == "cancel":
            self._cancel(event[1])

    def _refresh(self, force: bool = False) -> None:
        now = time.monotonic()
        if not force and now - self._refreshed < self.REFRESH_S:
            return
        self._refreshed = now
        try:
            workers = dict(self.client.scheduler_info(n_workers=-1).get("workers", {}))
            error = None
        except Exception as exc:  # the scheduler is unreachable: no workers until it is back
            workers, error = {}, f"{type(exc).__name__}: {exc}"
        with self._lock:
            self._workers, self._cluster_error = workers, error
        for run in list(self._runs.values()):  # a removal event we missed (reconnect)
            if run.address is not None and not run.ended and run.address not in workers and error is None:
                self._worker_lost(run)

    def _capacity_locked(self) -> int:
        return sum(int(w.get("nthreads", 1)) for w in self._workers.values())  # the workers' threads

    def _running_locked(self) -> int:
        return len(self._runs)

    def _memory_offered(self) -> list[float]:
        with self._lock:
            return self._memory_offered_locked()

    def _memory_offered_locked(self) -> list[float]:
        """The MEMORY resource of each worker that declares one."""
        return [float(w["resources"][MEMORY]) for w in self._workers.values()
                if MEMORY in (w.get("resources") or {})]

    def _dispatch(self) -> None:
        while True:
            with self._lock:
                free = self._capacity_locked() - sum(1 for r in self._runs.values() if not r.ended)
                if free <= 0 or not self._pending:
                    return
                job_id = self._pending.popleft()
            job = self.store.get(job_id)
            if job is None or job.status != JobStatus.accepted:
                if job is not None and job.status == JobStatus.dismissed:
                    files.remove_job_files(self.jobs_dir, job_id)
                continue
            self._submit(job)

    def _submit(self, job: Job) -> None:
        need = int(self._need(job) or 0)
        offered = self._memory_offered()
        resources = None
        if offered:
            if need > max(offered):
                self._refuse(job, f"The job would need about {need / 1e6:,.0f} MB of memory, more than any "
                             f"Dask worker offers (largest MEMORY resource: {max(offered) / 1e6:,.0f} MB); "
                             f"{memory.remedy(job.params)}, or start a worker with more memory.")
                return
            resources = {MEMORY: max(need, 1)}
        key = f"featdet-{job.job_id}-{uuid.uuid4().hex[:8]}"
        spec = JobSpec.of(job, self.config)
        future = self.client.submit(run_remote, spec, key=key, pure=False, retries=0, resources=resources)
        with self._lock:
            self._runs[job.job_id] = _Run(job.job_id, key, future, need)
        job_id = job.job_id
        future.add_done_callback(lambda _f: self._events.put(("done", job_id, key)))

    def _task_event(self, msg: dict[str, Any]) -> None:
        run = self._runs.get(msg.get("job", ""))
        if run is None or run.key != msg.get("key"):
            return  # an earlier submission's (or another service's) task
        action = msg.get("action")
        if action == "start":
            address, name = msg.get("address"), msg.get("name")
            if run.address is not None and run.address != address and not run.ended:
                self._worker_lost(run)  # started elsewhere before we heard of the loss
                if run.job_id not in self._runs:
                    return
            label = worker_label(name, address)
            with self._lock:
                run.address, run.name, run.ended = address, name, False
            run.deadline = time.monotonic() + self.job_timeout_s
            if not self.store.mark_running(run.job_id, None, label) and run.cancel_at is None:
                job = self.store.get(run.job_id)
                if job is None or job.status != JobStatus.running:  # dismissed or failed meanwhile
                    self._request_cancel(run)
        elif action == "progress":
            self.store.set_progress(run.job_id, int(msg.get("progress", 0)), str(msg.get("message", "")))
        elif action == "end":
            with self._lock:
                run.ended = True  # its worker thread is free: the next job may be handed over

    def _worker_lost(self, run: _Run) -> None:
        """``run``'s worker is gone: queue the job again (Dask reschedules the task) while
        it has attempts left, else fail it naming the worker."""
        label = run.label
        with self._lock:
            run.address, run.name = None, None
        run.deadline = float("inf")
        job = self.store.get(run.job_id)
        if job is None or job.status != JobStatus.running:
            return
        log.warning("job %s: worker %s was lost (attempt %d of %d)", run.job_id, label, job.attempts,
                    self.max_attempts)
        requeued = requeue_or_fail(
            self.store, job, self.max_attempts,
            f"Queued again: the worker running this job, {label}, was lost (attempt {job.attempts} of "
            f"{self.max_attempts}); it starts again on another worker.",
            f"The worker running this job, {label}, was lost, and the job had been started "
            f"{'once' if job.attempts == 1 else f'{job.attempts} times'} (FEATDET_JOB_ATTEMPTS = "
            f"{self.max_attempts}); it was not started again. Submit it again.")
        if not requeued:
            self._request_cancel(run)

    def _cancel(self, job_id: str) -> None:
        if self._cancel_queued(job_id):
            return
        run = self._runs.get(job_id)
        if run is not None:
            self._request_cancel(run)

    def _request_cancel(self, run: _Run) -> None:
        """Ask ``run``'s task to stop at its next report; a task not started yet is cancelled."""
        if run.cancel_at is not None:
            return
        run.cancel_at = time.monotonic()
        run.deadline = float("inf")
        try:
            from distributed import Event

            Event(cancel_event_name(run.key), client=self.client).set()
        except Exception as exc:
            log.warning("job %s: cannot set its cancel event (%s); cancelling its future", run.job_id, exc)
            run.future.cancel()
            return
        if run.address is None:
            run.future.cancel()

    def _check_runs(self) -> None:
        now = time.monotonic()
        for run in list(self._runs.values()):
            if now > run.deadline:
                self._time_out(run.job_id)
                self._request_cancel(run)
            elif run.cancel_at is not None and not run.ended and now - run.cancel_at > self.CANCEL_GRACE_S:
                log.warning("job %s: its task did not stop within %.0f s of being cancelled; cancelling "
                            "the future (the worker thread may stay busy until the task ends)",
                            run.job_id, self.CANCEL_GRACE_S)
                run.cancel_at = float("inf")  # once
                run.future.cancel()

    def _done(self, job_id: str, key: str) -> None:
        run = self._runs.get(job_id)
        if run is None or run.key != key:
            return
        with self._lock:
            del self._runs[job_id]
        fut = run.future
        try:
            self._record_end(run, fut)
        finally:
            self._clear_event(run)
            fut.release()
        job = self.store.get(job_id)
        if job is not None and job.status.finished:
            files.remove_partials(job.result_dir)  # scratch of attempts on lost workers
        elif job is not None and job.status == JobStatus.accepted:
            with self._lock:  # cut off without an outcome (scheduler restarted): first in line again
                self._pending.appendleft(job_id)
        self._finished(job_id)

    def _record_end(self, run: _Run, fut: Any) -> None:
        job_id = run.job_id
        if fut.cancelled():
            job = self.store.get(job_id)
            if run.cancel_at is None and job is not None and job.status == JobStatus.running:
                # Not ours: the scheduler lost the task (restarted, or our connection dropped).
                requeue_or_fail(self.store, job, self.max_attempts,
                                "Queued again: the Dask scheduler lost this job's task.",
                                "The Dask scheduler lost this job's task; it was not started again. "
                                "Submit it again.")
            self._after_task(job_id)
            return
        exc = fut.exception() if fut.status == "error" else None
        if exc is not None:
            from distributed import KilledWorker

            if isinstance(exc, KilledWorker):
                last = exc.last_worker
                label = worker_label(getattr(last, "name", None), getattr(last, "address", None))
                message = (f"The job's worker {label} was lost while running it, and Dask gave up after "
                           f"{exc.allowed_failures + 1} workers died running it "
                           "(distributed.scheduler.allowed-failures); submit it again.")
                log.warning("job %s: %s", job_id, message)
            else:
                message = self._internal_error(job_id, exc)
            self.store.finish(job_id, JobStatus.failed, message)
            self._after_task(job_id)
            return
        try:  # a small dict, still on the worker: gathered now
            result = fut.result(timeout=30)
        except Exception as exc:  # its worker died right after the task ended, say
            message = ("Internal error: the job's outcome could not be read from its worker "
                       f"({type(exc).__name__}: {exc}).")
            log.error("job %s: %s", job_id, message)
            self.store.finish(job_id, JobStatus.failed, message)
            self._after_task(job_id)
            return
        status, message = result.get("status"), str(result.get("message", ""))
        label = worker_label(result.get("worker"), result.get("address"))
        if status == "successful":
            self.store.mark_running(job_id, None, label)  # its start event may not have come yet
            if not self.store.finish(job_id, JobStatus.successful, message, from_status=[JobStatus.running]):
                log.info("job %s finished after it was dismissed or failed; its results are removed", job_id)
        elif status == "failed":
            self.store.mark_running(job_id, None, label)
            self.store.finish(job_id, JobStatus.failed, message, from_status=[JobStatus.running])
        self._after_task(job_id)

    def _clear_event(self, run: _Run) -> None:
        if run.cancel_at is None:
            return
        try:
            from distributed import Event

            Event(cancel_event_name(run.key), client=self.client).clear()  # frees it on the scheduler
        except Exception:
            pass

    def _stop_all(self) -> None:
        for run in list(self._runs.values()):
            self._request_cancel(run)  # free the workers: nobody will wait for these tasks
            job = self.store.get(run.job_id)
            if job is not None and job.status == JobStatus.running:
                self._requeue_interrupted(job)
            run.future.cancel()
        with self._lock:
            self._runs.clear()

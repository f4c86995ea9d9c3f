"""The code that runs in a worker process: one job, from its input file to its result files.

A job reaches the code that runs it as a :class:`JobSpec` (its kind, its files' paths
and its parameters: never arrays) and a :class:`TaskContext` (how to report progress,
whether it was cancelled, how to run sub-tasks); :func:`run_task` is that entry point,
the same for every executor.  The local pool's worker (:func:`run_job`) reads the spec
from the job store and reports to it straight (its own SQLite connection); a cluster
worker (:mod:`service.dask_executor`) never touches the store and reports through the
cluster instead.

Results are written into a scratch directory (``<job>/.results-partial/``, one per
attempt on a cluster) and that directory is renamed to ``<job>/results/`` once every
file in it is complete and synced: a result directory is all there or absent, it is
published once, and a job becomes ``successful`` only after the rename.  A failure at
any point (disk full, the process killed) leaves no result to serve.
"""

from __future__ import annotations

import errno
import io
import json
import logging
import os
import shutil
import sqlite3
import time
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from . import files, memory
from .store import JobStatus, SQLiteJobStore

log = logging.getLogger("featdet.service.worker")

# Progress (0-100) at which each stage starts; detection fills the DETECT range.
READ, DETECT, DETECT_END, SCORE, WRITE = 2, 10, 90, 92, 95

Report = Callable[[float, str], None]

DISK_FULL = ("The server ran out of disk space while writing this job's results; the job "
             "was stopped and no partial result was kept. Retry later.")


@dataclass(frozen=True)
class WorkerConfig:
    """What a worker needs besides the job id (small and picklable)."""

    db_path: str
    data_dir: str
    max_points: int | None = None
    max_job_memory_mb: float = 0.0
    memory_budget_mb: float = 0.0


class JobCancelled(Exception):
    """The job was cancelled (DELETE, time limit, shutdown): raised from the progress
    report, so a task stops between stages and inside long ones."""


def _in_process_map(fn: Callable[[Any], Any], items: Iterable[Any]) -> Iterator[Any]:
    # Lazy: the caller takes (and reports, so checks its cancel) one result at a time.
    return map(fn, items)


@dataclass(frozen=True)
class JobSpec:
    """One job as a task: what to run (``kind``) on which files with which parameters.

    Small and picklable (paths as strings): it is all that crosses a process or network
    boundary; the input is read from, and the results written to, the shared data dir.
    """

    job_id: str
    kind: str
    input_path: str
    result_dir: str
    input_format: str
    params: dict[str, Any] = field(default_factory=dict)
    truth: str | None = None
    max_points: int | None = None
    max_job_memory_mb: float = 0.0
    memory_budget_mb: float = 0.0
    process_id: str = "featdet-detect"  # an id of service.processes.PROCESSES
    options: dict[str, Any] = field(default_factory=dict)  # that process's own inputs

    @classmethod
    def of(cls, job: Any, cfg: WorkerConfig) -> "JobSpec":
        """The spec of a stored job (``job``: :class:`service.store.Job`)."""
        return cls(job.job_id, job_kind(job), str(job.input_path), str(job.result_dir), job.input_format,
                   dict(job.params), job.truth, cfg.max_points, cfg.max_job_memory_mb, cfg.memory_budget_mb,
                   job.process_id, dict(job.options))


@dataclass
class TaskContext:
    """What a running task may ask of whoever runs it.

    ``report(progress, message)``: progress 0-100 and a message for the job's status.
    ``cancelled()``: True once the job must stop; checked at every report, which then
    raises :class:`JobCancelled`.  ``map(fn, items)``: run ``fn`` over ``items`` as
    sub-tasks (in this process here; as tasks of the same cluster under Dask) and return
    the results in order, lazily (an iterable): ``fn`` and the items must be picklable
    and should carry paths, not arrays.  ``scratch_tag``: names this attempt's scratch directory (None: the
    single ``.results-partial``, where one attempt runs at a time).
    """

    report: Report
    cancelled: Callable[[], bool] = lambda: False
    map: Callable[[Callable[[Any], Any], Iterable[Any]], Iterable[Any]] = _in_process_map
    scratch_tag: str | None = None

    def progress(self, progress: float, message: str) -> None:
        if self.cancelled():
            raise JobCancelled(message)
        self.report(progress, message)


#: Task kinds: ``kind -> fn(spec, ctx) -> summary message``.  Every process of
#: ``service.processes.PROCESSES`` (detection, segmentation, lines, ...) runs as the
#: ``detect`` kind: the detection, then the process's runner (``spec.process_id``); a kind
#: of its own is for work that does not start with a detection.
TASKS: dict[str, Callable[[JobSpec, TaskContext], str]] = {}


def job_kind(job: Any) -> str:
    """The task kind of a stored job (every stored job is a detection for now)."""
    return getattr(job, "kind", None) or "detect"


def run_task(spec: JobSpec, ctx: TaskContext) -> str:
    """Run one job's task; return its summary message.  Raises what the task raises
    (:class:`JobCancelled` when cancelled); the caller turns it into the job's status."""
    try:
        task = TASKS[spec.kind]
    except KeyError:
        raise ValueError(f"unknown job kind {spec.kind!r} (known: {', '.join(sorted(TASKS))})") from None
    return task(spec, ctx)


def detect_task(spec: JobSpec, ctx: TaskContext) -> str:
    """The ``detect`` kind: :func:`run_pipeline` on the spec's files."""
    return run_pipeline(Path(spec.input_path), Path(spec.result_dir), spec.params, spec.truth, ctx.progress,
                        job_id=spec.job_id, input_format=spec.input_format, max_points=spec.max_points,
                        max_job_memory_mb=spec.max_job_memory_mb, memory_budget_mb=spec.memory_budget_mb,
                        scratch_tag=ctx.scratch_tag, process_id=spec.process_id, options=spec.options,
                        map_tiles=ctx.map)


TASKS["detect"] = detect_task

_stores: dict[str, SQLiteJobStore] = {}


def _store(cfg: WorkerConfig) -> SQLiteJobStore:
    # One store (connection) per worker process, reused across jobs.
    if cfg.db_path not in _stores:
        _stores[cfg.db_path] = SQLiteJobStore(Path(cfg.db_path), Path(cfg.data_dir))
    return _stores[cfg.db_path]


def init_worker(log_level: str = "warning", log_format: str = "json", server_pid: int | None = None) -> None:
    """Pool initializer: log like the server, and die with it."""
    from .logs import configure_logging

    configure_logging(log_level, log_format, process="worker")
    if server_pid is not None:
        watch_server(server_pid)


def watch_server(server_pid: int) -> None:
    """End this worker as soon as the server process ``server_pid`` is gone.

    A worker would outlive a SIGKILLed server and go on running a job nobody waits for
    (the forkserver it was forked from stays up while its children live, so the
    parent-death signal does not help).  A daemon thread waits on a pidfd of the
    server (Linux >= 5.3; elsewhere it polls the pid once a second) and exits the
    process at once.  Nothing is lost: the restarted server fails the job as
    interrupted, and no result is ever published by a dying worker (publishing is one
    rename after the job has finished).
    """
    import threading

    def wait_pidfd(fd: int) -> None:
        import select

        select.select([fd], [], [])  # readable when the process has exited
        os._exit(1)

    def poll_pid() -> None:
        while True:
            time.sleep(1.0)
            try:
                os.kill(server_pid, 0)
            except ProcessLookupError:
                os._exit(1)
            except PermissionError:  # alive, another user's (pid reused): gone for us
                os._exit(1)

    try:
        fd = os.pidfd_open(server_pid)  # type: ignore[attr-defined]
    except ProcessLookupError:
        os._exit(1)  # already gone
    except (AttributeError, OSError):
        target, args = poll_pid, ()
    else:
        target, args = wait_pidfd, (fd,)
    threading.Thread(target=target, args=args, name="featdet-watch-server", daemon=True).start()


def warm_up(processes: int = 1) -> int:
    """Import the core and load its compiled kernels (so the first job does not pay
    for them); return this process's id.

    ``processes`` > 1: a cold cache compiles on that many cores
    (:func:`featdet.kernels.warmup.warm_up`'s helper interpreters); for a warm-up that runs alone on its
    machine only (:class:`service.executor.LocalProcessExecutor`'s first worker), never for one worker
    among many warming at once (each would start that many compilers)."""
    import featdet  # noqa: F401
    import featdet.detector  # noqa: F401  (featdet's names load on first use)
    import featdet.io  # noqa: F401
    import featdet.metrics  # noqa: F401

    try:
        from featdet import _backend

        if _backend.use_numba():
            from featdet.kernels.warmup import warm_up

            seconds = warm_up(processes=processes)
            if seconds > 5:  # a cold cache: this worker compiled them for the others
                log.warning("compiled the Numba kernels in %.0f s (first start on this installation; "
                            "cached for later starts)", seconds)
    except (ImportError, AttributeError):
        pass
    return os.getpid()


def failure_message(exc: BaseException) -> str:
    """The message a failed job shows for ``exc`` (logged when it is a bug)."""
    from featdet.errors import FeatdetError

    if isinstance(exc, FeatdetError):
        return str(exc)
    if isinstance(exc, memory.MemoryLimitError):
        return str(exc)
    if isinstance(exc, MemoryError):
        return "The worker ran out of memory running this job; try a smaller cloud."
    if isinstance(exc, OSError) and exc.errno in (errno.ENOSPC, errno.EDQUOT):
        log.error("disk full while running a job: %s", exc)
        return DISK_FULL
    if isinstance(exc, OSError):
        log.error("I/O error while running a job: %s", exc)
        return f"The worker could not read or write this job's files ({exc.strerror or exc}); retry later."
    log.exception("job failed with an internal error")
    return f"Internal error while running the job ({type(exc).__name__}: {exc})."


def run_job(cfg: WorkerConfig, job_id: str) -> str:
    """Run job ``job_id``; return its final status (the store has the details)."""
    from .logs import job_context

    store = _store(cfg)
    if not store.mark_running(job_id, os.getpid()):
        return "skipped"  # dismissed (or taken) before it started
    job = store.get(job_id)
    assert job is not None
    with job_context(job_id):
        last = {"p": -1, "stage": ""}

        def report(progress: float, message: str) -> None:
            p = int(progress)
            if p != last["p"] or message != last["stage"]:
                last.update(p=p, stage=message)
                store.set_progress(job_id, p, message)

        try:
            summary = run_task(JobSpec.of(job, cfg), TaskContext(report))
        except Exception as exc:  # every failure becomes the job's message
            message = failure_message(exc)
            files.remove_results(job.result_dir)
            try:
                store.finish(job_id, JobStatus.failed, message, from_status=[JobStatus.running])
            except sqlite3.Error:
                log.exception("cannot record the failure of job %s", job_id)
                raise
            return JobStatus.failed.value
        if not store.finish(job_id, JobStatus.successful, summary, from_status=[JobStatus.running]):
            # Dismissed or timed out while finishing: its results must not be served.
            files.remove_results(job.result_dir)
            return "discarded"
        return JobStatus.successful.value


def run_pipeline(
    input_path: Path,
    result_dir: Path,
    params: dict[str, Any],
    truth: str | None,
    report: Report,
    *,
    job_id: str | None = None,
    input_format: str | None = None,
    max_points: int | None = None,
    max_job_memory_mb: float = 0.0,
    memory_budget_mb: float = 0.0,
    scratch_tag: str | None = None,
    process_id: str = "featdet-detect",
    options: dict[str, Any] | None = None,
    map_tiles: Callable[[Callable[[Any], Any], Iterable[Any]], Iterable[Any]] | None = None,
) -> str:
    """Read, check the memory, detect, score, run the process's own step (its runner,
    ``service.processes``), write the results; return the summary message.

    The results are written to the scratch directory named by ``scratch_tag``
    (:func:`service.files.partial_result_dir`) and published once.
    """
    import featdet
    import featdet.io
    import featdet.metrics
    from featdet.params import parse_params

    from .processes import PROCESSES, parse_options
    from .runners import RunContext

    process = PROCESSES[process_id]
    opts = parse_options(process, options or {})
    extra = process.memory_per_point(opts)
    # The detection fills DETECT..DETECT_END but the share the process's own step takes.
    detect_end = DETECT + (1.0 - process.step_share) * (DETECT_END - DETECT)

    t0 = time.perf_counter()
    report(READ, "Reading the input cloud.")
    fmt = (input_format or input_path.suffix).lower().lstrip(".")
    parsed = parse_params(params)
    declared = featdet.io.inspect_cloud(input_path, fmt)
    if declared is not None:  # known from the header: refuse before reading the body
        memory.check(declared.points, params, max_job_memory_mb, data_bytes=declared.data_bytes,
                     memory_budget_mb=memory_budget_mb, extra_per_point=extra, input_format=fmt)
    cloud = featdet.io.read_cloud(input_path, fmt, max_points=max_points, keep=_scene_dims(parsed, truth, declared))
    n = len(cloud)
    radius_spacings = None
    if parsed.length_unit == "absolute":
        radius_spacings = memory.sampled_radius_spacings(cloud.points, parsed.radius)
    if declared is None or radius_spacings is not None:  # now the count (or K) is known
        memory.check(n, params, max_job_memory_mb, radius_spacings=radius_spacings,
                     memory_budget_mb=memory_budget_mb, extra_per_point=extra, input_format=fmt)
    t_read = time.perf_counter() - t0

    def on_progress(stage: str, fraction: float) -> None:
        fraction = min(max(float(fraction), 0.0), 1.0)
        report(DETECT + (detect_end - DETECT) * fraction, f"Detecting features ({stage} done).")

    report(DETECT, "Detecting features.")
    # Tiles (tile_points) run through the task's map: in this process one at a time on
    # the local pool (which already shares the cores between jobs, and admits one job's
    # memory per worker), as tasks of the cluster under Dask.
    detection = featdet.detect(cloud, parsed, progress=on_progress, map_tiles=map_tiles or map)
    labels = np.asarray(detection.labels)

    metrics = None
    if truth is not None:
        report(SCORE, "Scoring against the ground truth.")
        truth_bool = featdet.metrics.truth_from_cloud(cloud, truth)
        metrics = _plain(featdet.metrics.score(labels != 0, truth_bool))

    t1 = time.perf_counter()
    partial = files.partial_result_dir(result_dir, scratch_tag)
    shutil.rmtree(partial, ignore_errors=True)  # leftovers of this scratch's earlier, interrupted run
    partial.mkdir(parents=True)
    step_start = min(detect_end, WRITE)

    def step_progress(fraction: float, message: str) -> None:
        fraction = min(max(float(fraction), 0.0), 1.0)
        report(step_start + (WRITE - step_start) * fraction, message)

    report(step_start, "Writing the results." if process.step_share == 0 else f"Running {process.title.lower()}.")
    extra_doc, message = process.runner(RunContext(cloud, detection, opts, partial, step_progress))
    if fmt in files.RESULT_LAS:  # the input's points, dimensions and header + label, saliency
        featdet.io.write_result(partial / files.RESULT_LAS[fmt], cloud, detection, source=input_path)
    buf = io.BytesIO()
    np.save(buf, labels, allow_pickle=False)
    files.atomic_write_bytes(partial / files.LABELS_NPY, buf.getvalue())
    timings = {k: round(float(v), 6) for k, v in detection.timings.items()}
    timings["read"] = round(t_read, 6)
    timings[process.step_name] = round(time.perf_counter() - t1, 6)
    timings["total"] = round(time.perf_counter() - t0, 6)
    counts = {k: int(v) for k, v in detection.counts.items()}
    document = {
        "jobID": job_id,
        "labels": labels.tolist(),
        "counts": counts,
        "metrics": metrics,
        "parameters": {**_plain(detection.params.as_dict()), "truth": truth},
        "diagnostics": _plain(detection.diagnostics),
        "timings": timings,
    }
    if process.options.model_fields:  # a process without options (detection) keeps the old document
        document["process"] = process_id
        document["options"] = opts.model_dump()
    document.update(extra_doc)
    files.atomic_write_bytes(partial / files.RESULT_JSON, json.dumps(document, separators=(",", ":")).encode())
    files.publish_results(partial, result_dir)
    return message


def _scene_dims(parsed: Any, truth: str | None, declared: Any) -> set[str] | None:
    """What of a large LAS/LAZ scene (tiled: more points than ``tile_points``) to read
    besides the coordinates: the input normals and the ground truth, if used; None (all
    dimensions) for any other cloud. The labelled LAS/LAZ result keeps every dimension
    anyway (it re-reads the source); the PLY result of such a scene has x y z and labels."""
    if declared is None or not parsed.tile_points or declared.points <= parsed.tile_points:
        return None
    keep = {"nx", "ny", "nz"} if parsed.normals == "input" else set()
    if truth is not None:
        keep |= {"red", "green", "blue"} if truth in ("color", "colour") else {truth}
    return keep


def _plain(d: dict[str, Any]) -> dict[str, Any]:
    """NumPy scalars -> Python numbers, non-finite floats -> None (JSON has no NaN)."""
    out: dict[str, Any] = {}
    for k, v in d.items():
        if isinstance(v, np.generic):
            v = v.item()
        if isinstance(v, float) and not np.isfinite(v):
            v = None
        out[k] = v
    return out

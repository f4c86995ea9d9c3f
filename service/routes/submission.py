"""Creating a job, as ``POST /jobs`` and ``POST /processes/{processID}/execution`` both do:
the checks before a job is queued (the service stopping, the key's quota, the cloud's
declared size), queueing it, and the 201 answer with its documentation."""

from __future__ import annotations

import threading
import uuid
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from typing import Any

from fastapi import APIRouter, Request
from fastapi.concurrency import run_in_threadpool
from fastapi.responses import JSONResponse

from featdet.errors import CloudFormatError, ParameterError
from featdet.io import inspect_cloud

from .. import files, memory
from ..executor import ExecutorStopped, QueueFull
from ..logs import job_id_var
from ..problems import BASE, ProblemError, problem_responses
from ..processes import Process, extra_per_point
from ..schemas import StatusInfo
from ..store import UNFINISHED, Job


def _reason(exc: BaseException) -> str:
    """How a refused upload is counted in the metrics: its problem type, or its error's kind."""
    if isinstance(exc, ProblemError):
        return exc.type.rsplit("/", 1)[-1]
    if isinstance(exc, ParameterError):
        return "invalid-parameter"
    if isinstance(exc, CloudFormatError):
        return "invalid-cloud"
    return "error"


def _min_points() -> int:
    try:
        from featdet.detector import MIN_POINTS

        return int(MIN_POINTS)
    except (ImportError, AttributeError, TypeError, ValueError):
        return 1


def check_declared(path, ext: str, params: dict[str, Any], settings, max_job_bytes: int | None = None,
                   extra: float = 0.0) -> int | None:
    """Refuse, before queueing, a cloud whose header alone shows it cannot run.

    Invalid headers and counts the file cannot hold -> 422 ``invalid-cloud`` (the
    reader's message); too few points -> 422; more than FEATDET_MAX_POINTS, or more
    memory than the job may have -> 413 ``cloud-too-large``.  Text formats declare
    nothing: their worker tells.
    """
    declared = inspect_cloud(path, ext)
    if declared is None:
        return None
    n = declared.points
    if n > settings.max_points:
        raise ProblemError(413, BASE + "cloud-too-large",
                           f"The cloud has {n:,} points, more than this server's limit of "
                           f"{settings.max_points:,} (FEATDET_MAX_POINTS).", field="file")
    least = _min_points()
    if n < least:
        raise ProblemError(422, BASE + "invalid-cloud",
                           f"The cloud has {n} points; the method needs at least {least}.", field="file")
    if settings.executor == "dask":
        # This machine's memory is not the workers': the limit is the largest MEMORY resource
        # a worker offers (``max_job_bytes``) and FEATDET_MAX_JOB_MEMORY_MB.
        # A tiled job's tiles reserve their own memory on the cluster (a tile no worker has
        # room for fails the job, naming tile_points): the job's own process here.
        need = memory.estimate(n, params, data_bytes=declared.data_bytes, extra_per_point=extra, input_format=ext,
                               tiles_apart=True).need
        limits = [(max_job_bytes, "the most any Dask worker offers (its MEMORY resource)"),
                  (int(settings.max_job_memory_mb * memory.MB) or None, "allowed (FEATDET_MAX_JOB_MEMORY_MB)")]
        for limit, what in limits:
            if limit is not None and need > limit:
                raise ProblemError(413, BASE + "cloud-too-large",
                                   f"The job would need about {need / memory.MB:,.0f} MB of memory ({n:,} "
                                   f"points) but only {limit / memory.MB:,.0f} MB are {what}; "
                                   f"{memory.remedy(params, n)}.", field="file")
        return n
    try:
        memory.check(n, params, settings.max_job_memory_mb, data_bytes=declared.data_bytes,
                     memory_budget_mb=settings.memory_budget_mb, extra_per_point=extra, input_format=ext)
    except memory.MemoryLimitError as exc:
        raise ProblemError(413, BASE + "cloud-too-large", str(exc), field="file") from None
    return n


_quota_lock = threading.Lock()  # one API process: counting and creating are atomic under it


def check_quota(state, owner: str) -> None:
    """429 if ``owner`` already has FEATDET_MAX_JOBS_PER_KEY unfinished jobs."""
    limit = state.settings.max_jobs_per_key
    _, unfinished = state.store.list(UNFINISHED, limit=1, owner=owner)
    if unfinished >= limit:
        retry = state.executor.stats().retry_after_s
        raise ProblemError(
            429, BASE + "quota-exceeded",
            f"This API key already has {unfinished} unfinished jobs, the most one key may have "
            f"(FEATDET_MAX_JOBS_PER_KEY = {limit}); retry in {retry} s, when one has finished.",
            headers={"Retry-After": str(retry)})


def create_within_quota(state, job: Job) -> None:
    """Store ``job``, checking its owner's quota again under a lock (two uploads of the
    same key racing each other cannot both take the last place)."""
    if job.owner is None or not state.settings.max_jobs_per_key:
        state.store.create(job)
        return
    with _quota_lock:
        check_quota(state, job.owner)
        state.store.create(job)


async def enqueue(request: Request, state, job: Job) -> None:
    """Store ``job`` and queue it: 429 when the queue is full, 503 when stopping (the
    caller removes the job's files on any error)."""
    await run_in_threadpool(create_within_quota, state, job)
    try:
        state.executor.submit(job.job_id)
    except QueueFull as exc:
        await run_in_threadpool(state.store.delete, job.job_id)
        raise ProblemError(
            429, BASE + "queue-full",
            f"The job queue is full ({exc.limit} unfinished jobs); retry in {exc.retry_after} s.",
            headers={"Retry-After": str(exc.retry_after)},
        ) from None
    except ExecutorStopped:
        await run_in_threadpool(state.store.delete, job.job_id)
        raise ProblemError(503, BASE + "not-ready", "The service is stopping; retry shortly.") from None
    state.metrics.job_submitted()
    request.state.job_id = job.job_id  # the access-log line names the job it created


def check_accepting(state) -> None:
    """503 while the service stops: a new job could not be queued."""
    if not state.executor.stats().accepting:
        raise ProblemError(503, BASE + "not-ready", "The service is stopping; retry shortly.")


@asynccontextmanager
async def new_job(state, owner: str | None) -> AsyncIterator[str]:
    """The id of a job being created (received, checked, queued) inside the ``with``.

    429 when ``owner`` is over its quota, before the upload is read. On any error
    inside, the job's files are removed and the refusal counted.
    """
    settings = state.settings
    job_id = str(uuid.uuid4())  # 122 random bits from os.urandom: unguessable
    job_id_var.set(job_id)  # for the log lines written while it is received
    try:
        if owner is not None and settings.max_jobs_per_key:  # refuse before the upload is read
            await run_in_threadpool(check_quota, state, owner)
        yield job_id
    except BaseException as exc:
        files.remove_job_files(settings.jobs_dir, job_id)
        state.metrics.upload_rejected(_reason(exc))
        raise


async def check_cloud(state, path, ext: str, params: dict[str, Any], process: Process,
                      options: dict[str, Any]) -> int | None:
    """:func:`check_declared` for a job of ``process``, in a worker thread."""
    return await run_in_threadpool(check_declared, path, ext, params, state.settings,
                                   state.executor.stats().max_job_bytes, extra_per_point(process.id, options))


def created(info: StatusInfo, **headers: str) -> JSONResponse:
    """201 with the new job's status, at the Location header."""
    return JSONResponse(info.model_dump(mode="json"), status_code=201,
                        headers={"Location": info.links[0].href, **headers})


def job_location(description: str, example: bool = False) -> dict[str, Any]:
    """The documented ``Location`` header of an answer about one job."""
    schema: dict[str, Any] = {"type": "string"}
    if example:
        schema["example"] = "/jobs/0f4c2a8e-6a53-4cf6-9f8e-2b1d8f1e6c3a"
    return {"Location": {"description": description, "schema": schema}}


def creates_job(router: APIRouter, path: str, *, summary: str, operation_id: str, body: dict[str, Any],
                accepted: str, problems: tuple[int, ...], responses: dict[int, Any] | None = None):
    """The POST decorator of an operation that creates a job: 201 with its status, the
    documented request ``body``, and the ``problems`` it may answer."""
    created_doc = {"description": accepted, "headers": job_location("URL of the new job.", example=True)}
    return router.post(path, summary=summary, operation_id=operation_id, status_code=201, response_model=StatusInfo,
                       openapi_extra={"requestBody": body},
                       responses={**(responses or {}), 201: created_doc, **problem_responses(*problems)})

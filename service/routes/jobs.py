"""The jobs resource: submit, list, inspect, dismiss, and fetch results."""

from __future__ import annotations

import json
import os
import threading
import uuid
from collections.abc import Iterator
from typing import Annotated, Any, Literal

from fastapi import APIRouter, Path as PathParam, Query, Request
from fastapi.concurrency import run_in_threadpool
from fastapi.responses import JSONResponse, StreamingResponse

from featdet.errors import CloudFormatError, ParameterError
from featdet.io import inspect_cloud
from featdet.params import parse_params

from .. import files, memory
from ..deps import OwnerDep, StateDep
from ..executor import ExecutorStopped, QueueFull
from ..logs import job_id_var
from ..problems import BASE, OGC, ProblemError, problem_responses
from ..schemas import REL_RESULTS, JobList, Link, Results, StatusInfo
from ..store import FINISHED, UNFINISHED, Job, JobStatus
from ..uploads import receive_upload

router = APIRouter(prefix="/jobs", tags=["jobs"])

JSON, PLY, NPY = "application/json", "application/x-ply", "application/x-npy"
LAS, LAZ = "application/vnd.las", "application/vnd.laszip"
RESULT_FILES = {  # ?format= -> (file, media type, download name suffix)
    "json": (files.RESULT_JSON, JSON, ".json"),
    "ply": (files.RESULT_PLY, PLY, ".ply"),
    "npy": (files.LABELS_NPY, NPY, "-labels.npy"),
    "las": (files.RESULT_LAS["las"], LAS, ".las"),
    "laz": (files.RESULT_LAS["laz"], LAZ, ".laz"),
}

JobID = Annotated[str, PathParam(description="The job's identifier, as returned by POST /jobs.",
                                 examples=["0f4c2a8e-6a53-4cf6-9f8e-2b1d8f1e6c3a"])]


# -- helpers ------------------------------------------------------------------------
def status_info(request: Request, job: Job, *, status: JobStatus | None = None,
                message: str | None = None) -> StatusInfo:
    root = request.scope.get("root_path", "")
    href = f"{root}/jobs/{job.job_id}"
    return StatusInfo(
        jobID=job.job_id,
        status=status or job.status,
        message=job.message if message is None else message,
        progress=job.progress,
        created=job.created,
        started=job.started,
        finished=job.finished,
        updated=job.updated,
        worker=job.worker,
        cluster=_cluster_of(request, job),
        links=[
            Link(href=href, rel="self", type=JSON, title="This job's status"),
            Link(href=f"{href}/results", rel=REL_RESULTS, type=JSON, title="Results (JSON)"),
            Link(href=f"{href}/results?format=ply", rel=REL_RESULTS, type=PLY, title="Labelled cloud (PLY)"),
            Link(href=f"{href}/results?format=npy", rel=REL_RESULTS, type=NPY, title="Labels (NumPy .npy)"),
            *_las_links(href, job),
        ],
    )


def _las_links(href: str, job: Job) -> list[Link]:
    fmt = (job.input_format or "").lower()
    if fmt not in files.RESULT_LAS:
        return []
    media = LAS if fmt == "las" else LAZ
    return [Link(href=f"{href}/results?format={fmt}", rel=REL_RESULTS, type=media,
                 title=f"Labelled cloud ({fmt.upper()}: the input with label and saliency)")]


def _cluster_of(request: Request, job: Job) -> str | None:
    """The Dask scheduler a job's worker belongs to (None for the local pool)."""
    if job.worker is None or job.worker.startswith("local pid"):
        return None
    settings = request.app.state.settings
    return settings.dask_scheduler if settings.executor == "dask" else None


def no_such_job(job_id: str) -> ProblemError:
    return ProblemError(404, OGC + "no-such-job",
                        f"There is no job {job_id!r} (it may have been removed with DELETE).")


def parse_job_params(text: str | None) -> tuple[dict[str, Any], str | None]:
    """The ``params`` form field -> (detection parameters, truth). Raises on any problem."""
    if text is None or not text.strip():
        return {}, None
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise ProblemError(422, BASE + "invalid-parameter",
                           f"The 'params' field is not valid JSON: {exc.msg} at line {exc.lineno}, "
                           f"column {exc.colno}.", field="params") from None
    except RecursionError:
        raise ProblemError(422, BASE + "invalid-parameter",
                           "The 'params' field is nested too deeply; it must be a flat JSON object "
                           "of name: value.", field="params") from None
    except ValueError as exc:  # e.g. an integer of more than 4300 digits
        raise ProblemError(422, BASE + "invalid-parameter",
                           f"The 'params' field holds a value that cannot be read: {exc}.",
                           field="params") from None
    if not isinstance(data, dict):
        raise ProblemError(422, BASE + "invalid-parameter",
                           f"The 'params' field must be a JSON object of name: value. "
                           f"Got a JSON {type(data).__name__} instead.", field="params")
    truth = data.pop("truth", None)
    if truth is not None and (not isinstance(truth, str) or not truth.strip()):
        raise ProblemError(422, BASE + "invalid-parameter",
                           "The 'truth' parameter must be the name of a vertex property or 'color'. "
                           f"Got {truth!r} instead.", field="params.truth")
    parse_params(data)  # ParameterError -> 422 invalid-parameter with the field (problems.py)
    return data, truth


def _reason(exc: BaseException) -> str:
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


def check_declared(path, ext: str, params: dict[str, Any], settings, max_job_bytes: int | None = None) -> None:
    """Refuse, before queueing, a cloud whose header alone shows it cannot run.

    Invalid headers and counts the file cannot hold -> 422 ``invalid-cloud`` (the
    reader's message); too few points -> 422; more than FEATDET_MAX_POINTS, or more
    memory than the job may have -> 413 ``cloud-too-large``.  Text formats declare
    nothing: their worker tells.
    """
    declared = inspect_cloud(path, ext)
    if declared is None:
        return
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
        need = memory.estimate(n, params, data_bytes=declared.data_bytes).need
        limits = [(max_job_bytes, "the most any Dask worker offers (its MEMORY resource)"),
                  (int(settings.max_job_memory_mb * memory.MB) or None, "allowed (FEATDET_MAX_JOB_MEMORY_MB)")]
        for limit, what in limits:
            if limit is not None and need > limit:
                raise ProblemError(413, BASE + "cloud-too-large",
                                   f"The job would need about {need / memory.MB:,.0f} MB of memory ({n:,} "
                                   f"points) but only {limit / memory.MB:,.0f} MB are {what}; send a smaller "
                                   "cloud or a smaller radius.", field="file")
        return
    try:
        memory.check(n, params, settings.max_job_memory_mb, data_bytes=declared.data_bytes,
                     memory_budget_mb=settings.memory_budget_mb)
    except memory.MemoryLimitError as exc:
        raise ProblemError(413, BASE + "cloud-too-large", str(exc), field="file") from None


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


def visible(job: Job | None, owner: str | None) -> Job | None:
    """``job`` if the caller may see it (no keys: everyone; else its owner only)."""
    if job is None or (owner is not None and job.owner != owner):
        return None
    return job


# -- operations ---------------------------------------------------------------------
SUBMIT_BODY = {
    "required": True,
    "content": {
        "multipart/form-data": {
            "schema": {
                "type": "object",
                "required": ["file"],
                "properties": {
                    "file": {
                        "type": "string",
                        "format": "binary",
                        "description": "The point cloud, in any format the core reads, told by the "
                        "file name's extension (.ply, .xyz, ...). Stored as input.<ext>; the "
                        "name is not kept.",
                    },
                    "params": {
                        "$ref": "#/components/schemas/JobParameters",
                        "description": "Optional JSON object: detection parameters (see "
                        "JobParameters) plus 'truth'. Unknown keys and invalid values are "
                        "rejected with 422 before the job is queued.",
                    },
                },
            },
            "encoding": {"params": {"contentType": "application/json"}},
            "example": {"file": "(binary PLY)", "params": {"alpha": 0.08, "truth": "label"}},
        }
    },
}


@router.post(
    "",
    summary="Submit a detection job",
    status_code=201,
    response_model=StatusInfo,
    openapi_extra={"requestBody": SUBMIT_BODY},
    responses={
        201: {"description": "Job accepted; its status is at the Location header.",
              "headers": {"Location": {"description": "URL of the new job.",
                                       "schema": {"type": "string", "example": "/jobs/0f4c2a8e-6a53-4cf6-9f8e-2b1d8f1e6c3a"}}}},
        **problem_responses(400, 401, 408, 413, 415, 422, 429, 503, 507),
    },
)
async def submit_job(request: Request, state: StateDep, owner: OwnerDep) -> JSONResponse:
    """Upload a cloud (multipart field `file`) with optional parameters (field `params`,
    a JSON object). The upload streams to disk; the parameters are validated before the
    job is queued. Poll the returned job until `status` is `successful`, then fetch
    `/jobs/{jobID}/results`."""
    settings = state.settings
    if not state.executor.stats().accepting:
        raise ProblemError(503, BASE + "not-ready", "The service is stopping; retry shortly.")
    job_id = str(uuid.uuid4())  # 122 random bits from os.urandom: unguessable
    job_id_var.set(job_id)  # for the log lines written while it is received
    dest = files.job_dir(settings.jobs_dir, job_id)
    try:
        if owner is not None and settings.max_jobs_per_key:  # refuse before the upload is read
            await run_in_threadpool(check_quota, state, owner)
        upload = await receive_upload(request, dest, settings.max_upload_bytes, state.extensions,
                                      idle_timeout_s=settings.upload_idle_timeout_s,
                                      timeout_s=settings.upload_timeout_s)
        params, truth = parse_job_params(upload.fields.get("params"))
        await run_in_threadpool(check_declared, upload.path, upload.ext, params, settings,
                                state.executor.stats().max_job_bytes)
        job = Job(
            job_id=job_id,
            status=JobStatus.accepted,
            input_path=upload.path,
            result_dir=files.result_dir(settings.jobs_dir, job_id),
            input_format=upload.ext,
            input_bytes=upload.size,
            params=params,
            truth=truth,
            message="Queued.",
            owner=owner,
        )
        await run_in_threadpool(create_within_quota, state, job)
        try:
            state.executor.submit(job_id)
        except QueueFull as exc:
            await run_in_threadpool(state.store.delete, job_id)
            raise ProblemError(
                429, BASE + "queue-full",
                f"The job queue is full ({exc.limit} unfinished jobs); retry in {exc.retry_after} s.",
                headers={"Retry-After": str(exc.retry_after)},
            ) from None
        except ExecutorStopped:
            await run_in_threadpool(state.store.delete, job_id)
            raise ProblemError(503, BASE + "not-ready", "The service is stopping; retry shortly.") from None
    except BaseException as exc:
        files.remove_job_files(settings.jobs_dir, job_id)
        state.metrics.upload_rejected(_reason(exc))
        raise
    state.metrics.job_submitted()
    request.state.job_id = job_id  # the access-log line names the job it created
    info = status_info(request, job)
    return JSONResponse(info.model_dump(mode="json"), status_code=201,
                        headers={"Location": info.links[0].href})


@router.get("", summary="List jobs", response_model=JobList, responses=problem_responses(401, 422))
def list_jobs(
    request: Request,
    state: StateDep,
    owner: OwnerDep,
    status: Annotated[list[JobStatus], Query(
        description="Only jobs with these statuses (repeat the parameter for several).",
        examples=[["running"]])] = [],
    limit: Annotated[int, Query(ge=1, le=1000, description="Jobs per page.", examples=[50])] = 50,
    offset: Annotated[int, Query(ge=0, le=1_000_000_000, description="Jobs to skip (newest first).",
                                 examples=[0])] = 0,
) -> JobList:
    """Jobs newest first, one page at a time, optionally filtered by status. With API
    keys, only the caller's jobs."""
    jobs, total = state.store.list(status, limit=limit, offset=offset, owner=owner)
    root = request.scope.get("root_path", "")
    filt = "".join(f"&status={s.value}" for s in status)

    def page(rel: str, off: int, title: str) -> Link:
        return Link(href=f"{root}/jobs?limit={limit}&offset={off}{filt}", rel=rel, type=JSON, title=title)

    links = [page("self", offset, "This page")]
    if offset + limit < total:
        links.append(page("next", offset + limit, "Next page"))
    if offset > 0:
        links.append(page("prev", max(0, offset - limit), "Previous page"))
    return JobList(jobs=[status_info(request, j) for j in jobs], numberMatched=total, links=links)


@router.get("/{jobID}", summary="Get a job's status", response_model=StatusInfo,
            responses=problem_responses(401, 404))
def get_job(request: Request, state: StateDep, owner: OwnerDep, jobID: JobID) -> StatusInfo:
    """The job's status, progress (0-100), message and timestamps."""
    job = visible(state.store.get(jobID), owner)
    if job is None:
        raise no_such_job(jobID)
    return status_info(request, job)


@router.delete("/{jobID}", summary="Dismiss or remove a job", response_model=StatusInfo,
               responses=problem_responses(401, 404))
def dismiss_job(request: Request, state: StateDep, owner: OwnerDep, jobID: JobID) -> StatusInfo:
    """A queued or running job is cancelled: it becomes `dismissed` (its worker is
    stopped, its files removed; the job stays listed). A finished job is removed with
    its files: afterwards GET answers 404. Either way the answer is the statusInfo
    with status `dismissed`."""
    store = state.store
    job = visible(store.get(jobID), owner)
    if job is None:
        raise no_such_job(jobID)
    if job.status in UNFINISHED and store.finish(jobID, JobStatus.dismissed,
                                                 "Dismissed by the client.", from_status=UNFINISHED):
        state.executor.cancel(jobID)
        job = store.get(jobID) or job
        return status_info(request, job)
    # Finished (possibly just now): remove it and its files.
    job = store.get(jobID) or job
    store.delete(jobID)
    files.remove_job_files(state.settings.jobs_dir, jobID)
    return status_info(request, job, status=JobStatus.dismissed,
                       message=f"The {job.status.value} job and its files were removed.")


@router.get(
    "/{jobID}/results",
    summary="Get a job's results",
    response_model=Results,
    responses={
        200: {"description": "The results: JSON (default), the labelled PLY, the labels as .npy, "
              "or (LAS/LAZ inputs) the labelled LAS/LAZ.",
              "content": {
                  PLY: {"schema": {"type": "string", "format": "binary",
                                   "description": "The input cloud with the labels and scores added, "
                                   "exactly as `featdet detect` writes it."}},
                  NPY: {"schema": {"type": "string", "format": "binary",
                                   "description": "The labels as a NumPy uint8 array of shape (N,)."}},
                  LAS: {"schema": {"type": "string", "format": "binary",
                                   "description": "For a LAS input: every input point, dimension and "
                                   "header record, plus extra bytes label (uint8) and saliency (float32)."}},
                  LAZ: {"schema": {"type": "string", "format": "binary",
                                   "description": "The same for a LAZ input, compressed."}},
              }},
        **problem_responses(401, 404, 422, 500),
    },
)
def get_results(
    state: StateDep,
    owner: OwnerDep,
    jobID: JobID,
    format: Annotated[Literal["json", "ply", "npy", "las", "laz"], Query(
        description="json: labels, counts, metrics, parameters, timings; ply: the labelled "
        "cloud as the CLI writes it; npy: the labels as a NumPy array; las / laz (for a LAS / "
        "LAZ input): the input with extra bytes label and saliency.",
        examples=["json"])] = "json",
) -> StreamingResponse:
    """The results of a successful job. Until then: 404 with the OGC `result-not-ready`
    type (queued or running), or `job-failed` / `job-dismissed`."""
    job = visible(state.store.get(jobID), owner)
    if job is None:
        raise no_such_job(jobID)
    if job.status in UNFINISHED:
        raise ProblemError(404, OGC + "result-not-ready",
                           f"Job {jobID} is {job.status.value} ({job.progress}%); poll /jobs/{jobID} "
                           "until its status is 'successful'.")
    if job.status == JobStatus.failed:
        raise ProblemError(404, BASE + "job-failed", f"Job {jobID} failed, so it has no results: {job.message}")
    if job.status == JobStatus.dismissed:
        raise ProblemError(404, BASE + "job-dismissed", f"Job {jobID} was dismissed, so it has no results.")
    assert job.status in FINISHED
    name, media_type, suffix = RESULT_FILES[format]
    if format in files.RESULT_LAS and (job.input_format or "").lower() != format:
        got = f"'.{job.input_format}'" if job.input_format else "not LAS/LAZ"
        raise ProblemError(404, BASE + "format-not-available",
                           f"Job {jobID} has no {format.upper()} result: format={format} is written for a "
                           f"{format.upper()} input, and this job's input was {got}. Use format=ply or npy.",
                           field="format")
    try:
        # Opened here, not when the body is sent: a DELETE racing this request removes
        # the name, not the data being served.
        fh = open(job.result_dir / name, "rb")
    except FileNotFoundError:
        if visible(state.store.get(jobID), owner) is None:  # removed meanwhile
            raise no_such_job(jobID) from None
        raise ProblemError(500, BASE + "internal-error",
                           f"The results of job {jobID} are missing from the data directory.") from None
    size = os.fstat(fh.fileno()).st_size

    def chunks() -> Iterator[bytes]:
        with fh:
            while data := fh.read(1 << 20):
                yield data

    kind = "inline" if format == "json" else "attachment"
    return StreamingResponse(chunks(), media_type=media_type, headers={
        "Content-Length": str(size),
        "Content-Disposition": f'{kind}; filename="featdet-{job.job_id}{suffix}"',
    })

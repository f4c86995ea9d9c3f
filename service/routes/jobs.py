"""The jobs resource: submit, list, inspect, dismiss, and fetch results."""

from __future__ import annotations

import base64
import json
import os
from collections.abc import Iterator
from typing import Annotated, Any, Literal
from urllib.parse import quote

from fastapi import APIRouter, Path as PathParam, Query, Request
from fastapi.responses import JSONResponse, StreamingResponse

from .. import files
from ..deps import OwnerDep, StateDep
from ..problems import BASE, OGC, ProblemError, problem_responses
from ..schemas import REL_RESULTS, JobList, Link, Outputs, Results, StatusInfo
from ..store import FINISHED, UNFINISHED, Job, JobStatus
from ..processes import CLOUD_MEDIA_TYPES, DEFAULT_PROCESS, FORMATS, PROCESSES, Process, split_inputs
from ..uploads import receive_upload
from .submission import check_accepting, check_cloud, created, creates_job, enqueue, new_job

_EXTENSIONS = sorted(set(CLOUD_MEDIA_TYPES.values()))

router = APIRouter(prefix="/jobs", tags=["jobs"])

JSON, PLY, NPY = "application/json", "application/x-ply", "application/x-npy"
LAS, LAZ = "application/vnd.las", "application/vnd.laszip"
#: ?format= beside the processes' outputs: a LAS/LAZ input's labelled copy (any process).
LAS_FORMATS = {"las": LAS, "laz": LAZ}
RESULT_FORMATS = (*FORMATS, *LAS_FORMATS)

JobID = Annotated[str, PathParam(description="The job's identifier, as returned by POST /jobs.",
                                 examples=["0f4c2a8e-6a53-4cf6-9f8e-2b1d8f1e6c3a"])]


# -- helpers ------------------------------------------------------------------------
def status_info(request: Request, job: Job, *, status: JobStatus | None = None,
                message: str | None = None) -> StatusInfo:
    root = request.scope.get("root_path", "")
    href = f"{root}/jobs/{job.job_id}"
    process = PROCESSES.get(job.process_id, PROCESSES[DEFAULT_PROCESS])
    links = [Link(href=href, rel="self", type=JSON, title="This job's status"),
             Link(href=f"{href}/results", rel=REL_RESULTS, type=JSON,
                  title="Results (OGC outputs document)" if job.outputs is not None else "Results (JSON)")]
    links += [Link(href=f"{href}/results?format={o.format}", rel=REL_RESULTS, type=o.media_type,
                   title=f"{o.title} ({o.format})") for o in process.outputs if o.format != "json"]
    links += _las_links(href, job)
    return StatusInfo(
        processID=job.process_id,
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
        links=links,
    )


def _las_links(href: str, job: Job) -> list[Link]:
    fmt = (job.input_format or "").lower()
    if fmt not in LAS_FORMATS:
        return []
    return [Link(href=f"{href}/results?format={fmt}", rel=REL_RESULTS, type=LAS_FORMATS[fmt],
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


def parse_job_params(text: str | None, process: Process | None = None
                     ) -> tuple[dict[str, Any], str | None, dict[str, Any]]:
    """The ``params`` form field -> (detection parameters, truth, the process's options).

    Raises on any problem."""
    process = process or PROCESSES[DEFAULT_PROCESS]
    if text is None or not text.strip():
        return {}, None, {}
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
    # ParameterError -> 422 invalid-parameter with the field (problems.py)
    return split_inputs(process, data)


def process_of(name: str | None) -> Process:
    """The ``process`` form field -> its registry entry (default featdet-detect)."""
    if name is None or not name.strip():
        return PROCESSES[DEFAULT_PROCESS]
    process = PROCESSES.get(name.strip())
    if process is None:
        raise ProblemError(422, BASE + "invalid-parameter",
                           f"Unknown process {name.strip()[:60]!r}; the processes are: "
                           f"{', '.join(PROCESSES)} (GET /processes).", field="process")
    return process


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
                        "file name's extension (" + ", ".join(f".{e}" for e in _EXTENSIONS) + ") or, "
                        "when the name has none of them, by the part's Content-Type (" +
                        ", ".join(CLOUD_MEDIA_TYPES) + "); anything else is answered 415. Stored as "
                        "input.<ext>; the name is not kept.",
                    },
                    "params": {
                        "$ref": "#/components/schemas/JobParameters",
                        "description": "Optional JSON object: detection parameters (see "
                        "JobParameters) plus 'truth', and the process's own parameters (GET "
                        "/processes/{processID}). Unknown keys and invalid values are "
                        "rejected with 422 before the job is queued.",
                    },
                    "process": {
                        "type": "string",
                        "enum": list(PROCESSES),
                        "default": DEFAULT_PROCESS,
                        "description": "Optional: the process to run (GET /processes); default featdet-detect.",
                    },
                },
            },
            "encoding": {"params": {"contentType": "application/json"},
                         "file": {"contentType": ", ".join(CLOUD_MEDIA_TYPES)}},
            "example": {"file": "(binary PLY)", "params": {"alpha": 0.08, "truth": "label"},
                        "process": "featdet-detect"},
        }
    },
}


@creates_job(router, "", summary="Submit a job (multipart upload)", operation_id="submitJob", body=SUBMIT_BODY,
             accepted="Job accepted; its status is at the Location header.",
             problems=(400, 401, 408, 413, 415, 422, 429, 503, 507))
async def submit_job(request: Request, state: StateDep, owner: OwnerDep) -> JSONResponse:
    """Upload a cloud (multipart field `file`) with optional parameters (field `params`,
    a JSON object). The upload streams to disk; the parameters are validated before the
    job is queued. Poll the returned job until `status` is `successful`, then fetch
    `/jobs/{jobID}/results`."""
    settings = state.settings
    check_accepting(state)
    async with new_job(state, owner) as job_id:
        upload = await receive_upload(request, files.job_dir(settings.jobs_dir, job_id), settings.max_upload_bytes,
                                      state.extensions, idle_timeout_s=settings.upload_idle_timeout_s,
                                      timeout_s=settings.upload_timeout_s)
        process = process_of(upload.fields.get("process"))
        params, truth, options = parse_job_params(upload.fields.get("params"), process)
        await check_cloud(state, upload.path, upload.ext, params, process, options)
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
            process_id=process.id,
            options=options,
        )
        await enqueue(request, state, job)
    return created(status_info(request, job))


@router.get("", summary="List jobs", operation_id="listJobs", response_model=JobList,
            responses=problem_responses(401, 422))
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
    processID: Annotated[list[str], Query(
        description="Only jobs of these processes (repeat the parameter for several).",
        examples=[["featdet-detect"]])] = [],
    type: Annotated[list[Literal["process"]], Query(
        description="Only jobs of this kind; every job is a 'process' job (OGC API - Processes).",
        examples=[["process"]])] = [],
) -> JobList:
    """Jobs newest first, one page at a time, optionally filtered by status and process.
    With API keys, only the caller's jobs."""
    jobs, total = state.store.list(status, limit=limit, offset=offset, owner=owner, process_ids=processID)
    root = request.scope.get("root_path", "")
    filt = "".join(f"&status={s.value}" for s in status) + "".join(
        f"&processID={quote(p, safe='')}" for p in processID) + "".join(f"&type={t}" for t in type)

    def page(rel: str, off: int, title: str) -> Link:
        return Link(href=f"{root}/jobs?limit={limit}&offset={off}{filt}", rel=rel, type=JSON, title=title)

    links = [page("self", offset, "This page")]
    if offset + limit < total:
        links.append(page("next", offset + limit, "Next page"))
    if offset > 0:
        links.append(page("prev", max(0, offset - limit), "Previous page"))
    return JobList(jobs=[status_info(request, j) for j in jobs], numberMatched=total, links=links)


@router.get("/{jobID}", summary="Get a job's status", operation_id="getJob", response_model=StatusInfo,
            responses=problem_responses(401, 404))
def get_job(request: Request, state: StateDep, owner: OwnerDep, jobID: JobID) -> StatusInfo:
    """The job's status, progress (0-100), message and timestamps."""
    job = visible(state.store.get(jobID), owner)
    if job is None:
        raise no_such_job(jobID)
    return status_info(request, job)


@router.delete("/{jobID}", summary="Dismiss or remove a job", operation_id="dismissJob", response_model=StatusInfo,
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


RESULT_MEDIA = {o.format: o.media_type for p in PROCESSES.values() for o in p.outputs}


@router.get(
    "/{jobID}/results",
    summary="Get a job's results",
    operation_id="getResults",
    response_model=Results | Outputs,
    responses={
        200: {"description": "The results: featdet's JSON document (`format=json`, the default for jobs "
              "submitted with POST /jobs), the OGC outputs document (`format=outputs`, the default for jobs "
              "created by POST /processes/{processID}/execution), or one output's file.",
              "content": {
                  **{media: {"schema": {"type": "object", "description": "A GeoJSON Feature (the polylines)."}
                             if media.endswith("+json") else
                             {"type": "string", "format": "binary",
                              "description": "One output's file (see the process description)."}}
                     for media in sorted(set(RESULT_MEDIA.values()) - {JSON})},
                  LAS: {"schema": {"type": "string", "format": "binary",
                                   "description": "For a LAS input: every input point, dimension and header "
                                   "record, plus extra bytes label (uint8) and saliency (float32)."}},
                  LAZ: {"schema": {"type": "string", "format": "binary",
                                   "description": "The same for a LAZ input, compressed."}},
              }},
        **problem_responses(401, 404, 422, 500),
    },
)
def get_results(
    request: Request,
    state: StateDep,
    owner: OwnerDep,
    jobID: JobID,
    format: Annotated[Literal[RESULT_FORMATS] | None, Query(  # type: ignore[valid-type]
        description="json: featdet's results document (labels, counts, metrics, parameters, timings); "
        "outputs: the OGC API - Processes outputs document; ply: the labelled (or segmented) cloud, or "
        "the mesh of featdet-reconstruct; npy: the labels (featdet-detect, featdet-reconstruct) or region ids "
        "(featdet-segment) as a NumPy array; obj: the polylines of featdet-lines or the mesh of "
        "featdet-reconstruct; geojson: the polylines of featdet-lines; las, laz (a LAS / LAZ input): the input with extra "
        "bytes label and saliency. Default: outputs for jobs created through "
        "/processes/{processID}/execution, json otherwise.",
        examples=["json"])] = None,
) -> Any:
    """The results of a successful job. Until then: 404 with the OGC `result-not-ready`
    type (queued or running), or `job-failed` / `job-dismissed`."""
    job = visible(state.store.get(jobID), owner)
    if job is None:
        raise no_such_job(jobID)
    check_results_ready(job)
    if format is None:
        format = "outputs" if job.outputs is not None else "json"
    process = PROCESSES[job.process_id]
    if format == "outputs":
        return JSONResponse(outputs_document(request, state, job, owner))
    if format in LAS_FORMATS:
        return _las_result(state, job, format, owner)
    output = process.by_format(format)
    if output is None:
        takes = ", ".join(["json", "outputs", *(o.format for o in process.outputs if o.format != "json")])
        raise ProblemError(404, BASE + "not-found",
                           f"Process {job.process_id} has no {format!r} result; its formats are: {takes}.")
    kind = "inline" if format == "json" else "attachment"
    suffix = f"-{output.id}.npy" if format == "npy" else "." + format  # featdet-<id>-labels.npy
    return result_file(state, job, output.file, owner, output.media_type,
                       f'{kind}; filename="featdet-{job.job_id}{suffix}"')


def _las_result(state, job: Job, fmt: str, owner: str | None) -> StreamingResponse:
    """The labelled LAS/LAZ of a LAS/LAZ input (404 format-not-available for any other)."""
    if (job.input_format or "").lower() != fmt:
        got = f"'.{job.input_format}'" if job.input_format else "not LAS/LAZ"
        raise ProblemError(404, BASE + "format-not-available",
                           f"Job {job.job_id} has no {fmt.upper()} result: format={fmt} is written for a "
                           f"{fmt.upper()} input, and this job's input was {got}. Use format=ply or npy.",
                           field="format")
    return result_file(state, job, files.RESULT_LAS[fmt], owner, LAS_FORMATS[fmt],
                       f'attachment; filename="featdet-{job.job_id}.{fmt}"')


def check_results_ready(job: Job) -> None:
    """404 with the OGC type while the job runs, or job-failed / job-dismissed."""
    jobID = job.job_id
    if job.status in UNFINISHED:
        raise ProblemError(404, OGC + "result-not-ready",
                           f"Job {jobID} is {job.status.value} ({job.progress}%); poll /jobs/{jobID} "
                           "until its status is 'successful'.")
    if job.status == JobStatus.failed:
        raise ProblemError(404, BASE + "job-failed", f"Job {jobID} failed, so it has no results: {job.message}")
    if job.status == JobStatus.dismissed:
        raise ProblemError(404, BASE + "job-dismissed", f"Job {jobID} was dismissed, so it has no results.")
    assert job.status in FINISHED


def result_file(state, job: Job, name: str, owner: str | None, media_type: str,
                disposition: str) -> StreamingResponse:
    """One of the job's result files as the answer, streamed in 1 MiB chunks."""
    fh = open_result(state, job, name, owner)
    size = os.fstat(fh.fileno()).st_size

    def chunks() -> Iterator[bytes]:
        with fh:
            while data := fh.read(1 << 20):
                yield data

    return StreamingResponse(chunks(), media_type=media_type, headers={
        "Content-Length": str(size), "Content-Disposition": disposition})


def open_result(state, job: Job, name: str, owner: str | None):
    """One of the job's result files, open for reading."""
    try:
        # Opened here, not when the body is sent: a DELETE racing this request removes
        # the name, not the data being served.
        return open(job.result_dir / name, "rb")
    except FileNotFoundError:
        if visible(state.store.get(job.job_id), owner) is None:  # removed meanwhile
            raise no_such_job(job.job_id) from None
        raise ProblemError(500, BASE + "internal-error",
                           f"The results of job {job.job_id} are missing from the data directory.") from None


def outputs_document(request: Request, state, job: Job, owner: str | None) -> dict[str, Any]:
    """The OGC outputs document of a successful job: output id -> inline value or link.

    The outputs and transmission modes are those of the execute request (all outputs,
    each in its default mode, when it named none).
    """
    process = PROCESSES[job.process_id]
    root = request.scope.get("root_path", "")
    with open_result(state, job, files.RESULT_JSON, owner) as fh:
        document = json.load(fh)
    wanted = job.outputs or {o.id: {} for o in process.outputs}
    out: dict[str, Any] = {}
    for output_id, spec in wanted.items():
        o = process.output(output_id)
        if o is None:
            continue
        mode = (spec or {}).get("transmissionMode") or o.transmission
        if mode == "reference":
            out[o.id] = {"href": f"{root}/jobs/{job.job_id}/results?format={o.format}", "rel": REL_RESULTS,
                         "type": o.media_type, "title": o.title}
        elif o.value is not None:
            value = o.value(document)
            out[o.id] = {"value": value, "mediaType": o.media_type} if isinstance(value, dict) else value
        else:
            with open_result(state, job, o.file, owner) as fh:
                data = fh.read()
            if o.media_type.startswith(("text/", "model/obj")):
                out[o.id] = {"value": data.decode("utf-8"), "mediaType": o.media_type}
            else:
                out[o.id] = {"value": base64.b64encode(data).decode("ascii"), "mediaType": o.media_type,
                             "encoding": "base64"}
    return out

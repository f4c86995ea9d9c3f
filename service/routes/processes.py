"""OGC API - Processes - Part 1: Core: conformance, the process list, descriptions, execution.

The processes come from :data:`service.processes.PROCESSES`; an execute request
becomes a job of the same store and worker pool as ``POST /jobs`` (its status,
results and dismissal are the ``/jobs`` operations).
"""

from __future__ import annotations

import binascii
import base64
import json
from typing import Annotated, Any
from urllib.parse import urlsplit

import anyio
from fastapi import APIRouter, Header, Path as PathParam, Query, Request
from fastapi.concurrency import run_in_threadpool
from fastapi.responses import JSONResponse
from pydantic import ValidationError

from featdet.errors import ParameterError

from .. import files, memory
from ..deps import OwnerDep, StateDep
from ..problems import BASE, OGC, ProblemError, problem_responses
from ..schemas import (Conformance, ExecuteRequest, Link, Outputs, ProcessDescription, ProcessList,
                       ProcessSummary, StatusInfo)
from ..store import FINISHED, Job, JobStatus
from ..processes import (CLOUD_MEDIA_TYPES, PROCESSES, Process, describe_inputs, describe_outputs,
                         extra_per_point, split_inputs)
from ..uploads import extension_of, receive_body
from .jobs import outputs_document, status_info, visible
from .submission import check_accepting, check_cloud, created, creates_job, enqueue, job_location, new_job

router = APIRouter(tags=["processes"])

JSON = "application/json"
REL = "http://www.opengis.net/def/rel/ogc/1.0/"
CONF = "http://www.opengis.net/spec/ogcapi-processes-1/1.0/conf/"
#: What this server conforms to (Part 1: Core 1.0). oas30 is not claimed: the document is OpenAPI 3.1.
CONFORMS_TO = [CONF + c for c in ("core", "ogc-process-description", "json", "job-list", "dismiss")]
JOB_CONTROL = ["async-execute", "sync-execute", "dismiss"]
TRANSMISSION = ["value", "reference"]

ProcessID = Annotated[str, PathParam(description="A process identifier (GET /processes lists them).",
                                     examples=["featdet-detect"])]


def no_such_process(process_id: str) -> ProblemError:
    return ProblemError(404, OGC + "no-such-process",
                        f"There is no process {process_id[:80]!r}; the processes are: {', '.join(PROCESSES)}.")


def _process(process_id: str) -> Process:
    process = PROCESSES.get(process_id)
    if process is None:
        raise no_such_process(process_id)
    return process


def summary(request: Request, process: Process) -> dict[str, Any]:
    """The process summary of GET /processes."""
    root = request.scope.get("root_path", "")
    href = f"{root}/processes/{process.id}"
    return {
        "id": process.id, "title": process.title, "description": process.description,
        "version": process.version, "keywords": list(process.keywords),
        "jobControlOptions": JOB_CONTROL, "outputTransmission": TRANSMISSION,
        "links": [
            Link(href=href, rel="self", type=JSON, title="Process description").model_dump(),
            Link(href=f"{href}/execution", rel=REL + "execute", type=JSON,
                 title="Execute (POST an execute request)").model_dump(),
        ],
    }


def description(request: Request, process: Process) -> dict[str, Any]:
    """The full process description: inputs and outputs with JSON schemas from the models."""
    return {**summary(request, process), "inputs": describe_inputs(process), "outputs": describe_outputs(process)}


@router.get("/conformance", summary="Conformance classes", operation_id="getConformance",
            response_model=Conformance)
def conformance() -> Conformance:
    """The OGC API - Processes - Part 1: Core conformance classes this server implements."""
    return Conformance(conformsTo=CONFORMS_TO)


@router.get("/processes", summary="List the processes", operation_id="getProcesses", response_model=ProcessList,
            responses=problem_responses(422))
def list_processes(
    request: Request,
    limit: Annotated[int, Query(ge=1, le=10_000, description="Most processes to list.", examples=[100])] = 100,
) -> ProcessList:
    """Summaries of the processes: detection, segmentation and feature lines."""
    root = request.scope.get("root_path", "")
    items = [ProcessSummary(**summary(request, p)) for p in list(PROCESSES.values())[:limit]]
    return ProcessList(processes=items, links=[Link(href=f"{root}/processes", rel="self", type=JSON,
                                                    title="Processes")])


@router.get("/processes/{processID}", summary="Describe a process", operation_id="describeProcess",
            response_model=ProcessDescription, responses=problem_responses(404))
def describe_process(request: Request, processID: ProcessID) -> ProcessDescription:
    """Inputs (every detection parameter, the process's own parameters, `truth`, and the
    `cloud`) and outputs, each with its JSON schema. Unknown id: 404 `no-such-process`."""
    return ProcessDescription(**description(request, _process(processID)))


EXECUTE_BODY = {
    "required": True,
    "content": {JSON: {
        "schema": {"$ref": "#/components/schemas/ExecuteRequest"},
        "example": {"inputs": {"cloud": {"value": "<base64 of cube.ply>", "mediaType": "application/x-ply",
                                         "encoding": "base64"}, "truth": "label"}},
    }},
}


@creates_job(
    router, "/processes/{processID}/execution", summary="Execute a process", operation_id="execute",
    body=EXECUTE_BODY, accepted="Job accepted (asynchronous execution); its status is at the Location header.",
    problems=(400, 401, 404, 408, 413, 415, 422, 429, 503, 507),
    responses={200: {"description": "Executed synchronously (no `Prefer: respond-async`, a small cloud): the outputs "
                     "document. The job stays listed, at the Location header.",
                     "model": Outputs, "headers": job_location("URL of the job.")}},
)
async def execute(
    request: Request, state: StateDep, owner: OwnerDep, processID: ProcessID,
    prefer: Annotated[str | None, Header(description="`respond-async` to run as a job (201); without it a small "
                                                     "cloud runs synchronously (200, the outputs document).",
                                         examples=["respond-async"])] = None,
) -> JSONResponse:
    """Run a process on a cloud given inline (base64) or, where the server allows the host
    (FEATDET_FETCH_ALLOW), by reference. The job runs in the same worker pool as POST /jobs;
    follow it at `/jobs/{jobID}`, fetch `/jobs/{jobID}/results` (the outputs document)."""
    process = _process(processID)
    settings = state.settings
    check_accepting(state)
    media = request.headers.get("content-type", "").split(";")[0].strip().lower()
    if media != JSON:
        raise ProblemError(415, BASE + "invalid-upload",
                           f"An execute request is a JSON document (Content-Type: {JSON}); got "
                           f"{request.headers.get('content-type', 'none')!r}.")
    async with new_job(state, owner) as job_id:
        body = await receive_body(request, settings.max_upload_bytes, idle_timeout_s=settings.upload_idle_timeout_s,
                                  timeout_s=settings.upload_timeout_s)
        req = parse_execute_request(body)
        inputs = dict(req.inputs)
        cloud = inputs.pop("cloud", None)
        if cloud is None:
            raise ProblemError(422, BASE + "invalid-parameter", "The execute request has no 'cloud' input.",
                               field="inputs.cloud")
        try:
            params, truth, options = split_inputs(process, {k: unwrap(v) for k, v in inputs.items()})
        except ParameterError as exc:
            field = "inputs" if exc.parameter is None else f"inputs.{exc.parameter}"
            raise ProblemError(422, BASE + "invalid-parameter", str(exc), field=field) from None
        wanted = check_outputs(process, req.outputs)
        path, ext = await receive_cloud(cloud, files.job_dir(settings.jobs_dir, job_id), state)
        points = await check_cloud(state, path, ext, params, process, options)
        if points is None:  # a text cloud: its lines bound its points
            points = await run_in_threadpool(memory.count_lines, path)
        job = Job(job_id=job_id, status=JobStatus.accepted, input_path=path,
                  result_dir=files.result_dir(settings.jobs_dir, job_id), input_format=ext,
                  input_bytes=path.stat().st_size, params=params, truth=truth, message="Queued.", owner=owner,
                  process_id=process.id, options=options, outputs=wanted)
        await enqueue(request, state, job)
    info = status_info(request, job)
    asked_async = "respond-async" in (prefer or "").replace(" ", "").lower().split(",")
    if asked_async or not (0 < points <= settings.sync_max_points):
        return created(info, **({"Preference-Applied": "respond-async"} if asked_async else {}))
    return await _run_synchronously(request, state, job, owner, info.links[0].href)


async def _run_synchronously(request: Request, state, job: Job, owner: str | None, location: str) -> JSONResponse:
    """Wait for the job (it runs in the pool like any other) and answer its outputs document."""
    delay = 0.05
    while True:
        current = await run_in_threadpool(state.store.get, job.job_id)
        if current is None or current.status in FINISHED:
            break
        await anyio.sleep(delay)
        delay = min(delay * 1.5, 0.5)
    current = visible(current, owner)
    if current is None or current.status == JobStatus.dismissed:
        raise ProblemError(404, BASE + "job-dismissed", f"Job {job.job_id} was dismissed while it ran.")
    if current.status == JobStatus.failed:
        raise ProblemError(422, BASE + "job-failed", f"Job {job.job_id} failed: {current.message}",
                           headers={"Location": location})
    doc = await run_in_threadpool(outputs_document, request, state, current, owner)
    return JSONResponse(doc, status_code=200, headers={"Location": location})


def parse_execute_request(body: bytes) -> ExecuteRequest:
    """The JSON body -> a validated :class:`ExecuteRequest` (422 naming the field at fault)."""
    try:
        data = json.loads(body)
    except (ValueError, RecursionError) as exc:
        raise ProblemError(422, BASE + "invalid-request", f"The execute request is not valid JSON: {exc}.",
                           field="body") from None
    if not isinstance(data, dict):
        raise ProblemError(422, BASE + "invalid-request",
                           f"The execute request must be a JSON object; got a JSON {type(data).__name__}.",
                           field="body")
    try:
        return ExecuteRequest(**data)
    except ValidationError as exc:
        err = exc.errors()[0]
        field = ".".join(str(p) for p in err.get("loc", ())) or "body"
        raise ProblemError(422, BASE + "invalid-request", f"Invalid {field}: {err.get('msg')}.",
                           field=field) from None


def unwrap(value: Any) -> Any:
    """A parameter input given as a qualified value ``{"value": x}`` -> ``x``."""
    if isinstance(value, dict) and "value" in value and set(value) <= {"value", "mediaType", "encoding", "schema"}:
        return value["value"]
    return value


def check_outputs(process: Process, outputs: dict[str, Any] | None) -> dict[str, Any]:
    """The requested outputs, validated: id -> {"transmissionMode": ...} ({} = all, by default)."""
    wanted: dict[str, Any] = {}
    for output_id, spec in (outputs or {}).items():
        if process.output(output_id) is None:
            raise ProblemError(422, BASE + "invalid-parameter",
                               f"Process {process.id} has no output {output_id[:60]!r}; its outputs are: "
                               f"{', '.join(o.id for o in process.outputs)}.", field=f"outputs.{output_id[:60]}")
        spec = spec if isinstance(spec, dict) else {}
        mode = spec.get("transmissionMode")
        if mode is not None and mode not in TRANSMISSION:
            raise ProblemError(422, BASE + "invalid-parameter",
                               f"transmissionMode must be 'value' or 'reference'; got {mode!r}.",
                               field=f"outputs.{output_id}.transmissionMode")
        wanted[output_id] = {"transmissionMode": mode} if mode else {}
    return wanted


def _cloud_problem(status: int, kind: str, detail: str) -> ProblemError:
    return ProblemError(status, BASE + kind, detail, field="inputs.cloud")


def _format_of(media: str | None, where: str) -> str:
    fmt = CLOUD_MEDIA_TYPES.get((media or "").split(";")[0].strip().lower())
    if fmt is None:
        raise _cloud_problem(415, "unsupported-format",
                             f"The cloud's media type {media!r} ({where}) is not one this server reads: "
                             f"{', '.join(CLOUD_MEDIA_TYPES)}.")
    return fmt


async def receive_cloud(cloud: Any, dest, state) -> tuple[Any, str]:
    """Write the ``cloud`` input (inline base64, or fetched by reference) to ``input.<ext>``."""
    settings = state.settings
    if not isinstance(cloud, dict):
        raise _cloud_problem(422, "invalid-parameter", "The 'cloud' input must be a qualified value "
                             '{"value": <base64>, "mediaType": ...} or a reference {"href": <URL>}.')
    dest.mkdir(parents=True, exist_ok=True)
    if "href" in cloud:
        return await fetch_cloud(cloud, dest, state)
    value, media, encoding = cloud.get("value"), cloud.get("mediaType"), cloud.get("encoding", "base64")
    if not isinstance(value, str) or not value:
        raise _cloud_problem(422, "invalid-parameter", "The 'cloud' input's 'value' must be the file as a "
                             "non-empty base64 string.")
    if encoding != "base64":
        raise _cloud_problem(422, "invalid-parameter", f"The 'cloud' input's encoding must be 'base64'; got {encoding!r}.")
    ext = _format_of(media, "its mediaType")
    try:
        data = base64.b64decode(value, validate=True)
    except (binascii.Error, ValueError) as exc:
        raise _cloud_problem(422, "invalid-parameter", f"The 'cloud' input's value is not valid base64: {exc}.") from None
    path = files.input_path(settings.jobs_dir, dest.name, ext)
    await run_in_threadpool(files.atomic_write_bytes, path, data)
    return path, ext


def host_allowed(url: str, allowed: tuple[str, ...]) -> bool:
    """Whether ``url`` (http or https) names a host (or host:port) of ``allowed``."""
    parts = urlsplit(url)
    if parts.scheme not in ("http", "https") or not parts.hostname:
        return False
    host = parts.hostname.lower()
    names = {host} | ({f"{host}:{parts.port}"} if parts.port else set())
    return bool(names & {a.lower() for a in allowed})


async def fetch_cloud(cloud: dict[str, Any], dest, state) -> tuple[Any, str]:
    import httpx

    settings = state.settings
    url = cloud.get("href")
    if not isinstance(url, str):
        raise _cloud_problem(422, "invalid-parameter", "The 'cloud' reference's href must be a URL.")
    if not settings.fetch_allow:
        raise _cloud_problem(422, "reference-not-allowed",
                             "This server does not fetch inputs by reference (FEATDET_FETCH_ALLOW is empty): send "
                             "the cloud inline as base64, or upload it with POST /jobs.")
    if not host_allowed(url, settings.fetch_allow):
        raise _cloud_problem(422, "reference-not-allowed",
                             f"This server fetches inputs only from {', '.join(settings.fetch_allow)} "
                             "(FEATDET_FETCH_ALLOW) over http or https; the reference names another.")
    limit = settings.max_upload_bytes
    try:
        async with httpx.AsyncClient(follow_redirects=False, trust_env=False,
                                     timeout=httpx.Timeout(settings.upload_idle_timeout_s, connect=10.0)) as client:
            async with client.stream("GET", url) as r:
                if r.status_code != 200:
                    raise _cloud_problem(422, "reference-failed",
                                         f"Fetching the cloud answered HTTP {r.status_code} (redirects are not "
                                         "followed).")
                media = cloud.get("type") or cloud.get("mediaType")
                if media is None and r.headers.get("content-type", "").split(";")[0].strip() in CLOUD_MEDIA_TYPES:
                    media = r.headers["content-type"]
                if media is not None:
                    ext = _format_of(media, "the reference's type")
                else:
                    ext = extension_of(urlsplit(url).path)
                    if ext not in state.extensions:
                        raise _cloud_problem(415, "unsupported-format",
                                             "Cannot tell the referenced cloud's format: give its 'type' "
                                             f"(one of {', '.join(CLOUD_MEDIA_TYPES)}).")
                path = files.input_path(settings.jobs_dir, dest.name, ext)
                size = 0
                with open(path, "wb") as out:
                    async for chunk in r.aiter_bytes():
                        size += len(chunk)
                        if size > limit:
                            raise _cloud_problem(413, "payload-too-large",
                                                 f"The referenced cloud is larger than the limit of "
                                                 f"{limit / 1e6:g} MB (FEATDET_MAX_UPLOAD_MB).")
                        out.write(chunk)
    except httpx.HTTPError as exc:
        raise _cloud_problem(422, "reference-failed", f"Fetching the cloud failed: {type(exc).__name__}: {exc}.") from None
    if size == 0:
        raise _cloud_problem(422, "invalid-parameter", "The referenced cloud is empty.")
    return path, ext

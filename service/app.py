"""The FastAPI application: ``create_app(settings)``, and ``app`` for ``uvicorn service.app:app``.

Building the app has no side effects; its lifespan opens the job store, starts the
executor and recovers the jobs a previous run left behind.
"""

from __future__ import annotations

import logging
import os
from collections.abc import AsyncIterator, Callable
from contextlib import asynccontextmanager
from typing import Any

import anyio
from fastapi import Depends, FastAPI
from fastapi.middleware.cors import CORSMiddleware
from fastapi.openapi.utils import get_openapi

from . import __version__, logs, memory, processes, recovery
from .admission import MemoryGate
from .auth import KeyRing
from .deps import ServiceState, reject_unknown_query
from .executor import Executor, LocalProcessExecutor
from .metrics import ServiceMetrics
from .middleware import RequestContextMiddleware
from .problems import Problem, install_handlers
from .routes import health, jobs, meta, processes as process_routes, web
from .schemas import ExecuteRequest, JobParameters
from .settings import Settings
from .store import JobStore, SQLiteJobStore
from .worker import WorkerConfig

log = logging.getLogger("featdet.service")

#: Builds the executor from the settings, the store and the finished-job hook.
ExecutorFactory = Callable[[Settings, JobStore, ServiceMetrics], Executor]

DESCRIPTION = """\
Feature detection on point clouds, after *Robust and Accurate Feature Detection on
Point Clouds* (CAD 2023), as OGC API - Processes - Part 1: Core (1.0; classes core,
ogc-process-description, json, job-list, dismiss): four processes (`featdet-detect`,
`featdet-segment`, `featdet-lines`, `featdet-reconstruct`) run as jobs in one worker pool.

1. Submit: `POST /processes/{processID}/execution` (a JSON execute request, the cloud
   inline as base64) or `POST /jobs` (multipart: the cloud in `file`, optional `params`
   and `process`).
2. Poll `GET /jobs/{jobID}` until `status` is `successful` (or `failed`).
3. `GET /jobs/{jobID}/results`: the OGC outputs document (`format=outputs`, the default
   for jobs created through /processes), featdet's JSON (`format=json`, the default for
   POST /jobs), or one output's file (`ply`, `npy`, `obj`, `geojson`).

Every error is an RFC 9457 `application/problem+json` document (OGC exception types
for unknown processes and jobs, and results not ready).
"""

TAGS = [
    {"name": "processes", "description": "OGC API - Processes: conformance, the processes, execution."},
    {"name": "jobs", "description": "Submit clouds, follow jobs, fetch results."},
    {"name": "health", "description": "Liveness, readiness and metrics for operators."},
    {"name": "meta", "description": "Landing page and the bundled sample cloud."},
]


def supported_extensions() -> tuple[str, ...]:
    """Upload extensions the core can read (``featdet.io.SUPPORTED_FORMATS``)."""
    from featdet.io import SUPPORTED_FORMATS

    names = SUPPORTED_FORMATS.keys() if isinstance(SUPPORTED_FORMATS, dict) else SUPPORTED_FORMATS
    return tuple(sorted({str(n).lower().lstrip(".") for n in names}))


def worker_config(settings: Settings) -> WorkerConfig:
    """What a job's worker needs of the settings (either executor)."""
    return WorkerConfig(str(settings.db_path.resolve()), str(settings.data_dir.resolve()), settings.max_points,
                        settings.max_job_memory_mb, settings.memory_budget_mb)


def warm_cores() -> int:
    """Processes the first worker's warm-up may compile on (``featdet.kernels.warmup.warm_processes``:
    CPU affinity, cgroup CPU quota and memory), 1 without Numba."""
    from featdet import _backend

    if not _backend.HAVE_NUMBA:
        return 1
    from featdet.kernels.warmup import warm_processes

    return warm_processes()


def local_executor(settings: Settings, store: JobStore, metrics: ServiceMetrics) -> Executor:
    return LocalProcessExecutor(
        store,
        worker_config(settings),
        settings.jobs_dir.resolve(),
        workers=settings.workers,
        max_queue=settings.max_queue,
        job_timeout_s=settings.job_timeout_s,
        on_finished=metrics.job_finished,
        initargs=(settings.log_level, settings.log_format, os.getpid()),  # workers die with this process
        gate=MemoryGate(settings.memory_budget_mb),
        need=job_need,
        max_attempts=settings.job_attempts,
        warm_processes=warm_cores(),  # its first worker's warm-up runs alone on the machine
    )


def job_need(job, tiles_apart: bool = False) -> int | None:
    """Bytes a stored job will need: the detection's estimate plus its process's step
    (``tiles_apart``: a tiled job's tiles reserve their own, on a Dask cluster)."""
    return memory.job_need(job.input_path, job.input_format, job.params,
                           processes.extra_per_point(job.process_id, job.options), tiles_apart=tiles_apart)


def dask_job_need(job) -> int | None:
    """:func:`job_need` on a Dask cluster: the job's own process; each tile task reserves
    its own ``MEMORY`` (:func:`service.memory.tile_task_bytes`)."""
    return job_need(job, tiles_apart=True)


def dask_executor(settings: Settings, store: JobStore, metrics: ServiceMetrics) -> Executor:
    try:
        from .dask_executor import DaskExecutor
    except ImportError as exc:  # pragma: no cover - the extra is missing
        raise RuntimeError("FEATDET_EXECUTOR=dask needs the 'distributed' package: "
                           "pip install 'featdet[cluster]'") from exc
    return DaskExecutor(
        store,
        worker_config(settings),
        settings.jobs_dir.resolve(),
        scheduler=str(settings.dask_scheduler),
        max_queue=settings.max_queue,
        job_timeout_s=settings.job_timeout_s,
        on_finished=metrics.job_finished,
        need=dask_job_need,
        max_attempts=settings.job_attempts,
    )


def default_executor(settings: Settings, store: JobStore, metrics: ServiceMetrics) -> Executor:
    """The executor FEATDET_EXECUTOR names."""
    factory = dask_executor if settings.executor == "dask" else local_executor
    return factory(settings, store, metrics)


def create_app(settings: Settings | None = None, executor_factory: ExecutorFactory = default_executor) -> FastAPI:
    """The service, configured by ``settings`` (default: from ``FEATDET_*`` variables)."""
    settings = settings if settings is not None else Settings.load()

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        if not logs.has_handler():  # `uvicorn service.app:app`: featdet serve has done it
            logs.configure_logging(settings.log_level, settings.log_format)
        settings.jobs_dir.mkdir(parents=True, exist_ok=True)
        store = SQLiteJobStore(settings.db_path, settings.data_dir)
        metrics = ServiceMetrics()
        executor = executor_factory(settings, store, metrics)
        metrics.watch(store.count_by_status, executor.stats)
        executor.start()
        recovery.recover(store, executor, settings.jobs_dir.resolve(), settings.job_attempts)
        app.state.service = ServiceState(settings, store, executor, metrics, supported_extensions(),
                                         KeyRing(settings.api_keys))
        log.info("featdet service: data dir %s, %s, API keys %s", settings.data_dir.resolve(),
                 f"Dask scheduler {settings.dask_scheduler}" if settings.executor == "dask"
                 else f"{settings.workers} workers", "on" if settings.api_keys else "off")
        try:
            yield
        finally:
            app.state.service = None
            await anyio.to_thread.run_sync(executor.shutdown)
            if isinstance(store, SQLiteJobStore):
                store.close()

    app = FastAPI(
        title="featdet",
        version=__version__,
        summary="Feature detection on point clouds, as a job API.",
        description=DESCRIPTION,
        license_info={"name": "MIT", "identifier": "MIT"},
        openapi_tags=TAGS,
        lifespan=lifespan,
        dependencies=[Depends(reject_unknown_query)],
        # Swagger UI from packaged assets (routes/web.py), not a CDN; no ReDoc (it would
        # need its own bundle and web fonts from another host).
        docs_url=None,
        redoc_url=None,
    )
    app.state.service = None
    app.state.settings = settings
    if settings.cors_origins:
        app.add_middleware(
            CORSMiddleware,
            allow_origins=list(settings.cors_origins),
            allow_methods=["GET", "POST", "DELETE"],
            allow_headers=["*"],
            expose_headers=["Location", "Retry-After", "Preference-Applied"],
        )
    app.add_middleware(RequestContextMiddleware)  # outermost: ids on CORS answers too
    install_handlers(app)
    app.include_router(web.router)  # GET / (web app or JSON landing) and /docs
    app.include_router(meta.router)
    app.include_router(process_routes.router)
    app.include_router(jobs.router)
    app.include_router(health.router)
    app.mount(web.ASSETS, web.static_files(), name="web")
    app.openapi = lambda: _openapi(app, optional_auth=not settings.api_keys)  # type: ignore[method-assign]
    return app


#: OpenAPI links from a job's creation (and its status) to the operations on it, so that
#: clients and testers can follow a job (schemathesis' stateful phase does).
_JOB_LINKS = {
    "GetJobStatus": ("getJob", "The job's status."),
    "GetJobResults": ("getResults", "The job's results (404 result-not-ready until it is successful)."),
    "DismissJob": ("dismissJob", "Cancel the job, or remove it once finished."),
}


def _job_links(*names: str) -> dict[str, Any]:
    return {name: {"operationId": _JOB_LINKS[name][0], "description": _JOB_LINKS[name][1],
                   "parameters": {"jobID": "$response.body#/jobID"}} for name in names}


def _openapi(app: FastAPI, optional_auth: bool = True) -> dict[str, Any]:
    """FastAPI's document, with problem+json for every error, the upload's schema, links
    from job creation to the job's operations, and the bearer scheme marked optional when
    the server has no API keys (``optional_auth``): the document matches the configuration."""
    if app.openapi_schema is not None:
        return app.openapi_schema
    doc = get_openapi(
        title=app.title, version=app.version, summary=app.summary, description=app.description,
        routes=app.routes, tags=app.openapi_tags, license_info=app.license_info,
    )
    schemas = doc.setdefault("components", {}).setdefault("schemas", {})
    # FastAPI documents 422 with its own HTTPValidationError; ours is a Problem.
    for name in ("HTTPValidationError", "ValidationError"):
        schemas.pop(name, None)
    schemas["Problem"] = Problem.model_json_schema(ref_template="#/components/schemas/{model}")
    for name, sub in schemas["Problem"].pop("$defs", {}).items():
        schemas[name] = sub
    params = JobParameters.model_json_schema(ref_template="#/components/schemas/{model}")
    for name, sub in params.pop("$defs", {}).items():
        schemas.setdefault(name, sub)
    schemas["JobParameters"] = params
    schemas["ExecuteRequest"] = ExecuteRequest.model_json_schema(ref_template="#/components/schemas/{model}")
    for path in doc["paths"].values():
        for op in path.values():
            # Every operation refuses query parameters it does not take (deps.reject_unknown_query).
            op.setdefault("responses", {}).setdefault("422", {
                "description": "Invalid parameters, form fields or query parameters (an unknown "
                "query parameter too)."})
            for code, response in op.get("responses", {}).items():
                if str(code)[0] in "45":
                    response["content"] = {
                        "application/problem+json": {"schema": {"$ref": "#/components/schemas/Problem"}}
                    }
    for path, item in doc["paths"].items():
        for method, op in item.items():
            if op.get("security") and optional_auth:
                op["security"] = [{}, *op["security"]]
    ops = {op.get("operationId"): op for item in doc["paths"].values() for op in item.values()}
    for op_id, code in (("submitJob", "201"), ("execute", "201")):
        ops[op_id]["responses"][code]["links"] = _job_links("GetJobStatus", "GetJobResults", "DismissJob")
    ops["getJob"]["responses"]["200"]["links"] = _job_links("GetJobResults", "DismissJob")
    for op_id, pointer in (("getProcesses", "$response.body#/processes/0/id"), ("describeProcess", "$response.body#/id")):
        ops[op_id]["responses"]["200"]["links"] = {
            "Execute": {"operationId": "execute", "description": "Execute this process.",
                        "parameters": {"processID": pointer}},
            **({"DescribeProcess": {"operationId": "describeProcess", "description": "The first process's description.",
                                    "parameters": {"processID": pointer}}} if op_id == "getProcesses" else {}),
        }
    app.openapi_schema = doc
    return doc


app = create_app()

"""Liveness, readiness and Prometheus metrics."""

from __future__ import annotations

from fastapi import APIRouter
from fastapi.responses import PlainTextResponse

from ..deps import OwnerDep, StateDep
from ..metrics import CONTENT_TYPE
from ..problems import BASE, ProblemError, problem_responses
from ..schemas import Health, Readiness

router = APIRouter(tags=["health"])


@router.get("/health", summary="Liveness check", response_model=Health)
def health() -> Health:
    """Answers 200 as long as the HTTP server runs (for container health checks)."""
    return Health(status="ok")


@router.get(
    "/ready",
    summary="Readiness check",
    response_model=Readiness,
    responses=problem_responses(503),
)
def ready(state: StateDep) -> Readiness:
    """200 when the job store is readable and writable and at least one worker process
    (or, on a cluster, one Dask worker) can take a job; otherwise a 503 problem saying
    which part is not ready. Names the executor, the cluster and the live workers."""
    try:
        state.store.ping()
    except Exception as exc:
        raise ProblemError(503, BASE + "not-ready", f"The job store is not usable: {exc}.") from None
    stats = state.executor.stats()
    if not stats.accepting:
        raise ProblemError(503, BASE + "not-ready", "The worker pool is not running (starting or stopping).")
    if stats.live_workers < 1:
        if stats.executor == "dask":
            why = f" ({stats.cluster_error})" if stats.cluster_error else ""
            raise ProblemError(503, BASE + "not-ready",
                               f"No Dask worker is connected to the scheduler at {stats.cluster}{why}.")
        raise ProblemError(
            503, BASE + "not-ready",
            f"No worker process is ready yet (0 of {stats.workers}); they may still be starting.",
        )
    return Readiness(
        status="ready",
        workers=stats.workers,
        live_workers=stats.live_workers,
        running=stats.busy,
        queued=stats.queued,
        max_queue=state.settings.max_queue,
        executor=stats.executor,
        cluster=stats.cluster,
        worker_names=[name for name, _ in stats.worker_jobs],
    )


@router.get(
    "/metrics",
    summary="Prometheus metrics",
    response_class=PlainTextResponse,
    responses={200: {"description": "Metrics in the Prometheus text format.",
                     "content": {"text/plain": {"schema": {"type": "string", "description":
                                 "Prometheus text exposition format 0.0.4.",
                                 "example": 'featdet_jobs{status="running"} 1\n'}}}},
               **problem_responses(401)},
)
def metrics(state: StateDep, _owner: OwnerDep) -> PlainTextResponse:
    """Jobs by status, queue depth, workers, and the run-time histogram of successful jobs
    (of all clients), plus the API process's standard `process_*` metrics. With API keys,
    any valid key may read them."""
    return PlainTextResponse(state.metrics.render(), media_type=CONTENT_TYPE)

"""What a request handler can ask for: the running service's parts, as ``Annotated`` aliases."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Annotated

from fastapi import Depends, Request

from .executor import Executor
from .metrics import ServiceMetrics
from .problems import BASE, ProblemError
from .settings import Settings
from .store import JobStore


@dataclass
class ServiceState:
    """The service's parts, built by the app's lifespan and kept on ``app.state.service``."""

    settings: Settings
    store: JobStore
    executor: Executor
    metrics: ServiceMetrics
    extensions: tuple[str, ...]  # upload extensions the core reads


def get_state(request: Request) -> ServiceState:
    state = getattr(request.app.state, "service", None)
    if state is None:
        raise ProblemError(503, BASE + "not-ready", "The service is starting or stopping; retry shortly.")
    return state


def get_store(state: "StateDep") -> JobStore:
    return state.store


def get_executor(state: "StateDep") -> Executor:
    return state.executor


StateDep = Annotated[ServiceState, Depends(get_state)]
StoreDep = Annotated[JobStore, Depends(get_store)]
ExecutorDep = Annotated[Executor, Depends(get_executor)]

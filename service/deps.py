"""What a request handler can ask for: the running service's parts, as ``Annotated`` aliases."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Annotated

from fastapi import Depends, Request
from fastapi.security import HTTPAuthorizationCredentials

from .auth import KeyRing, authenticate, bearer_scheme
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
    keyring: KeyRing  # no keys: an open service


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


def get_owner(
    request: Request,
    state: StateDep,
    _credentials: Annotated[HTTPAuthorizationCredentials | None, Depends(bearer_scheme)],
) -> str | None:
    """The caller's owner id (:func:`service.auth.authenticate`); None when the server
    has no keys.  ``_credentials`` only puts the scheme in the OpenAPI document."""
    return authenticate(state.keyring, request.headers.get("authorization"))


OwnerDep = Annotated[str | None, Depends(get_owner)]


def reject_unknown_query(request: Request) -> None:
    """An app-wide dependency: a query parameter the operation does not take is a 422
    (a typo such as ``?stauts=running`` must not be silently ignored)."""
    route = request.scope.get("route")
    dependant = getattr(route, "dependant", None)
    if dependant is None or not request.query_params:
        return
    known: set[str] = set()
    stack = [dependant]
    while stack:  # the operation's query parameters, its dependencies' included
        d = stack.pop()
        known.update(getattr(p, "alias", None) or p.name for p in getattr(d, "query_params", ()))
        stack.extend(getattr(d, "dependencies", ()))
    for name in request.query_params:
        if name not in known:
            takes = ", ".join(sorted(known)) if known else "none"
            raise ProblemError(422, BASE + "invalid-request",
                               f"Unknown query parameter {name[:40]!r}; this operation takes: {takes}.",
                               field=f"query.{name[:40]}")

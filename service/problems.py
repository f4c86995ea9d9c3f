"""RFC 9457 problem details: one exception type and the app's central error handlers.

Every 4xx/5xx answer is ``application/problem+json`` with ``type``, ``title``,
``status``, ``detail`` and ``instance``; validation problems add ``field`` (the
first offending field) and ``errors`` (all of them).
"""

from __future__ import annotations

import errno
import logging
import sqlite3
from http import HTTPStatus
from typing import Any

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from pydantic import BaseModel, ConfigDict, Field
from starlette.exceptions import HTTPException as StarletteHTTPException

from featdet.errors import CloudFormatError, FeatdetError, ParameterError

log = logging.getLogger("featdet.service")

PROBLEM_JSON = "application/problem+json"
BASE = "https://featdet.dev/problems/"
OGC = "http://www.opengis.net/def/exceptions/ogcapi-processes-1/1.0/"

# type URI -> title; the titles are fixed per type (RFC 9457 §3.1.3), details vary.
TYPES: dict[str, str] = {
    BASE + "invalid-parameter": "Invalid detection parameter",
    BASE + "invalid-request": "Invalid request",
    BASE + "invalid-upload": "Invalid upload",
    BASE + "unsupported-format": "Unsupported point-cloud format",
    BASE + "payload-too-large": "Upload too large",
    BASE + "upload-timeout": "Upload too slow",
    BASE + "cloud-too-large": "Cloud too large",
    BASE + "unauthorized": "Unauthorized",
    BASE + "insufficient-storage": "Insufficient storage",
    BASE + "queue-full": "Job queue full",
    BASE + "quota-exceeded": "Too many jobs for this key",
    BASE + "invalid-cloud": "Invalid point cloud",
    BASE + "job-failed": "Job failed",
    BASE + "job-dismissed": "Job dismissed",
    BASE + "format-not-available": "Result format not available",
    BASE + "not-found": "Not found",
    BASE + "method-not-allowed": "Method not allowed",
    BASE + "not-acceptable": "Not acceptable",
    BASE + "not-ready": "Service not ready",
    BASE + "internal-error": "Internal server error",
    BASE + "reference-not-allowed": "Input by reference not allowed",
    BASE + "reference-failed": "Input by reference could not be fetched",
    OGC + "no-such-process": "No such process",
    OGC + "no-such-job": "No such job",
    OGC + "result-not-ready": "Result not ready",
}


class FieldProblem(BaseModel):
    """One offending field of a request."""

    field: str = Field(
        description="Where the problem is: 'file', 'params' or 'params.<name>' for the upload "
        "form, 'query.<name>' for a query parameter.",
        examples=["params.alpha"],
    )
    detail: str = Field(
        description="What is wrong with it and what is allowed.",
        examples=["The 'alpha' parameter must be a number in (0, 1). Got 7 instead."],
    )


class Problem(BaseModel):
    """An RFC 9457 problem details object."""

    model_config = ConfigDict(
        json_schema_extra={
            "examples": [
                {
                    "type": BASE + "invalid-parameter",
                    "title": "Invalid detection parameter",
                    "status": 422,
                    "detail": "The 'alpha' parameter must be a number in (0, 1). Got 7 instead.",
                    "instance": "/jobs",
                    "field": "params.alpha",
                    "errors": [
                        {
                            "field": "params.alpha",
                            "detail": "The 'alpha' parameter must be a number in (0, 1). Got 7 instead.",
                        }
                    ],
                }
            ]
        }
    )

    type: str = Field(
        description="URI identifying the kind of problem (stable; branch on this).",
        examples=[BASE + "invalid-parameter"],
    )
    title: str = Field(description="Short summary of the kind of problem.", examples=["Invalid detection parameter"])
    status: int = Field(description="The HTTP status code.", examples=[422])
    detail: str = Field(
        description="What went wrong in this occurrence, and how to fix it.",
        examples=["The 'alpha' parameter must be a number in (0, 1). Got 7 instead."],
    )
    instance: str = Field(description="Path of the request that had the problem.", examples=["/jobs"])
    field: str | None = Field(
        None, description="First offending field, for validation problems.", examples=["params.alpha"]
    )
    errors: list[FieldProblem] | None = Field(
        None, description="Every offending field, for validation problems.",
        examples=[[{"field": "params.alpha", "detail": "The 'alpha' parameter must be a number in (0, 1). Got 7 instead."}]],
    )


class ProblemError(Exception):
    """Raise anywhere in a request to answer with a problem document."""

    def __init__(
        self,
        status: int,
        type: str,
        detail: str,
        *,
        field: str | None = None,
        errors: list[FieldProblem] | None = None,
        headers: dict[str, str] | None = None,
    ):
        super().__init__(detail)
        assert type in TYPES, type
        self.status, self.type, self.detail = status, type, detail
        self.field = field
        self.errors = errors if errors is not None else (
            [FieldProblem(field=field, detail=detail)] if field else None
        )
        self.headers = headers


def problem_response(request: Request | None, exc: ProblemError) -> JSONResponse:
    headers = dict(exc.headers or {})
    rid = getattr(request.state, "request_id", None) if request is not None else None
    if rid:  # also on answers made outside the request middleware (500s)
        headers["X-Request-ID"] = rid
    body: dict[str, Any] = {
        "type": exc.type,
        "title": TYPES[exc.type],
        "status": exc.status,
        "detail": exc.detail,
        "instance": request.url.path if request is not None else "",
    }
    if exc.field is not None:
        body["field"] = exc.field
    if exc.errors:
        body["errors"] = [e.model_dump() for e in exc.errors]
    return JSONResponse(body, status_code=exc.status, headers=headers or None, media_type=PROBLEM_JSON)


def problem_responses(*codes: int) -> dict[int | str, dict[str, Any]]:
    """``responses=`` entries documenting problem answers for an operation."""
    out: dict[int | str, dict[str, Any]] = {}
    for code in codes:
        out[code] = {
            "model": Problem,
            "description": _RESPONSE_TEXT.get(code, HTTPStatus(code).phrase),
            "content": {PROBLEM_JSON: {"schema": {"$ref": "#/components/schemas/Problem"}}},
        }
    return out


_RESPONSE_TEXT = {
    400: "Malformed request (e.g. not a multipart body).",
    401: "An API key is required (the server has FEATDET_API_KEYS) and was missing or invalid.",
    404: "Not found: no such job, or its results are not ready.",
    413: "Upload larger than the limit (FEATDET_MAX_UPLOAD_MB), or a cloud with more points or "
         "needing more memory than the server allows.",
    408: "The upload stalled (no data for FEATDET_UPLOAD_IDLE_TIMEOUT seconds) or took longer than "
         "FEATDET_UPLOAD_TIMEOUT seconds.",
    415: "Unsupported media type or point-cloud format.",
    422: "Invalid parameters, form fields or query parameters.",
    429: "Job queue full, or this API key has FEATDET_MAX_JOBS_PER_KEY unfinished jobs; retry after "
         "the Retry-After seconds.",
    500: "Unexpected server error.",
    503: "Service not ready (worker pool or job store unusable).",
    507: "The server's disk is full; retry later.",
}

_HTTP_TYPES = {
    404: BASE + "not-found",
    405: BASE + "method-not-allowed",
    406: BASE + "not-acceptable",
    413: BASE + "payload-too-large",
}


def _field_of(loc: tuple[Any, ...]) -> str:
    parts = [str(p) for p in loc]
    if parts and parts[0] == "body":
        parts = parts[1:]
    return ".".join(parts) or "body"


def install_handlers(app: FastAPI) -> None:
    """Route every error the app can raise to a problem document."""

    @app.exception_handler(ProblemError)
    async def _problem(request: Request, exc: ProblemError) -> JSONResponse:
        return problem_response(request, exc)

    @app.exception_handler(StarletteHTTPException)
    async def _http(request: Request, exc: StarletteHTTPException) -> JSONResponse:
        type_ = _HTTP_TYPES.get(exc.status_code, BASE + ("internal-error" if exc.status_code >= 500 else "invalid-request"))
        detail = exc.detail if isinstance(exc.detail, str) else HTTPStatus(exc.status_code).phrase
        if exc.status_code == 404 and detail == "Not Found":
            detail = f"There is no resource at {request.url.path}; see /openapi.json for the API."
        headers = dict(getattr(exc, "headers", None) or {})
        if exc.status_code == 405:
            allowed = _allowed_methods(request)
            detail = f"{request.method} is not allowed on {request.url.path}" + (
                f"; allowed: {', '.join(allowed)}." if allowed else ".")
            if allowed:  # every route of the path, not only the first one matched
                headers["Allow"] = ", ".join(allowed)
        return problem_response(request, ProblemError(exc.status_code, type_, detail, headers=headers or None))

    @app.exception_handler(RequestValidationError)
    async def _validation(request: Request, exc: RequestValidationError) -> JSONResponse:
        errors = [
            FieldProblem(field=_field_of(tuple(e.get("loc", ()))), detail=_clean(e))
            for e in exc.errors()
        ]
        first = errors[0] if errors else FieldProblem(field="body", detail="Invalid request.")
        return problem_response(
            request,
            ProblemError(422, BASE + "invalid-request", f"Invalid {first.field}: {first.detail}",
                         field=first.field, errors=errors),
        )

    @app.exception_handler(ParameterError)
    async def _parameter(request: Request, exc: ParameterError) -> JSONResponse:
        field = "params" if exc.parameter is None else f"params.{exc.parameter}"
        return problem_response(request, ProblemError(422, BASE + "invalid-parameter", str(exc), field=field))

    @app.exception_handler(CloudFormatError)
    async def _cloud(request: Request, exc: CloudFormatError) -> JSONResponse:
        return problem_response(request, ProblemError(422, BASE + "invalid-cloud", str(exc), field="file"))

    @app.exception_handler(FeatdetError)
    async def _featdet(request: Request, exc: FeatdetError) -> JSONResponse:
        return problem_response(request, ProblemError(422, BASE + "invalid-request", str(exc)))

    @app.exception_handler(sqlite3.Error)
    async def _store(request: Request, exc: sqlite3.Error) -> JSONResponse:
        log.error("job store error on %s %s: %s", request.method, request.url.path, exc)
        return problem_response(request, ProblemError(
            503, BASE + "not-ready", f"The job store is not usable right now ({exc}); retry shortly.",
            headers={"Retry-After": "5"}))

    @app.exception_handler(OSError)
    async def _os(request: Request, exc: OSError) -> JSONResponse:
        if exc.errno in (errno.ENOSPC, errno.EDQUOT):
            log.error("disk full on %s %s: %s", request.method, request.url.path, exc)
            return problem_response(request, insufficient_storage())
        return await _unexpected(request, exc)

    @app.exception_handler(Exception)
    async def _unexpected(request: Request, exc: Exception) -> JSONResponse:
        log.exception("unhandled error on %s %s", request.method, request.url.path,
                      extra={"request_id": getattr(request.state, "request_id", None)})
        return problem_response(
            request,
            ProblemError(500, BASE + "internal-error",
                         "An unexpected error occurred; it has been logged. Please report it."),
        )


def _allowed_methods(request: Request) -> list[str]:
    """The documented methods of the request's path (from the app's OpenAPI document)."""
    import re

    app = request.app
    table = getattr(app.state, "allowed_methods", None)
    if table is None:
        table = []
        for template, item in app.openapi().get("paths", {}).items():
            pattern = re.sub(r"\\\{[^/]+?\\\}", "[^/]+", re.escape(template))
            table.append((re.compile(pattern + "$"), sorted(m.upper() for m in item)))
        app.state.allowed_methods = table
    methods: set[str] = set()
    for pattern, names in table:
        if pattern.match(request.url.path):
            methods.update(names)
    return sorted(methods)


def insufficient_storage() -> ProblemError:
    return ProblemError(507, BASE + "insufficient-storage",
                        "The server's disk is full, so it cannot store this upload; retry later.",
                        headers={"Retry-After": "60"})


def _clean(err: dict[str, Any]) -> str:
    msg = str(err.get("msg", "invalid value"))
    if "input" in err and err.get("type") not in ("missing",):
        msg += f" (got {err['input']!r})"
    return msg

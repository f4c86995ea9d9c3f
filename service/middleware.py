"""Request context: an ``X-Request-ID`` on every response, and one access-log line per request.

A client-supplied ``X-Request-ID`` is kept when it is sane (1-128 characters of
``A-Z a-z 0-9 . _ : / + = @ -``), else a fresh one is made.  The id is on every
response (problem documents included), in every log line written while the request
is handled, and in the access-log line (method, path, status, duration_ms, job_id).
A plain ASGI middleware, so streamed uploads and downloads pass through untouched.
"""

from __future__ import annotations

import logging
import re
import time
import uuid

from starlette.datastructures import MutableHeaders
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from .logs import job_id_var, request_id_var

access_log = logging.getLogger("featdet.service.access")

HEADER = "X-Request-ID"
_SANE = re.compile(r"[A-Za-z0-9._:/+=@-]{1,128}")
_JOB_PATH = re.compile(r"^/jobs/([^/]+)")


def request_id_from(scope: Scope) -> str:
    for name, value in scope.get("headers", ()):
        if name == b"x-request-id":
            try:
                text = value.decode("ascii")
            except UnicodeDecodeError:
                break
            if _SANE.fullmatch(text):
                return text
            break
    return uuid.uuid4().hex


class RequestContextMiddleware:
    def __init__(self, app: ASGIApp):
        self.app = app

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        rid = request_id_from(scope)
        state = scope.setdefault("state", {})
        state["request_id"] = rid
        path = scope.get("path", "")
        m = _JOB_PATH.match(path)
        path_job = m.group(1)[:64] if m else None
        job_token = job_id_var.set(path_job)
        rid_token = request_id_var.set(rid)
        start = time.perf_counter()
        status = {"code": 500}

        async def send_with_id(message: Message) -> None:
            if message["type"] == "http.response.start":
                status["code"] = message["status"]
                MutableHeaders(scope=message)[HEADER] = rid
            await send(message)

        try:
            await self.app(scope, receive, send_with_id)
        finally:
            client = scope.get("client")
            access_log.info(
                "%s %s %d", scope.get("method"), path, status["code"],
                extra={"method": scope.get("method"), "path": path, "status": status["code"],
                       "duration_ms": round((time.perf_counter() - start) * 1000, 2),
                       "job_id": state.get("job_id") or path_job,  # POST /jobs: the job it created
                       "client": f"{client[0]}:{client[1]}" if client else None},
            )
            request_id_var.reset(rid_token)
            job_id_var.reset(job_token)

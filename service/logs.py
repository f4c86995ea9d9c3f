"""Structured logs: one JSON object per line, with the request and job they concern.

Every record of the ``featdet`` loggers (and uvicorn's, under ``featdet serve``)
carries ``time`` (RFC 3339, UTC), ``level``, ``logger``, ``message``, and the
``request_id`` / ``job_id`` of the request or job being handled, taken from context
variables that the request middleware and the worker set.  The access log
(logger ``featdet.service.access``) adds ``method``, ``path``, ``status`` and
``duration_ms``.  ``FEATDET_LOG_FORMAT=text`` gives plain lines instead.
"""

from __future__ import annotations

import contextlib
import contextvars
import json
import logging
import sys
import time
from collections.abc import Iterator
from typing import Any

request_id_var: contextvars.ContextVar[str | None] = contextvars.ContextVar("featdet_request_id", default=None)
job_id_var: contextvars.ContextVar[str | None] = contextvars.ContextVar("featdet_job_id", default=None)

# Fields a record may carry through ``extra=`` and that the JSON line shows.
EXTRA_FIELDS = ("method", "path", "status", "duration_ms", "client", "process")
_HANDLER_MARK = "_featdet_handler"


class ContextFilter(logging.Filter):
    """Adds ``request_id`` and ``job_id`` from the context to every record."""

    def filter(self, record: logging.LogRecord) -> bool:
        if getattr(record, "request_id", None) is None:
            record.request_id = request_id_var.get()
        if getattr(record, "job_id", None) is None:
            record.job_id = job_id_var.get()
        return True


class JsonFormatter(logging.Formatter):
    """One JSON object per line."""

    def __init__(self, process: str | None = None):
        super().__init__()
        self.process = process

    def format(self, record: logging.LogRecord) -> str:
        t = time.gmtime(record.created)
        doc: dict[str, Any] = {
            "time": time.strftime("%Y-%m-%dT%H:%M:%S", t) + f".{int(record.msecs):03d}Z",
            "level": record.levelname.lower(),
            "logger": record.name,
            "message": record.getMessage(),
            "request_id": getattr(record, "request_id", None),
        }
        job_id = getattr(record, "job_id", None)
        if job_id is not None:
            doc["job_id"] = job_id
        for name in EXTRA_FIELDS:
            value = getattr(record, name, None)
            if value is not None:
                doc[name] = value
        if self.process and "process" not in doc:
            doc["process"] = self.process
        if record.exc_info:
            doc["exception"] = self.formatException(record.exc_info)
        # ASCII only: U+2028, U+0085 and friends in a client-chosen path must not split the line.
        return json.dumps(doc, ensure_ascii=True, default=str)


class TextFormatter(logging.Formatter):
    def __init__(self) -> None:
        super().__init__("%(levelname)s:     %(name)s: %(message)s")

    def format(self, record: logging.LogRecord) -> str:
        text = super().format(record)
        ids = [f"{k}={getattr(record, k)}" for k in ("request_id", "job_id") if getattr(record, k, None)]
        return f"{text} [{' '.join(ids)}]" if ids else text


def make_handler(log_format: str = "json", process: str | None = None) -> logging.Handler:
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(JsonFormatter(process) if log_format == "json" else TextFormatter())
    handler.addFilter(ContextFilter())
    setattr(handler, _HANDLER_MARK, True)
    return handler


def configure_logging(level: str = "info", log_format: str = "json", *, process: str | None = None,
                      uvicorn: bool = False) -> None:
    """Send the ``featdet`` loggers (and uvicorn's, if asked) to stderr in ``log_format``.

    Idempotent: a second call replaces the handler this module installed.
    """
    names = ["featdet"] + (["uvicorn", "uvicorn.error"] if uvicorn else [])
    for name in names:
        logger = logging.getLogger(name)
        for h in list(logger.handlers):
            if getattr(h, _HANDLER_MARK, False) or (uvicorn and name.startswith("uvicorn")):
                logger.removeHandler(h)
        logger.addHandler(make_handler(log_format, process))
        logger.setLevel(level.upper())
        logger.propagate = False
    if uvicorn:  # our access log replaces uvicorn's
        logging.getLogger("uvicorn.access").disabled = True


def has_handler() -> bool:
    return any(getattr(h, _HANDLER_MARK, False) for h in logging.getLogger("featdet").handlers)


@contextlib.contextmanager
def job_context(job_id: str) -> Iterator[None]:
    token = job_id_var.set(job_id)
    try:
        yield
    finally:
        job_id_var.reset(token)

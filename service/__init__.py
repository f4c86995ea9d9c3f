"""featdet's HTTP detection service (FastAPI), shaped after OGC API - Processes.

``uvicorn service.app:app`` or ``featdet serve`` starts it; see README.md.
"""

from __future__ import annotations

from importlib import metadata


def _version() -> str:
    try:
        return metadata.version("featdet")
    except metadata.PackageNotFoundError:  # running from a source tree
        return "0.1.0"


__version__ = _version()

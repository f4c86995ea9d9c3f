"""Fixtures for the service tests: a real uvicorn server on a loopback port, real workers."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest
from svc_helpers import Server, served

from service.store import SQLiteJobStore


@pytest.fixture(scope="session")
def server(tmp_path_factory) -> Iterator[Server]:
    """The shared server: 2 workers, upload limit 1 MB (the sample is 38 kB)."""
    yield from served(tmp_path_factory, "srv", {"FEATDET_MAX_UPLOAD_MB": "1"})


@pytest.fixture
def client(server: Server) -> Iterator[httpx.Client]:
    with httpx.Client(base_url=server.url, timeout=30) as c:
        yield c



@pytest.fixture
def store(tmp_path: Path) -> SQLiteJobStore:
    """A fresh SQLite job store in the test's directory."""
    return SQLiteJobStore(tmp_path / "jobs.sqlite3", tmp_path)

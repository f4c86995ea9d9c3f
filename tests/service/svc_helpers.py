"""Helpers for the service tests: a real server in a subprocess, polling, problem checks.

Each server is a subprocess (``python -m service serve`` or ``python -m uvicorn
service.app:app``) with its own temporary data dir, so a test can stop one and start
another on the same directory exactly as an operator would.
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import httpx

REPO = Path(__file__).resolve().parents[2]
SAMPLE = REPO / "featdet" / "data" / "sample.ply"
SAMPLE_POINTS = 2904
# Minutes of work on the sample (O(K^2) splitting of balls holding the whole cube, ten
# rounds): always cancelled, killed or timed out long before it ends.
SLOW = {"preset": "paper", "splitting": "naive", "radius": 50, "rounds": 10}


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@dataclass
class Server:
    data_dir: Path
    env: dict[str, str] = field(default_factory=dict)
    use_uvicorn_cli: bool = False
    port: int = 0
    proc: subprocess.Popen | None = None
    log_path: Path | None = None

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.port}"

    def start(self, timeout: float = 180.0, *, same_port: bool = False) -> "Server":
        if not (same_port and self.port):
            self.port = free_port()
        env = {**os.environ, "PYTHONPATH": str(REPO), "FEATDET_DATA_DIR": str(self.data_dir),
               "FEATDET_WORKERS": "2", "FEATDET_LOG_LEVEL": "warning", **self.env}
        if self.use_uvicorn_cli:
            cmd = [sys.executable, "-m", "uvicorn", "service.app:app", "--host", "127.0.0.1",
                   "--port", str(self.port), "--log-level", "warning"]
        else:
            cmd = [sys.executable, "-m", "service", "serve", "--host", "127.0.0.1", "--port", str(self.port)]
        self.log_path = self.data_dir.parent / f"server-{self.port}.log"
        log = open(self.log_path, "wb")
        self.proc = subprocess.Popen(cmd, cwd=REPO, env=env, stdout=log, stderr=subprocess.STDOUT)
        log.close()
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise RuntimeError(f"server exited with {self.proc.returncode}:\n{self.log()}")
            try:
                if httpx.get(self.url + "/ready", timeout=2).status_code == 200:
                    return self
            except httpx.HTTPError:
                pass
            time.sleep(0.2)
        self.stop()
        raise RuntimeError(f"server not ready after {timeout} s:\n{self.log()}")

    def stop(self) -> None:
        if self.proc is None:
            return
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)  # graceful: lifespan shutdown runs
            try:
                self.proc.wait(timeout=30)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self.proc = None

    def kill(self) -> None:
        """SIGKILL the server, as a crash or the OOM killer would: no shutdown code runs."""
        if self.proc is not None:
            self.proc.kill()
            self.proc.wait()
            self.proc = None

    def log(self) -> str:
        return self.log_path.read_text(errors="replace") if self.log_path and self.log_path.exists() else ""


def served(tmp_path_factory, name: str, env: dict[str, str]) -> Iterator[Server]:
    """A server fixture's body (``yield from``): a server on a fresh data dir, stopped after."""
    srv = Server(tmp_path_factory.mktemp(name) / "data", env=env).start()
    try:
        yield srv
    finally:
        srv.stop()


def submit(client: httpx.Client, path: Path = SAMPLE, params: dict | str | None = None,
           filename: str | None = None, content: bytes | None = None, process: str | None = None) -> httpx.Response:
    """POST /jobs with a file (from ``path`` or ``content``), optional params and process."""
    import json

    data = {}
    if params is not None:
        data["params"] = params if isinstance(params, str) else json.dumps(params)
    if process is not None:
        data["process"] = process
    data = data or None
    body = content if content is not None else path.read_bytes()
    return client.post("/jobs", files={"file": (filename or path.name, body)}, data=data)


def wait_for(client: httpx.Client, job_id: str, statuses=("successful", "failed", "dismissed"),
             timeout: float = 90.0) -> dict:
    """Poll the job until its status is one of ``statuses``; return its statusInfo."""
    deadline = time.monotonic() + timeout
    while True:
        info = client.get(f"/jobs/{job_id}").json()
        if info["status"] in statuses:
            return info
        if time.monotonic() > deadline:
            raise AssertionError(f"job {job_id} still {info['status']} after {timeout} s: {info}")
        time.sleep(0.1)


def wait(pred, timeout: float, what: str) -> None:
    """Poll ``pred`` until it is true; fail naming ``what`` after ``timeout`` seconds."""
    deadline = time.monotonic() + timeout
    while not pred():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.05)


def assert_problem(r: httpx.Response, status: int, type_suffix: str, field: str | None = None) -> dict:
    """The response is an RFC 9457 problem of the given status and type."""
    assert r.status_code == status, r.text
    assert r.headers["content-type"].startswith("application/problem+json"), r.headers
    body = r.json()
    assert body["status"] == status
    assert body["type"].endswith("/" + type_suffix), body
    assert body["title"] and body["detail"] and body["instance"]
    if field is not None:
        assert body["field"] == field, body
        assert any(e["field"] == field for e in body["errors"])
    return body

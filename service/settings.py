"""Service configuration: one frozen model, read from flags and ``FEATDET_*`` variables.

Each field's ``env`` extra names its environment variable; README.md's
configuration table lists the same names (a test keeps them in step).
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator


class SettingsError(ValueError):
    """A configuration value (flag or environment variable) is invalid."""


def _default_workers() -> int:
    return max(1, os.cpu_count() or 1)


class Settings(BaseModel):
    """Everything the service can be configured with."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    data_dir: Path = Field(
        Path("featdet-data"),
        description="Directory holding the job store (SQLite) and every job's input and results.",
        json_schema_extra={"env": "FEATDET_DATA_DIR", "flag": "--data-dir"},
    )
    store_path: Path | None = Field(
        None,
        description="The job store's SQLite file (default: `jobs.sqlite3` in the data dir). On a "
        "cluster, where the data dir is a network file system, put it on the service's local disk: "
        "SQLite must not live on a network file system (only the service opens it).",
        json_schema_extra={"env": "FEATDET_STORE_PATH", "flag": "--store-path"},
    )
    host: str = Field(
        "127.0.0.1",
        description="Address `featdet serve` listens on (0.0.0.0 in the container).",
        json_schema_extra={"env": "FEATDET_HOST", "flag": "--host"},
    )
    port: int = Field(
        8000,
        ge=0,
        le=65535,
        description="TCP port `featdet serve` listens on.",
        json_schema_extra={"env": "FEATDET_PORT", "flag": "--port"},
    )
    workers: int = Field(
        default_factory=_default_workers,
        ge=1,
        le=256,
        description="Number of detection worker processes (default: the number of CPUs). "
        "The HTTP server itself is one process.",
        json_schema_extra={"env": "FEATDET_WORKERS", "flag": "--workers"},
    )
    executor: Literal["local", "dask"] = Field(
        "local",
        description="Where jobs run: `local` (a pool of FEATDET_WORKERS processes on this machine) "
        "or `dask` (the workers of a Dask cluster, whose scheduler FEATDET_DASK_SCHEDULER names; "
        "needs the `cluster` extra and a data dir every worker reads and writes at the same path).",
        json_schema_extra={"env": "FEATDET_EXECUTOR", "flag": "--executor"},
    )
    dask_scheduler: str | None = Field(
        None,
        description="Address of the Dask scheduler for `--executor dask`, e.g. `tcp://10.0.0.5:8786`.",
        json_schema_extra={"env": "FEATDET_DASK_SCHEDULER", "flag": "--dask-scheduler"},
    )
    max_upload_mb: float = Field(
        200.0,
        gt=0,
        description="Largest accepted upload (the whole request body), in MB (10^6 bytes); "
        "larger ones are answered 413 while streaming.",
        json_schema_extra={"env": "FEATDET_MAX_UPLOAD_MB", "flag": "--max-upload-mb"},
    )
    upload_idle_timeout_s: float = Field(
        30.0,
        gt=0,
        description="Seconds an upload may go without sending any data; a stalled upload is "
        "answered 408 and its connection closed, so slow clients cannot hold the server's "
        "connections.",
        json_schema_extra={"env": "FEATDET_UPLOAD_IDLE_TIMEOUT", "flag": "--upload-idle-timeout"},
    )
    upload_timeout_s: float = Field(
        900.0,
        gt=0,
        description="Most seconds one upload may take from its first byte to its last; past it, 408.",
        json_schema_extra={"env": "FEATDET_UPLOAD_TIMEOUT", "flag": "--upload-timeout"},
    )
    max_jobs_per_key: int = Field(
        0,
        ge=0,
        description="Most unfinished (queued or running) jobs one API key may have; past it POST "
        "/jobs answers 429 to that key only, so one client cannot fill the queue for the others. "
        "0 = no quota (and none without FEATDET_API_KEYS).",
        json_schema_extra={"env": "FEATDET_MAX_JOBS_PER_KEY", "flag": "--max-jobs-per-key"},
    )
    max_queue: int = Field(
        32,
        ge=0,
        description="Jobs that may wait for a free worker; past that POST /jobs answers 429.",
        json_schema_extra={"env": "FEATDET_MAX_QUEUE", "flag": "--max-queue"},
    )
    job_timeout_s: float = Field(
        3600.0,
        gt=0,
        description="Time limit of one running job, in seconds; a job past it is stopped and failed.",
        json_schema_extra={"env": "FEATDET_JOB_TIMEOUT", "flag": "--job-timeout"},
    )
    job_attempts: int = Field(
        2,
        ge=1,
        le=10,
        description="Times a job may be started. A job that was running when the server stopped "
        "or crashed is queued again (first in line) until it has been started this often, then "
        "failed with a message saying so; 1 = never start a job twice. In the local pool a job whose "
        "own worker crashed is not retried (the job may be the cause); on a Dask cluster a job whose "
        "worker was lost runs again on another worker within the same count.",
        json_schema_extra={"env": "FEATDET_JOB_ATTEMPTS", "flag": "--job-attempts"},
    )
    max_points: int = Field(
        20_000_000,
        ge=1,
        description="Largest accepted cloud, in points; larger inputs fail with a message.",
        json_schema_extra={"env": "FEATDET_MAX_POINTS", "flag": "--max-points"},
    )
    cors_origins: tuple[str, ...] = Field(
        (),
        description="Origins allowed to call the API from a browser, comma-separated "
        "(`*` for any); empty turns CORS off.",
        json_schema_extra={"env": "FEATDET_CORS_ORIGINS", "flag": "--cors-origins"},
    )
    max_job_memory_mb: float = Field(
        0.0,
        ge=0,
        description="Most memory one job may use, in MB; 0 = as much as is available. Each job's "
        "memory is estimated from its point count and radius before it runs, and a job that would "
        "need more than this or than the machine has available (MemAvailable, or the container's "
        "limit) is refused: at upload time (413) when the file's header declares its points, else "
        "it fails before the detection allocates anything.",
        json_schema_extra={"env": "FEATDET_MAX_JOB_MEMORY_MB", "flag": "--max-job-memory-mb"},
    )
    memory_budget_mb: float = Field(
        0.0,
        ge=0,
        description="Most memory all running jobs together may use, in MB; 0 = no budget beyond "
        "the machine's. A queued job starts only when its estimated memory fits beside what the "
        "running jobs have reserved, within this budget and within the memory the machine has "
        "free; otherwise it waits at the head of the queue (first in, first out). A job whose "
        "estimate exceeds the whole budget is refused (413 at upload when the header declares "
        "its points, else it fails).",
        json_schema_extra={"env": "FEATDET_MEMORY_BUDGET_MB", "flag": "--memory-budget-mb"},
    )
    api_keys: tuple[str, ...] = Field(
        (),
        repr=False,
        description="API keys, comma-separated (each at least 16 characters); when set, requests "
        "to /jobs and /metrics need `Authorization: Bearer <key>` and each key sees only its own "
        "jobs. Empty: no authentication. Environment only (a flag would show the keys to `ps`).",
        json_schema_extra={"env": "FEATDET_API_KEYS", "flag": None},
    )
    fetch_allow: tuple[str, ...] = Field(
        (),
        description="Hosts an OGC execute request may name inputs by reference from (`{\"href\": URL}`), "
        "comma-separated host names or `host:port`; the server fetches such a URL itself (http or https, "
        "no redirects, within FEATDET_MAX_UPLOAD_MB). Empty: inputs by reference are refused, since a "
        "server that fetches any URL can be made to reach internal hosts (SSRF).",
        json_schema_extra={"env": "FEATDET_FETCH_ALLOW", "flag": "--fetch-allow"},
    )
    sync_max_points: int = Field(
        200_000,
        ge=0,
        description="Largest cloud, in points, that an OGC execute request without `Prefer: "
        "respond-async` runs synchronously (the answer is the outputs document); larger ones, and "
        "text clouds of more lines, run as asynchronous jobs (201 and the job's status). 0 = never "
        "synchronously.",
        json_schema_extra={"env": "FEATDET_SYNC_MAX_POINTS", "flag": "--sync-max-points"},
    )
    log_level: str = Field(
        "info",
        description="Log level of the server: critical, error, warning, info or debug.",
        json_schema_extra={"env": "FEATDET_LOG_LEVEL", "flag": "--log-level"},
    )
    log_format: Literal["json", "text"] = Field(
        "json",
        description="Log format: `json` (one JSON object per line: time, level, request_id, "
        "method, path, status, duration_ms, job_id, ...) or `text`.",
        json_schema_extra={"env": "FEATDET_LOG_FORMAT", "flag": "--log-format"},
    )

    @model_validator(mode="after")
    def _check_executor(self) -> "Settings":
        if self.executor == "dask" and not self.dask_scheduler:
            raise ValueError("executor 'dask' needs FEATDET_DASK_SCHEDULER (--dask-scheduler tcp://HOST:PORT)")
        return self

    @field_validator("cors_origins", "fetch_allow", mode="before")
    @classmethod
    def _split_origins(cls, value: Any) -> Any:
        if isinstance(value, str):
            return tuple(o.strip() for o in value.split(",") if o.strip())
        return value

    @field_validator("api_keys", mode="before")
    @classmethod
    def _split_keys(cls, value: Any) -> Any:
        if isinstance(value, str):
            value = tuple(k.strip() for k in value.split(",") if k.strip())
        for key in value:
            if len(key) < 16 or not key.isascii() or not key.isprintable() or any(c.isspace() for c in key):
                raise ValueError("each API key must be at least 16 printable ASCII characters, without spaces")
        return value

    @field_validator("log_level")
    @classmethod
    def _check_level(cls, value: str) -> str:
        value = value.lower()
        if value not in {"critical", "error", "warning", "info", "debug"}:
            raise ValueError("must be one of critical, error, warning, info, debug")
        return value

    # Paths derived from data_dir, in one place so the store, the executor and the
    # workers agree on the layout.
    @property
    def db_path(self) -> Path:
        return self.store_path if self.store_path is not None else self.data_dir / "jobs.sqlite3"

    @property
    def jobs_dir(self) -> Path:
        return self.data_dir / "jobs"

    @property
    def max_upload_bytes(self) -> int:
        return int(self.max_upload_mb * 1_000_000)

    @classmethod
    def env_names(cls) -> dict[str, str]:
        """Field name -> environment variable."""
        return {
            name: field.json_schema_extra["env"]  # type: ignore[index]
            for name, field in cls.model_fields.items()
        }

    @classmethod
    def load(cls, environ: Mapping[str, str] | None = None, **overrides: Any) -> "Settings":
        """Settings from ``FEATDET_*`` variables, then ``overrides`` (flags; None = not given).

        Raises :class:`SettingsError` naming the variable or flag at fault.
        """
        environ = os.environ if environ is None else environ
        values: dict[str, Any] = {}
        origin: dict[str, str] = {}
        for name, env in cls.env_names().items():
            if env in environ and environ[env] != "":
                values[name] = environ[env]
                origin[name] = env
        for name, value in overrides.items():
            if value is not None:
                values[name] = value
                origin[name] = cls.model_fields[name].json_schema_extra["flag"] or name  # type: ignore[index]
        try:
            return cls(**values)
        except ValidationError as exc:
            err = exc.errors()[0]
            name = str(err["loc"][0]) if err["loc"] else ""
            if not name:  # a check across fields (_check_executor)
                raise SettingsError(f"Invalid configuration: {err['msg'].removeprefix('Value error, ')}.") from None
            where = origin.get(name, name)
            got = "" if name == "api_keys" else f" (got {err.get('input')!r})"  # never echo keys
            raise SettingsError(f"Invalid {where}: {err['msg']}{got}.") from None

"""The job store: a storage-neutral interface and its SQLite implementation.

A job row points to its files (``input_path``, ``result_dir``); no array is kept in
the store.  Status changes are compare-and-set (``from_status``), so the API process
and a worker process can both write without overwriting each other's decision
(a job dismissed by a client stays dismissed even if its worker finishes later).
"""

from __future__ import annotations

import json
import sqlite3
import threading
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from datetime import datetime, timezone
from enum import Enum
from pathlib import Path
from typing import Any, Protocol


class JobStatus(str, Enum):
    """Status of a job, as in OGC API - Processes (statusCode)."""

    accepted = "accepted"
    running = "running"
    successful = "successful"
    failed = "failed"
    dismissed = "dismissed"

    @property
    def finished(self) -> bool:
        return self in FINISHED


UNFINISHED = (JobStatus.accepted, JobStatus.running)
FINISHED = (JobStatus.successful, JobStatus.failed, JobStatus.dismissed)


def utcnow() -> datetime:
    return datetime.now(timezone.utc)


def _to_text(t: datetime | None) -> str | None:
    # Fixed-width UTC text: sorts like the instants it names.
    return None if t is None else t.astimezone(timezone.utc).strftime("%Y-%m-%dT%H:%M:%S.%fZ")


def _from_text(s: str | None) -> datetime | None:
    return None if s is None else datetime.strptime(s, "%Y-%m-%dT%H:%M:%S.%fZ").replace(tzinfo=timezone.utc)


@dataclass(frozen=True)
class Job:
    """One job row.

    ``params`` are the detection parameters exactly as the client gave them (already
    validated); ``truth`` the ground-truth source, if any.  ``input_path`` and
    ``result_dir`` are absolute here and stored relative to the data dir.
    """

    job_id: str
    status: JobStatus
    input_path: Path
    result_dir: Path
    input_format: str
    input_bytes: int
    params: dict[str, Any] = field(default_factory=dict)
    truth: str | None = None
    message: str = ""
    progress: int = 0
    created: datetime = field(default_factory=utcnow)
    started: datetime | None = None
    finished: datetime | None = None
    updated: datetime = field(default_factory=utcnow)
    worker_pid: int | None = None  # the local worker process (None on a cluster)
    worker: str | None = None  # who runs it: "local pid N", or a cluster worker's name and address
    owner: str | None = None  # "sha256:<digest of the API key>"; None without keys
    attempts: int = 0  # times a worker started it (a restart may queue it again)
    process_id: str = "featdet-detect"  # an id of service.processes.PROCESSES
    options: dict[str, Any] = field(default_factory=dict)  # the process's own inputs, validated
    # The outputs an OGC execute request asked for (id -> {"transmissionMode": ...}): the
    # job's results default to the OGC outputs document. None: submitted by POST /jobs.
    outputs: dict[str, Any] | None = None

    @property
    def duration_s(self) -> float | None:
        if self.started is None or self.finished is None:
            return None
        return (self.finished - self.started).total_seconds()


class JobStore(Protocol):
    """What the service needs from a job store (SQLite here; a database on a cluster)."""

    def create(self, job: Job) -> None: ...

    def get(self, job_id: str) -> Job | None: ...

    def list(
        self, statuses: Sequence[JobStatus] = (), limit: int = 50, offset: int = 0,
        owner: str | None = None, process_ids: Sequence[str] = (),
    ) -> tuple[list[Job], int]:
        """Jobs newest first, and the number matching ``statuses`` (all when empty),
        ``owner`` (any when None) and ``process_ids`` (any when empty)."""
        ...

    def count_by_status(self) -> dict[JobStatus, int]: ...

    def ids_with_status(self, status: JobStatus) -> list[str]:
        """Ids of the jobs with ``status``, oldest first."""
        ...

    def mark_running(self, job_id: str, worker_pid: int | None, worker: str | None = None) -> bool:
        """accepted -> running (one more attempt) on ``worker`` (default: "local pid
        <worker_pid>"); False if the job is no longer accepted."""
        ...

    def requeue(self, job_id: str, message: str) -> bool:
        """running -> accepted (to be started again); False if the job is no longer running."""
        ...

    def set_progress(self, job_id: str, progress: int, message: str) -> bool:
        """Update a running job's progress; False if it is no longer running."""
        ...

    def finish(
        self,
        job_id: str,
        status: JobStatus,
        message: str,
        from_status: Iterable[JobStatus] = UNFINISHED,
    ) -> bool:
        """Move a job to a final ``status`` if it is in ``from_status``."""
        ...

    def delete(self, job_id: str) -> bool: ...

    def ping(self) -> None:
        """Raise if the store cannot be read and written."""
        ...


_SCHEMA = """
CREATE TABLE IF NOT EXISTS jobs (
    job_id       TEXT PRIMARY KEY,
    status       TEXT NOT NULL,
    message      TEXT NOT NULL,
    progress     INTEGER NOT NULL,
    created      TEXT NOT NULL,
    started      TEXT,
    finished     TEXT,
    updated      TEXT NOT NULL,
    input_path   TEXT NOT NULL,
    result_dir   TEXT NOT NULL,
    input_format TEXT NOT NULL,
    input_bytes  INTEGER NOT NULL,
    params       TEXT NOT NULL,
    truth        TEXT,
    worker_pid   INTEGER,
    owner        TEXT,
    attempts     INTEGER NOT NULL DEFAULT 0,
    worker       TEXT,
    process_id   TEXT NOT NULL DEFAULT 'featdet-detect',
    options      TEXT NOT NULL DEFAULT '{}',
    outputs      TEXT
);
CREATE INDEX IF NOT EXISTS jobs_status_created ON jobs (status, created);
CREATE INDEX IF NOT EXISTS jobs_created ON jobs (created);
"""
_SCHEMA_VERSION = 5  # 2: owner; 3: attempts; 4: worker; 5: process_id, options, outputs
_COLUMNS = (
    "job_id status message progress created started finished updated input_path "
    "result_dir input_format input_bytes params truth worker_pid owner attempts worker "
    "process_id options outputs"
).split()
# Columns added after version 1, with their declarations: older stores get them on open.
_ADDED = {"owner": "TEXT", "attempts": "INTEGER NOT NULL DEFAULT 0", "worker": "TEXT",
          "process_id": "TEXT NOT NULL DEFAULT 'featdet-detect'", "options": "TEXT NOT NULL DEFAULT '{}'",
          "outputs": "TEXT"}


class SQLiteJobStore:
    """:class:`JobStore` in one SQLite file (WAL), safe across threads and processes.

    Each thread gets its own connection; WAL lets readers run while one writer
    writes, and ``busy_timeout`` makes concurrent writers wait instead of failing.
    """

    def __init__(self, db_path: Path, root: Path | None = None):
        self.db_path = Path(db_path).resolve()
        self.root = (Path(root) if root is not None else self.db_path.parent).resolve()
        self._local = threading.local()
        self._lock = threading.Lock()
        self._all: list[sqlite3.Connection] = []
        self.db_path.parent.mkdir(parents=True, exist_ok=True)
        with self._conn() as conn:
            conn.executescript(_SCHEMA)
            columns = {r[1] for r in conn.execute("PRAGMA table_info(jobs)")}
            for name, decl in _ADDED.items():
                if name in columns:
                    continue
                try:  # an older store: its jobs get the column's default
                    conn.execute(f"ALTER TABLE jobs ADD COLUMN {name} {decl}")
                except sqlite3.OperationalError as exc:  # another process was first
                    if "duplicate column" not in str(exc):
                        raise
            conn.execute("CREATE INDEX IF NOT EXISTS jobs_owner_created ON jobs (owner, created)")
            conn.execute(f"PRAGMA user_version = {_SCHEMA_VERSION}")

    # -- plumbing -------------------------------------------------------------
    def _conn(self) -> sqlite3.Connection:
        conn = getattr(self._local, "conn", None)
        if conn is None:
            conn = sqlite3.connect(self.db_path, timeout=30.0, isolation_level=None)
            conn.row_factory = sqlite3.Row
            conn.execute("PRAGMA journal_mode=WAL")
            conn.execute("PRAGMA synchronous=NORMAL")
            conn.execute("PRAGMA busy_timeout=30000")
            self._local.conn = conn
            with self._lock:
                self._all.append(conn)
        return conn

    def close(self) -> None:
        with self._lock:
            for conn in self._all:
                try:
                    conn.close()
                except sqlite3.Error:
                    pass
            self._all.clear()
        self._local = threading.local()

    def _rel(self, p: Path) -> str:
        p = Path(p).resolve()
        try:
            return p.relative_to(self.root).as_posix()
        except ValueError:
            return str(p)

    def _row_to_job(self, row: sqlite3.Row) -> Job:
        return Job(
            job_id=row["job_id"],
            status=JobStatus(row["status"]),
            message=row["message"],
            progress=int(row["progress"]),
            created=_from_text(row["created"]),  # type: ignore[arg-type]
            started=_from_text(row["started"]),
            finished=_from_text(row["finished"]),
            updated=_from_text(row["updated"]),  # type: ignore[arg-type]
            input_path=self.root / row["input_path"],
            result_dir=self.root / row["result_dir"],
            input_format=row["input_format"],
            input_bytes=int(row["input_bytes"]),
            params=json.loads(row["params"]),
            truth=row["truth"],
            worker_pid=row["worker_pid"],
            owner=row["owner"],
            attempts=int(row["attempts"]),
            worker=row["worker"],
            process_id=row["process_id"],
            options=json.loads(row["options"]),
            outputs=None if row["outputs"] is None else json.loads(row["outputs"]),
        )

    # -- JobStore ---------------------------------------------------------------
    def create(self, job: Job) -> None:
        values = {
            "job_id": job.job_id,
            "status": job.status.value,
            "message": job.message,
            "progress": job.progress,
            "created": _to_text(job.created),
            "started": _to_text(job.started),
            "finished": _to_text(job.finished),
            "updated": _to_text(job.updated),
            "input_path": self._rel(job.input_path),
            "result_dir": self._rel(job.result_dir),
            "input_format": job.input_format,
            "input_bytes": job.input_bytes,
            "params": json.dumps(job.params, sort_keys=True),
            "truth": job.truth,
            "worker_pid": job.worker_pid,
            "owner": job.owner,
            "attempts": job.attempts,
            "worker": job.worker,
            "process_id": job.process_id,
            "options": json.dumps(job.options, sort_keys=True),
            "outputs": None if job.outputs is None else json.dumps(job.outputs, sort_keys=True),
        }
        cols = ", ".join(_COLUMNS)
        marks = ", ".join(f":{c}" for c in _COLUMNS)
        self._conn().execute(f"INSERT INTO jobs ({cols}) VALUES ({marks})", values)

    def get(self, job_id: str) -> Job | None:
        row = self._conn().execute("SELECT * FROM jobs WHERE job_id = ?", (job_id,)).fetchone()
        return None if row is None else self._row_to_job(row)

    def list(
        self, statuses: Sequence[JobStatus] = (), limit: int = 50, offset: int = 0,
        owner: str | None = None, process_ids: Sequence[str] = (),
    ) -> tuple[list[Job], int]:
        clauses, args = [], []
        if statuses:
            clauses.append(f"status IN ({', '.join('?' * len(statuses))})")
            args = [JobStatus(s).value for s in statuses]
        if owner is not None:
            clauses.append("owner = ?")
            args.append(owner)
        if process_ids:
            clauses.append(f"process_id IN ({', '.join('?' * len(process_ids))})")
            args.extend(process_ids)
        where = ("WHERE " + " AND ".join(clauses)) if clauses else ""
        conn = self._conn()
        total = conn.execute(f"SELECT COUNT(*) FROM jobs {where}", args).fetchone()[0]
        rows = conn.execute(
            f"SELECT * FROM jobs {where} ORDER BY created DESC, job_id LIMIT ? OFFSET ?",
            [*args, limit, offset],
        ).fetchall()
        return [self._row_to_job(r) for r in rows], int(total)

    def count_by_status(self) -> dict[JobStatus, int]:
        counts = {s: 0 for s in JobStatus}
        for status, n in self._conn().execute("SELECT status, COUNT(*) FROM jobs GROUP BY status"):
            counts[JobStatus(status)] = int(n)
        return counts

    def ids_with_status(self, status: JobStatus) -> list[str]:
        rows = self._conn().execute(
            "SELECT job_id FROM jobs WHERE status = ? ORDER BY created, job_id", (status.value,)
        )
        return [r[0] for r in rows]

    def mark_running(self, job_id: str, worker_pid: int | None, worker: str | None = None) -> bool:
        now = _to_text(utcnow())
        if worker is None and worker_pid is not None:
            worker = f"local pid {worker_pid}"
        cur = self._conn().execute(
            "UPDATE jobs SET status = 'running', started = ?, updated = ?, worker_pid = ?, worker = ?, "
            "progress = MAX(progress, 1), message = 'Started.', attempts = attempts + 1 "
            "WHERE job_id = ? AND status = 'accepted'",
            (now, now, worker_pid, worker, job_id),
        )
        return cur.rowcount == 1

    def requeue(self, job_id: str, message: str) -> bool:
        cur = self._conn().execute(
            "UPDATE jobs SET status = 'accepted', started = NULL, worker_pid = NULL, worker = NULL, progress = 0, "
            "message = ?, updated = ? WHERE job_id = ? AND status = 'running'",
            (message, _to_text(utcnow()), job_id),
        )
        return cur.rowcount == 1

    def set_progress(self, job_id: str, progress: int, message: str) -> bool:
        cur = self._conn().execute(
            "UPDATE jobs SET progress = MAX(progress, ?), message = ?, updated = ? "
            "WHERE job_id = ? AND status = 'running'",
            (int(min(max(progress, 0), 100)), message, _to_text(utcnow()), job_id),
        )
        return cur.rowcount == 1

    def finish(
        self,
        job_id: str,
        status: JobStatus,
        message: str,
        from_status: Iterable[JobStatus] = UNFINISHED,
    ) -> bool:
        if not JobStatus(status).finished:
            raise ValueError(f"{status} is not a final status")
        allowed = [JobStatus(s).value for s in from_status]
        now = _to_text(utcnow())
        progress = "100" if status == JobStatus.successful else "progress"
        cur = self._conn().execute(
            f"UPDATE jobs SET status = ?, message = ?, finished = ?, updated = ?, progress = {progress} "
            f"WHERE job_id = ? AND status IN ({', '.join('?' * len(allowed))})",
            (JobStatus(status).value, message, now, now, job_id, *allowed),
        )
        return cur.rowcount == 1

    def delete(self, job_id: str) -> bool:
        return self._conn().execute("DELETE FROM jobs WHERE job_id = ?", (job_id,)).rowcount == 1

    def ping(self) -> None:
        conn = self._conn()
        conn.execute("SELECT COUNT(*) FROM jobs").fetchone()
        # A write proves the file and its directory are writable (BEGIN IMMEDIATE takes
        # the write lock) without changing anything.
        conn.execute("BEGIN IMMEDIATE")
        conn.execute("ROLLBACK")


"""Stand-in worker tasks for the executor tests (imported by the worker processes).

The job's ``params`` say what to do: ``{"fake": "ok"}`` succeeds at once,
``{"fake": "sleep", "seconds": s}`` runs for ``s`` seconds (with ``"until": path``: until
that file exists, at most ``s`` seconds, so a test decides when it ends, whatever the
machine's load), ``{"fake": "crash"}`` kills its own process, as a segfault or the OOM
killer would.
"""

from __future__ import annotations

import os
import time
from pathlib import Path

from service.store import JobStatus, SQLiteJobStore
from service.worker import WorkerConfig


def run(cfg: WorkerConfig, job_id: str) -> str:
    store = SQLiteJobStore(Path(cfg.db_path), Path(cfg.data_dir))
    if not store.mark_running(job_id, os.getpid()):
        return "skipped"
    job = store.get(job_id)
    assert job is not None
    kind = job.params.get("fake")
    if kind == "crash":
        os._exit(3)
    if kind == "sleep":
        end = time.monotonic() + float(job.params.get("seconds", 60))
        until = job.params.get("until")
        while time.monotonic() < end and not (until and Path(until).exists()):
            store.set_progress(job_id, 50, "sleeping")
            time.sleep(0.05)
    job.result_dir.mkdir(parents=True, exist_ok=True)
    (job.result_dir / "result.json").write_text("{}")
    store.finish(job_id, JobStatus.successful, "done", from_status=[JobStatus.running])
    return "successful"


def run_real_with_enospc(cfg: WorkerConfig, job_id: str) -> str:
    """The real ``run_job``, with the disk filling up at the N-th rename of a result file.

    N is read from ``<job dir>/enospc_at`` (1: result.ply, 2: labels.npy, 3: result.json,
    4: the results directory itself); the rename raises OSError(ENOSPC) as a full disk
    would, after the data was written.  Test-only: this worker process is dedicated.
    """
    import errno

    from service import worker

    store = SQLiteJobStore(Path(cfg.db_path), Path(cfg.data_dir))
    job = store.get(job_id)
    assert job is not None
    at = int((job.input_path.parent / "enospc_at").read_text())
    calls = {"n": 0}
    real_replace, real_rename = os.replace, os.rename

    def failing(real):
        def rename(src, dst, *a, **kw):
            calls["n"] += 1
            if calls["n"] == at:
                raise OSError(errno.ENOSPC, "No space left on device", str(dst))
            return real(src, dst, *a, **kw)
        return rename

    os.replace, os.rename = failing(real_replace), failing(real_rename)
    try:
        return worker.run_job(cfg, job_id)
    finally:
        os.replace, os.rename = real_replace, real_rename


def warm_recorded(out: str, processes: int) -> int:
    """A stand-in warm-up (the executor's ``warm``, bound to ``out`` by functools.partial): writes the
    ``processes`` it was given to a file of its own in the directory ``out``, named by the time it ran
    (ns), and returns this process's id."""
    (Path(out) / f"{time.time_ns()}-{os.getpid()}").write_text(str(processes))
    return os.getpid()

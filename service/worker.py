"""The code that runs in a worker process: one job, from its input file to its result files.

Only the job id and a few paths cross the process boundary; the worker reads the
input from disk, reports progress and its final status straight to the job store
(its own SQLite connection), and writes its results to disk.
"""

from __future__ import annotations

import io
import json
import logging
import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from . import files
from .store import JobStatus, SQLiteJobStore

log = logging.getLogger("featdet.service.worker")

# Progress (0-100) at which each stage starts; detection fills the DETECT range.
READ, DETECT, DETECT_END, SCORE, WRITE = 2, 10, 90, 92, 95


@dataclass(frozen=True)
class WorkerConfig:
    """What a worker needs besides the job id (small and picklable)."""

    db_path: str
    data_dir: str
    max_points: int | None = None


_stores: dict[str, SQLiteJobStore] = {}


def _store(cfg: WorkerConfig) -> SQLiteJobStore:
    # One store (connection) per worker process, reused across jobs.
    if cfg.db_path not in _stores:
        _stores[cfg.db_path] = SQLiteJobStore(Path(cfg.db_path), Path(cfg.data_dir))
    return _stores[cfg.db_path]


def warm_up() -> int:
    """Import the core (so the first job does not pay for it); return this process's id."""
    import featdet  # noqa: F401
    import featdet.io  # noqa: F401
    import featdet.metrics  # noqa: F401

    return os.getpid()


def run_job(cfg: WorkerConfig, job_id: str) -> str:
    """Run job ``job_id``; return its final status (the store has the details)."""
    store = _store(cfg)
    if not store.mark_running(job_id, os.getpid()):
        return "skipped"  # dismissed (or taken) before it started
    job = store.get(job_id)
    assert job is not None
    try:
        summary = _detect(cfg, store, job_id, job.input_path, job.result_dir, job.params, job.truth)
    except Exception as exc:  # every failure becomes the job's message
        from featdet.errors import FeatdetError

        if isinstance(exc, FeatdetError):
            message = str(exc)
        elif isinstance(exc, MemoryError):
            message = "The worker ran out of memory running this job; try a smaller cloud."
        else:
            log.exception("job %s failed", job_id)
            message = f"Internal error while running the job ({type(exc).__name__}: {exc})."
        files.remove_results(job.result_dir)
        store.finish(job_id, JobStatus.failed, message, from_status=[JobStatus.running])
        return JobStatus.failed.value
    if not store.finish(job_id, JobStatus.successful, summary, from_status=[JobStatus.running]):
        # Dismissed or timed out while finishing: its results must not be served.
        files.remove_results(job.result_dir)
        return "discarded"
    return JobStatus.successful.value


def _detect(
    cfg: WorkerConfig,
    store: SQLiteJobStore,
    job_id: str,
    input_path: Path,
    result_dir: Path,
    params: dict[str, Any],
    truth: str | None,
) -> str:
    import featdet
    import featdet.io
    import featdet.metrics
    from featdet.params import parse_params

    last = {"p": -1, "stage": ""}

    def report(progress: float, message: str) -> None:
        p = int(progress)
        if p != last["p"] or message != last["stage"]:
            last.update(p=p, stage=message)
            store.set_progress(job_id, p, message)

    t0 = time.perf_counter()
    report(READ, "Reading the input cloud.")
    cloud = featdet.io.read_cloud(input_path, max_points=cfg.max_points)
    t_read = time.perf_counter() - t0

    def on_progress(stage: str, fraction: float) -> None:
        fraction = min(max(float(fraction), 0.0), 1.0)
        report(DETECT + (DETECT_END - DETECT) * fraction, f"Detecting features ({stage} done).")

    report(DETECT, "Detecting features.")
    detection = featdet.detect(cloud, parse_params(params), progress=on_progress)
    labels = np.asarray(detection.labels)

    metrics = None
    if truth is not None:
        report(SCORE, "Scoring against the ground truth.")
        truth_bool = featdet.metrics.truth_from_cloud(cloud, truth)
        metrics = _plain(featdet.metrics.score(labels != 0, truth_bool))

    report(WRITE, "Writing the results.")
    t1 = time.perf_counter()
    result_dir.mkdir(parents=True, exist_ok=True)
    featdet.io.write_result_ply(result_dir / files.RESULT_PLY, cloud, detection)
    buf = io.BytesIO()
    np.save(buf, labels, allow_pickle=False)
    files.atomic_write_bytes(result_dir / files.LABELS_NPY, buf.getvalue())
    timings = {k: round(float(v), 6) for k, v in detection.timings.items()}
    timings["read"] = round(t_read, 6)
    timings["write"] = round(time.perf_counter() - t1, 6)
    timings["total"] = round(time.perf_counter() - t0, 6)
    counts = {k: int(v) for k, v in detection.counts.items()}
    document = {
        "jobID": job_id,
        "labels": labels.tolist(),
        "counts": counts,
        "metrics": metrics,
        "parameters": {**_plain(detection.params.as_dict()), "truth": truth},
        "timings": timings,
    }
    # result.json last: its presence means every result file is complete.
    files.atomic_write_bytes(
        result_dir / files.RESULT_JSON, json.dumps(document, separators=(",", ":")).encode()
    )
    return (
        f"Detection finished: {counts.get('feature', 0)} feature and "
        f"{counts.get('boundary', 0)} boundary points out of {counts.get('points', labels.size)}."
    )


def _plain(d: dict[str, Any]) -> dict[str, Any]:
    """NumPy scalars -> Python numbers, non-finite floats -> None (JSON has no NaN)."""
    out: dict[str, Any] = {}
    for k, v in d.items():
        if isinstance(v, np.generic):
            v = v.item()
        if isinstance(v, float) and not np.isfinite(v):
            v = None
        out[k] = v
    return out

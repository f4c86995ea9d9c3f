"""Where a job's files live under the data dir, and how they are removed.

Layout: ``<data_dir>/jobs/<jobID>/input.<ext>`` (the upload; the client's file name
never reaches the file system) and ``<data_dir>/jobs/<jobID>/results/``
(``result.json``, ``result.ply``, ``labels.npy``; for a LAS or LAZ input also
``result.las`` or ``result.laz``, the input with the labels added).  The worker writes the results
into ``.results-partial/`` beside it and renames that directory to ``results/``
once every file is complete and synced (:func:`publish_results`): a ``results/``
directory is always whole.
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path

RESULT_JSON = "result.json"
RESULT_PLY = "result.ply"
LABELS_NPY = "labels.npy"
#: The labelled LAS/LAZ (input format -> file), written for LAS and LAZ inputs.
RESULT_LAS = {"las": "result.las", "laz": "result.laz"}


def job_dir(jobs_dir: Path, job_id: str) -> Path:
    return jobs_dir / job_id


def input_path(jobs_dir: Path, job_id: str, ext: str) -> Path:
    return job_dir(jobs_dir, job_id) / f"input.{ext}"


def result_dir(jobs_dir: Path, job_id: str) -> Path:
    return job_dir(jobs_dir, job_id) / "results"


def remove_job_files(jobs_dir: Path, job_id: str) -> None:
    shutil.rmtree(job_dir(jobs_dir, job_id), ignore_errors=True)


def partial_result_dir(result_dir: Path) -> Path:
    """Where the worker writes the results before publishing them."""
    return result_dir.with_name(".results-partial")


def remove_results(result_dir: Path) -> None:
    """Remove a job's results, published or partial."""
    shutil.rmtree(result_dir, ignore_errors=True)
    shutil.rmtree(partial_result_dir(result_dir), ignore_errors=True)


def _fsync_dir(path: Path) -> None:
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def publish_results(partial: Path, result_dir: Path) -> None:
    """Rename the complete ``partial`` directory to ``result_dir``, durably."""
    _fsync_dir(partial)
    os.rename(partial, result_dir)
    _fsync_dir(result_dir.parent)


def remove_orphans(jobs_dir: Path, known_ids: set[str]) -> list[str]:
    """Remove job directories without a store row (e.g. uploads cut off by a crash)."""
    removed = []
    if jobs_dir.is_dir():
        for entry in jobs_dir.iterdir():
            if entry.is_dir() and entry.name not in known_ids:
                shutil.rmtree(entry, ignore_errors=True)
                removed.append(entry.name)
    return removed


def atomic_write_bytes(path: Path, data: bytes) -> None:
    """Write ``data`` to a temporary sibling, then rename: readers see all or nothing."""
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    with open(tmp, "wb") as fh:
        fh.write(data)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)

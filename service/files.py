"""Where a job's files live under the data dir, and how they are removed.

Layout: ``<data_dir>/jobs/<jobID>/input.<ext>`` (the upload; the client's file name
never reaches the file system) and ``<data_dir>/jobs/<jobID>/results/``
(``result.json``, ``result.ply``, ``labels.npy``, and the files of the
job's process: ``segments.npy``, ``lines.obj``, ``lines.geojson``; for a LAS or LAZ input
also ``result.las`` or ``result.laz``, the input with the labels added).  The worker writes the results
into a scratch directory beside it (``.results-partial/``, or ``.results-partial-<tag>/``
with one tag per attempt where a job may run twice at once, as on a cluster) and
renames it to ``results/`` once every file is complete and synced
(:func:`publish_results`): a ``results/`` directory is always whole, and published
once (a second attempt finds it there and discards its own copy).
"""

from __future__ import annotations

import errno
import os
import shutil
from pathlib import Path

RESULT_JSON = "result.json"
RESULT_PLY = "result.ply"
LABELS_NPY = "labels.npy"
SEGMENTS_NPY = "segments.npy"  # featdet-segment
LINES_OBJ = "lines.obj"  # featdet-lines
LINES_GEOJSON = "lines.geojson"  # featdet-lines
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


PARTIAL = ".results-partial"


def partial_result_dir(result_dir: Path, tag: str | None = None) -> Path:
    """Where the worker writes the results before publishing them (``tag``: one per attempt)."""
    return result_dir.with_name(PARTIAL if tag is None else f"{PARTIAL}-{tag}")


def remove_partials(result_dir: Path) -> None:
    """Remove every attempt's scratch directory of a job (not its published results)."""
    parent = result_dir.parent
    if parent.is_dir():
        for entry in parent.iterdir():
            if entry.name == PARTIAL or entry.name.startswith(PARTIAL + "-"):
                shutil.rmtree(entry, ignore_errors=True)


def remove_results(result_dir: Path) -> None:
    """Remove a job's results, published or partial."""
    shutil.rmtree(result_dir, ignore_errors=True)
    remove_partials(result_dir)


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


def publish_results(partial: Path, result_dir: Path) -> bool:
    """Rename the complete ``partial`` directory to ``result_dir``, durably, unless another
    attempt of the job has published it already: then ``partial`` is removed and False
    returned (the published copy is whole and came from the same input and parameters)."""
    _fsync_dir(partial)
    if result_dir.exists():
        shutil.rmtree(partial, ignore_errors=True)
        return False
    try:
        os.rename(partial, result_dir)
    except OSError as exc:  # a non-empty result_dir appeared since: the other attempt won
        if exc.errno not in (errno.EEXIST, errno.ENOTEMPTY) or not result_dir.is_dir():
            raise
        shutil.rmtree(partial, ignore_errors=True)
        return False
    _fsync_dir(result_dir.parent)
    return True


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

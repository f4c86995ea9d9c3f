"""SQLiteJobStore: compare-and-set status changes, listing, round trips."""

from __future__ import annotations

from pathlib import Path

import pytest

from service.store import Job, JobStatus, SQLiteJobStore


def make(store: SQLiteJobStore, tmp_path: Path, job_id: str, **kw) -> Job:
    job = Job(job_id=job_id, status=kw.pop("status", JobStatus.accepted),
              input_path=tmp_path / "jobs" / job_id / "input.ply", result_dir=tmp_path / "jobs" / job_id / "results",
              input_format="ply", input_bytes=10, params={"alpha": 0.1}, truth="label", **kw)
    store.create(job)
    return job


def test_round_trip_and_relative_paths(tmp_path):
    store = SQLiteJobStore(tmp_path / "jobs.sqlite3", tmp_path)
    job = make(store, tmp_path, "a")
    got = store.get("a")
    assert got == job
    raw = store._conn().execute("SELECT input_path FROM jobs").fetchone()[0]
    assert raw == "jobs/a/input.ply"  # relative: the data dir can move
    assert store.get("nope") is None


def test_status_changes_are_compare_and_set(tmp_path):
    store = SQLiteJobStore(tmp_path / "jobs.sqlite3", tmp_path)
    make(store, tmp_path, "a")
    assert not store.set_progress("a", 50, "x")  # not running yet
    assert store.mark_running("a", 123)
    assert not store.mark_running("a", 123)
    assert store.set_progress("a", 40, "stage 1") and store.set_progress("a", 30, "stage 2")
    assert store.get("a").progress == 40  # never goes back
    assert store.finish("a", JobStatus.dismissed, "Dismissed by the client.")
    # A worker finishing afterwards cannot overwrite the client's decision.
    assert not store.finish("a", JobStatus.successful, "done", from_status=[JobStatus.running])
    job = store.get("a")
    assert job.status == JobStatus.dismissed and job.finished is not None and job.worker_pid == 123
    with pytest.raises(ValueError):
        store.finish("a", JobStatus.running, "no")


def test_list_filter_count_and_delete(tmp_path):
    store = SQLiteJobStore(tmp_path / "jobs.sqlite3", tmp_path)
    for i in range(5):
        make(store, tmp_path, f"j{i}", status=JobStatus.successful if i % 2 else JobStatus.accepted)
    jobs, total = store.list(limit=2)
    assert total == 5 and [j.job_id for j in jobs] == ["j4", "j3"]
    jobs, total = store.list([JobStatus.successful], limit=10)
    assert total == 2 and {j.job_id for j in jobs} == {"j1", "j3"}
    assert store.count_by_status()[JobStatus.accepted] == 3
    assert store.ids_with_status(JobStatus.accepted) == ["j0", "j2", "j4"]
    assert store.delete("j0") and not store.delete("j0")
    store.ping()


def test_attempts_count_starts_and_requeue_puts_a_running_job_back(tmp_path):
    store = SQLiteJobStore(tmp_path / "jobs.sqlite3", tmp_path)
    make(store, tmp_path, "a")
    assert store.get("a").attempts == 0
    assert not store.requeue("a", "again")  # only a running job can be put back
    assert store.mark_running("a", 11)
    assert store.set_progress("a", 60, "half way")
    assert store.requeue("a", "Queued again.")
    job = store.get("a")
    assert (job.status, job.message, job.progress, job.started, job.worker_pid, job.worker, job.attempts) == (
        JobStatus.accepted, "Queued again.", 0, None, None, None, 1)
    assert store.mark_running("a", 12) and store.get("a").attempts == 2
    assert store.get("a").worker == "local pid 12"
    assert store.requeue("a", "Lost.") and store.mark_running("a", None, "w2 (tcp://10.0.0.2:4001)")
    assert (store.get("a").worker, store.get("a").worker_pid) == ("w2 (tcp://10.0.0.2:4001)", None)


def test_an_older_store_gains_the_new_columns(tmp_path):
    import sqlite3

    db = tmp_path / "jobs.sqlite3"
    conn = sqlite3.connect(db)  # a version-1 store: neither owner nor attempts nor worker
    conn.execute(
        "CREATE TABLE jobs (job_id TEXT PRIMARY KEY, status TEXT NOT NULL, message TEXT NOT NULL, "
        "progress INTEGER NOT NULL, created TEXT NOT NULL, started TEXT, finished TEXT, updated TEXT NOT NULL, "
        "input_path TEXT NOT NULL, result_dir TEXT NOT NULL, input_format TEXT NOT NULL, "
        "input_bytes INTEGER NOT NULL, params TEXT NOT NULL, truth TEXT, worker_pid INTEGER)")
    conn.execute("INSERT INTO jobs VALUES ('old', 'running', 'Started.', 5, '2026-01-01T00:00:00.000000Z', "
                 "'2026-01-01T00:00:01.000000Z', NULL, '2026-01-01T00:00:01.000000Z', 'jobs/old/input.ply', "
                 "'jobs/old/results', 'ply', 10, '{}', NULL, 7)")
    conn.commit()
    conn.close()
    store = SQLiteJobStore(db, tmp_path)
    job = store.get("old")
    assert job.owner is None and job.attempts == 0 and job.worker is None and job.status == JobStatus.running
    # An old job ran the detection and was submitted with POST /jobs (featdet's results document).
    assert (job.process_id, job.options, job.outputs) == ("featdet-detect", {}, None)
    assert store._conn().execute("PRAGMA user_version").fetchone()[0] == 5

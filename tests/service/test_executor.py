"""LocalProcessExecutor with real worker processes and stand-in tasks (no detection)."""

from __future__ import annotations

import time

import pytest
from svc_executor import make_executor, new_job, status, wait

from service import files
from service.executor import QueueFull
from service.store import JobStatus


def test_crash_fails_only_that_job_and_the_slot_recovers(store, tmp_path):
    ex = make_executor(store, tmp_path)
    try:
        slow = new_job(store, tmp_path, fake="sleep", seconds=1.5)
        crash = new_job(store, tmp_path, fake="crash")
        ex.submit(slow)
        wait(lambda: status(store, slow) == JobStatus.running, 10, "slow job to run")
        ex.submit(crash)
        wait(lambda: status(store, crash) == JobStatus.failed, 10, "crash to be noticed")
        assert "exited unexpectedly" in store.get(crash).message
        wait(lambda: status(store, slow) == JobStatus.successful, 10, "the other job to finish")
        after = new_job(store, tmp_path, fake="ok")
        ex.submit(after)
        wait(lambda: status(store, after) == JobStatus.successful, 20, "a job after the crash")
        wait(lambda: ex.stats().live_workers == 2, 20, "the crashed slot to be renewed")
    finally:
        ex.shutdown()


def test_only_the_first_worker_warms_up_on_every_core(store, tmp_path):
    """The first worker warms up alone (the others start once it is warm): it alone is given
    ``warm_processes`` (featdet.kernels.warmup.warm_up's compilers); the others, and a worker restarted
    beside running jobs, warm up with one process (N workers would each start N compilers)."""
    import functools

    import svc_fake_tasks

    warmed = tmp_path / "warm"
    warmed.mkdir()
    warm = functools.partial(svc_fake_tasks.warm_recorded, str(warmed))  # picklable, for the workers

    def given():
        return [p.read_text() for p in sorted(warmed.iterdir())]  # in the order they ran

    ex = make_executor(store, tmp_path, workers=3, warm=warm, warm_processes=4)
    try:
        assert given() == ["4", "1", "1"]
        crash = new_job(store, tmp_path, fake="crash")
        ex.submit(crash)
        wait(lambda: status(store, crash) == JobStatus.failed, 10, "crash to be noticed")
        wait(lambda: len(given()) == 4 and ex.stats().live_workers == 3, 20, "the crashed slot to be renewed")
        assert given() == ["4", "1", "1", "1"]
    finally:
        ex.shutdown()


def test_cancel_running_kills_worker_and_removes_files(store, tmp_path):
    ex = make_executor(store, tmp_path, workers=1)
    try:
        job = new_job(store, tmp_path, fake="sleep", seconds=60)
        ex.submit(job)
        wait(lambda: status(store, job) == JobStatus.running, 10, "job to run")
        assert store.finish(job, JobStatus.dismissed, "Dismissed by the client.")
        t0 = time.monotonic()
        ex.cancel(job)
        wait(lambda: ex.stats().busy == 0, 10, "the worker to be stopped")
        assert time.monotonic() - t0 < 5
        wait(lambda: not files.job_dir(tmp_path / "jobs", job).exists(), 5, "files to be removed")
        assert status(store, job) == JobStatus.dismissed
        nxt = new_job(store, tmp_path, fake="ok")
        ex.submit(nxt)
        wait(lambda: status(store, nxt) == JobStatus.successful, 20, "the next job")
    finally:
        ex.shutdown()


def test_cancel_queued_job_never_runs(store, tmp_path):
    ex = make_executor(store, tmp_path, workers=1)
    try:
        busy = new_job(store, tmp_path, fake="sleep", seconds=1)
        queued = new_job(store, tmp_path, fake="ok")
        ex.submit(busy)
        ex.submit(queued)
        assert store.finish(queued, JobStatus.dismissed, "Dismissed by the client.")
        ex.cancel(queued)
        wait(lambda: status(store, busy) == JobStatus.successful, 10, "the busy job")
        time.sleep(0.3)
        job = store.get(queued)
        assert job.status == JobStatus.dismissed and job.started is None
        assert not files.job_dir(tmp_path / "jobs", queued).exists()
        assert {j.job_id for j in ex.finished} >= {busy, queued}
    finally:
        ex.shutdown()


def test_time_limit_fails_and_stops_the_job(store, tmp_path):
    ex = make_executor(store, tmp_path, workers=1, job_timeout_s=1.0)
    try:
        job = new_job(store, tmp_path, fake="sleep", seconds=60)
        ex.submit(job)
        wait(lambda: status(store, job) == JobStatus.failed, 10, "the time limit")
        assert "time limit of 1 s" in store.get(job).message
        wait(lambda: ex.stats().busy == 0, 10, "the worker to be stopped")
    finally:
        ex.shutdown()


def test_queue_is_bounded(store, tmp_path):
    ex = make_executor(store, tmp_path, workers=1, max_queue=1)
    try:
        a = new_job(store, tmp_path, fake="sleep", seconds=60)
        b = new_job(store, tmp_path, fake="ok")
        c = new_job(store, tmp_path, fake="ok")
        ex.submit(a)
        ex.submit(b)
        wait(lambda: status(store, a) == JobStatus.running, 10, "the first job to run")
        with pytest.raises(QueueFull) as info:
            ex.submit(c)
        assert info.value.retry_after >= 1 and info.value.limit == 2
        ex.submit(c, recovered=True)  # jobs found at start-up are never refused
        assert ex.stats().queued + ex.stats().busy == 3
    finally:
        ex.shutdown()
    # Shutting down fails the running job and leaves the queued ones for the next start.
    assert status(store, a) == JobStatus.failed
    assert "service stopped" in store.get(a).message
    assert status(store, b) == JobStatus.accepted and status(store, c) == JobStatus.accepted


def test_death_message_names_the_kill_after_the_pool_dropped_its_process():
    # A broken pool clears its own table of processes, possibly before the supervisor
    # asks it for the dead worker's exit status: the slot keeps the Process for that.
    import multiprocessing
    import os
    import signal

    from service.executor import LocalProcessExecutor, _Slot

    proc = multiprocessing.get_context("spawn").Process(target=time.sleep, args=(60,))
    proc.start()
    os.kill(proc.pid, signal.SIGKILL)
    proc.join(10)
    message = LocalProcessExecutor._death_message(_Slot(index=0, pid=proc.pid, process=proc))
    assert "killed by SIGKILL" in message and "submit it again" in message
    unknown = LocalProcessExecutor._death_message(_Slot(index=0, pid=proc.pid))
    assert "it may have run out of memory" in unknown


def test_death_message_reads_the_kill_while_the_broken_pool_joins_its_worker():
    # The broken pool's manager thread joins the dead worker too; two threads polling one
    # forkserver Process race, and the loser would record exit status 255 (about one kill
    # in 200 here: repeated, so that a regression shows).
    import os
    import signal
    from concurrent.futures import ProcessPoolExecutor
    from concurrent.futures.process import BrokenProcessPool

    from service.executor import LocalProcessExecutor, _Slot, default_mp_context

    ctx = default_mp_context()
    for _ in range(40):
        pool = ProcessPoolExecutor(1, mp_context=ctx)
        pid = pool.submit(os.getpid).result(timeout=60)
        proc = pool._processes[pid]
        running = pool.submit(time.sleep, 60)
        time.sleep(0.05)
        os.kill(pid, signal.SIGKILL)
        with pytest.raises(BrokenProcessPool):
            running.result(timeout=30)
        message = LocalProcessExecutor._death_message(_Slot(index=0, pool=pool, pid=pid, process=proc))
        assert "killed by SIGKILL" in message, message

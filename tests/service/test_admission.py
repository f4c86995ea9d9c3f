"""Memory-aware admission: the gate's arithmetic, the executor's queue, a live server.

The gate is fed fixed numbers (free memory, worker RSS) so its decisions can be
checked exactly; the executor and server tests use real worker processes.
"""

from __future__ import annotations

import time
from datetime import datetime

import httpx
import pytest
from svc_helpers import SAMPLE, Server, assert_problem, submit, wait_for
from svc_executor import make_executor, new_job, status, wait

from service import memory
from service.admission import MemoryGate, Reservation, Verdict
from service.store import JobStatus

MB = memory.MB


def gate(budget_mb=0.0, free_mb=None, rss=None):
    return MemoryGate(budget_mb, free=lambda: None if free_mb is None else int(free_mb * MB),
                      rss=rss or (lambda pid: None))


def test_a_job_alone_always_starts_and_the_worker_judges_it():
    d = gate(free_mb=100).decide(500 * MB, [])
    assert d.verdict == Verdict.start


def test_a_job_waits_until_it_fits_beside_the_running_ones():
    running = [Reservation(600 * MB, pid=1, idle_rss=None)]  # RSS unknown: all of it outstanding
    g = gate(free_mb=1000)
    assert g.decide(300 * MB, running).verdict == Verdict.start
    d = g.decide(500 * MB, running)
    assert d.verdict == Verdict.wait and d.headroom == 400 * MB
    assert "needs about 500 MB, 400 MB can be had now" in d.reason and "promised to running jobs" in d.reason


def test_memory_a_running_job_already_holds_is_not_counted_twice():
    # The worker grew from 100 MB idle to 500 MB: 400 of its 600 MB are allocated (and
    # gone from the free memory); only 200 MB are still to come.
    running = [Reservation(600 * MB, pid=7, idle_rss=100 * MB)]
    g = gate(free_mb=1000, rss=lambda pid: 500 * MB if pid == 7 else None)
    assert g.outstanding(running[0]) == 200 * MB
    assert g.decide(800 * MB, running).verdict == Verdict.start
    assert g.decide(801 * MB, running).verdict == Verdict.wait
    # A job past its estimate leaves nothing outstanding, never a negative amount.
    assert gate(rss=lambda pid: 2000 * MB).outstanding(running[0]) == 0


def test_budget_counts_estimates_and_refuses_what_never_fits():
    g = gate(budget_mb=1000)
    running = [Reservation(700 * MB, None, None)]
    assert g.decide(300 * MB, running).verdict == Verdict.start
    d = g.decide(301 * MB, running)
    assert d.verdict == Verdict.wait and "700 MB of the 1,000 MB budget" in d.reason
    never = g.decide(1001 * MB, [])
    assert never.verdict == Verdict.never
    assert "FEATDET_MEMORY_BUDGET_MB" in never.reason and "1,001 MB" in never.reason
    # The tighter of budget and machine wins.
    assert gate(budget_mb=1000, free_mb=200).decide(300 * MB, running).headroom == 200 * MB - 700 * MB


def test_job_need_reads_headers_and_counts_text_lines(tmp_path):
    from featdet.io import inspect_cloud

    declared = inspect_cloud(SAMPLE, "ply")
    assert memory.job_need(SAMPLE, "ply", {}) == memory.estimate_bytes(
        declared.points, memory.expected_neighbours({}), declared.data_bytes, wide=True)
    txt = tmp_path / "c.xyz"
    txt.write_text("x y z\n" + "0 0 0\n" * 999 + "1 1 1")
    assert memory.count_lines(txt) == 1001
    assert memory.job_need(txt, "xyz", {"radius": 6}) == memory.estimate_bytes(
        1001, memory.expected_neighbours({"radius": 6}), wide=True)
    assert memory.job_need(txt, "xyz", {"preset": "paper"}) == memory.estimate_bytes(
        1001, memory.expected_neighbours({"preset": "paper"}))  # one scale: no wide balls
    assert memory.job_need(tmp_path / "absent.ply", "ply", {}) is None


def test_process_rss_of_this_process():
    import os

    rss = memory.process_rss(os.getpid())
    assert rss is None or rss > 10 * MB
    assert memory.process_rss(None) is None


# -- the executor: real workers, stand-in tasks ----------------------------------------
def need_from_params(job):
    return int(job.params.get("need_mb", 0) * MB)


def test_executor_runs_jobs_one_at_a_time_when_memory_allows_only_one(store, tmp_path):
    ex = make_executor(store, tmp_path, workers=2, gate=gate(budget_mb=1000), need=need_from_params)
    try:
        release = tmp_path / "release-first"
        first = new_job(store, tmp_path, fake="sleep", seconds=60, until=str(release), need_mb=600)
        second = new_job(store, tmp_path, fake="sleep", seconds=0.2, need_mb=600)
        ex.submit(first)
        ex.submit(second)
        wait(lambda: status(store, first) == JobStatus.running, 20, "the first job to start")
        wait(lambda: ex.stats().waiting_for_memory, 20, "the second job to wait for memory")
        time.sleep(0.5)  # a free worker is there; memory is not
        assert status(store, second) == JobStatus.accepted
        stats = ex.stats()
        assert stats.waiting_for_memory and stats.reserved_bytes == 600 * MB and stats.busy == 1
        release.touch()
        wait(lambda: status(store, second) == JobStatus.successful, 30, "the second job")
        a, b = store.get(first), store.get(second)
        assert a.status == JobStatus.successful and b.started >= a.finished
        # The reservation is returned when the executor sees the job's end, just after the
        # store does: waited for, not asserted at once (a race on a loaded machine).
        wait(lambda: not ex.stats().waiting_for_memory and ex.stats().reserved_bytes == 0, 30,
             "the second job's memory to be released")
    finally:
        ex.shutdown()


def test_executor_keeps_first_in_first_out_and_fails_what_never_fits(store, tmp_path):
    ex = make_executor(store, tmp_path, workers=2, gate=gate(budget_mb=1000), need=need_from_params)
    try:
        release = tmp_path / "release-running"
        running = new_job(store, tmp_path, fake="sleep", seconds=60, until=str(release), need_mb=500)
        too_big = new_job(store, tmp_path, fake="ok", need_mb=5000)
        big = new_job(store, tmp_path, fake="ok", need_mb=800)
        small = new_job(store, tmp_path, fake="ok", need_mb=100)
        for j in (running, too_big, big, small):
            ex.submit(j)
        wait(lambda: status(store, too_big) == JobStatus.failed, 20, "the oversized job to fail")
        assert "FEATDET_MEMORY_BUDGET_MB" in store.get(too_big).message
        wait(lambda: status(store, running) == JobStatus.running, 20, "the first job to start")
        wait(lambda: ex.stats().waiting_for_memory, 20, "the 800 MB job to wait")
        # The 100 MB job would fit beside the running one, but does not overtake the 800 MB one.
        assert status(store, big) == status(store, small) == JobStatus.accepted
        release.touch()
        for j in (running, big, small):
            wait(lambda j=j: status(store, j) == JobStatus.successful, 30, "all jobs")
        assert store.get(big).started >= store.get(running).finished
        assert [j.job_id for j in ex.finished if j.job_id == too_big]  # the finished hook saw it
    finally:
        ex.shutdown()


def test_cancelling_a_job_that_waits_for_memory(store, tmp_path):
    ex = make_executor(store, tmp_path, workers=2, gate=gate(budget_mb=1000), need=need_from_params)
    try:
        release = tmp_path / "release-first"
        first = new_job(store, tmp_path, fake="sleep", seconds=60, until=str(release), need_mb=900)
        waiting = new_job(store, tmp_path, fake="ok", need_mb=900)
        after = new_job(store, tmp_path, fake="ok", need_mb=50)
        for j in (first, waiting, after):
            ex.submit(j)
        wait(lambda: ex.stats().waiting_for_memory, 20, "the second job to wait")
        assert store.finish(waiting, JobStatus.dismissed, "dismissed by the client")
        ex.cancel(waiting)
        release.touch()
        wait(lambda: status(store, after) == JobStatus.successful, 30, "the job behind it")
        assert store.get(waiting).started is None
    finally:
        ex.shutdown()


# -- a live server ----------------------------------------------------------------------
@pytest.fixture(scope="module")
def budget_server(tmp_path_factory):
    # Budget = 1.5 x one sample job's estimate (the NumPy backend's costs; the server is
    # pinned to that backend): one job at a time.
    from featdet.io import inspect_cloud

    declared = inspect_cloud(SAMPLE, "ply")
    one = memory.estimate_bytes(declared.points, memory.expected_neighbours({}), declared.data_bytes,
                                cost=memory.COSTS["numpy"], wide=True)
    srv = Server(tmp_path_factory.mktemp("budget") / "data", env={
        "FEATDET_BACKEND": "numpy", "FEATDET_MEMORY_BUDGET_MB": f"{1.5 * one / MB:.0f}"})
    srv.start()
    yield srv, one
    srv.stop()


def test_server_runs_two_jobs_that_do_not_fit_together_one_after_the_other(budget_server):
    srv, one = budget_server
    with httpx.Client(base_url=srv.url, timeout=30) as c:
        ids = [submit(c, params={"radius": 2}).json()["jobID"] for _ in range(2)]
        infos = [wait_for(c, i) for i in ids]
        assert [i["status"] for i in infos] == ["successful", "successful"], infos
        t = [{k: datetime.fromisoformat(i[k].replace("Z", "+00:00")) for k in ("started", "finished")}
             for i in infos]
        a, b = sorted(t, key=lambda i: i["started"])
        assert b["started"] >= a["finished"], infos
        text = c.get("/metrics").text
        assert "featdet_memory_reserved_bytes 0" in text and "featdet_queue_waiting_for_memory 0" in text


def test_server_refuses_at_upload_a_cloud_larger_than_the_budget(budget_server):
    srv, _ = budget_server
    with httpx.Client(base_url=srv.url, timeout=30) as c:
        r = submit(c, params={"radius": 50})  # K = 7,850 neighbours: over the budget
        body = assert_problem(r, 413, "cloud-too-large", field="file")
        assert "FEATDET_MEMORY_BUDGET_MB" in body["detail"], body

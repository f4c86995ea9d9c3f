"""Limits: maximum points, the memory estimate, the per-job time limit, the upload size.

The limits server refuses clouds over 20 000 points and jobs whose estimated memory
is over a limit set between the sample's estimate and a 12 000-point cloud's (the
estimate is computed here with the same code and backend as the server's).
"""

from __future__ import annotations

import httpx
import pytest
from clouds import cube, ply_binary, xyz
from svc_helpers import SAMPLE_POINTS, SLOW, Server, assert_problem, served, submit, wait_for

from service import memory

MAX_POINTS = 20_000
BIG = 12_000  # points: under MAX_POINTS, over the memory limit


def _limit_mb() -> float:
    k = memory.expected_neighbours({})
    wide = memory.has_wide_scale({})
    fits, too_big = memory.estimate_bytes(3_000, k, wide=wide), memory.estimate_bytes(BIG, k, wide=wide)
    assert fits < too_big
    return (fits + too_big) / 2 / memory.MB


@pytest.fixture(scope="module")
def limits_server(tmp_path_factory):
    yield from served(tmp_path_factory, "limits", {
        "FEATDET_WORKERS": "1", "FEATDET_MAX_POINTS": str(MAX_POINTS),
        "FEATDET_MAX_JOB_MEMORY_MB": f"{_limit_mb():.3f}", "FEATDET_MAX_UPLOAD_MB": "4"})


@pytest.fixture
def lc(limits_server):
    with httpx.Client(base_url=limits_server.url, timeout=60) as c:
        yield c


def test_more_points_than_allowed_refused_at_upload(lc):
    body = assert_problem(submit(lc, filename="big.ply", content=ply_binary(cube(MAX_POINTS + 1))),
                          413, "cloud-too-large", "file")
    assert "20,001 points" in body["detail"] and "FEATDET_MAX_POINTS" in body["detail"]


def test_more_points_than_allowed_fail_in_the_worker_for_text(lc):
    # A text cloud declares nothing: its reader refuses it before parsing the numbers.
    r = submit(lc, filename="big.xyz", content=xyz(cube(MAX_POINTS + 1)))
    assert r.status_code == 201, r.text
    info = wait_for(lc, r.json()["jobID"])
    assert info["status"] == "failed" and f"more than the limit of {MAX_POINTS}" in info["message"]


def test_memory_estimate_refuses_at_upload_when_the_header_tells(lc):
    body = assert_problem(submit(lc, filename="big.ply", content=ply_binary(cube(BIG))),
                          413, "cloud-too-large", "file")
    assert "would need about" in body["detail"] and "FEATDET_MAX_JOB_MEMORY_MB" in body["detail"]
    assert f"{BIG:,} points" in body["detail"]


def test_memory_estimate_fails_the_job_in_the_worker_otherwise(lc):
    r = submit(lc, filename="big.xyz", content=xyz(cube(BIG)))
    assert r.status_code == 201, r.text
    info = wait_for(lc, r.json()["jobID"])
    assert info["status"] == "failed", info
    assert "would need about" in info["message"] and "FEATDET_MAX_JOB_MEMORY_MB" in info["message"]


def test_absolute_radius_is_counted_on_the_cloud(lc):
    # The sample fits at the default radius; an absolute radius of 10 (the cube is 1 wide)
    # puts every point in every ball: the worker counts that and refuses before detecting.
    ok = submit(lc)
    assert wait_for(lc, ok.json()["jobID"])["status"] == "successful"
    r = submit(lc, params={"length_unit": "absolute", "radius": 10.0})
    info = wait_for(lc, r.json()["jobID"])
    assert info["status"] == "failed", info
    assert f"{SAMPLE_POINTS:,} points, about {SAMPLE_POINTS:,} neighbours per point" in info["message"]


def test_upload_limit_refused_while_streaming(lc):
    body = assert_problem(submit(lc, filename="big.xyz", content=b"1 2 3\n" * 800_000), 413, "payload-too-large")
    assert "4 MB" in body["detail"]


# -- the per-job time limit -------------------------------------------------------------
@pytest.fixture(scope="module")
def timeout_server(tmp_path_factory):
    yield from served(tmp_path_factory, "timeout", {"FEATDET_WORKERS": "1", "FEATDET_JOB_TIMEOUT": "2"})


def _worker_pid(server: Server, job_id: str) -> int | None:
    from service.store import SQLiteJobStore

    store = SQLiteJobStore(server.data_dir / "jobs.sqlite3", server.data_dir)
    try:
        job = store.get(job_id)
        return None if job is None else job.worker_pid
    finally:
        store.close()


def test_time_limit_fails_the_job_and_replaces_its_worker(timeout_server):
    with httpx.Client(base_url=timeout_server.url, timeout=60) as c:
        slow = submit(c, params=SLOW).json()["jobID"]
        queued = submit(c).json()["jobID"]  # waits behind it on the only worker
        info = wait_for(c, slow, timeout=30)
        assert info["status"] == "failed", info
        assert info["message"] == ("The job ran longer than the time limit of 2 s (FEATDET_JOB_TIMEOUT) "
                                   "and was stopped.")
        assert_problem(c.get(f"/jobs/{slow}/results"), 404, "job-failed")
        assert wait_for(c, queued, timeout=60)["status"] == "successful"
        killed, fresh = _worker_pid(timeout_server, slow), _worker_pid(timeout_server, queued)
        assert killed and fresh and killed != fresh  # a new worker process ran the next job
        assert not (timeout_server.data_dir / "jobs" / slow / "results").exists()


# -- slow uploads and per-key quotas ----------------------------------------------------
ALICE, BOB = "alice-key-0123456789abcdef", "bob-key-fedcba9876543210"


@pytest.fixture(scope="module")
def guarded_server(tmp_path_factory):
    yield from served(tmp_path_factory, "guarded", {
        "FEATDET_WORKERS": "1", "FEATDET_UPLOAD_IDLE_TIMEOUT": "1", "FEATDET_UPLOAD_TIMEOUT": "3",
        "FEATDET_API_KEYS": f"{ALICE},{BOB}", "FEATDET_MAX_JOBS_PER_KEY": "1"})


def _raw_upload(server: Server, key: str, pieces, pause: float) -> tuple[bytes, float]:
    """POST /jobs over a raw socket, sending ``pieces`` of the body ``pause`` s apart and
    never finishing; return what the server answered and when (s after the headers)."""
    import socket
    import time

    boundary = "b0undary"
    head = (f'--{boundary}\r\nContent-Disposition: form-data; name="file"; filename="c.xyz"\r\n'
            "Content-Type: application/octet-stream\r\n\r\n").encode()
    headers = (f"POST /jobs HTTP/1.1\r\nHost: 127.0.0.1\r\nAuthorization: Bearer {key}\r\n"
               f"Content-Type: multipart/form-data; boundary={boundary}\r\n"
               "Content-Length: 1000000\r\n\r\n").encode()
    with socket.create_connection(("127.0.0.1", server.port), timeout=20) as s:
        s.sendall(headers + head)
        t0 = time.monotonic()
        s.settimeout(pause)
        answer = b""
        for piece in pieces:
            try:
                answer = s.recv(65536)
            except socket.timeout:
                s.sendall(piece)
                continue
            break
        s.settimeout(20)
        while b"\r\n\r\n" not in answer or not answer.rstrip().endswith(b"}"):
            more = s.recv(65536)
            if not more:
                break
            answer += more
        return answer, time.monotonic() - t0


def test_a_stalled_upload_is_answered_408_and_the_server_goes_on(guarded_server):
    answer, after = _raw_upload(guarded_server, ALICE, [b"0 0 0\n"], pause=0.2)  # then silence
    assert answer.startswith(b"HTTP/1.1 408"), answer[:200]
    assert b"application/problem+json" in answer and b"upload-timeout" in answer
    assert b"FEATDET_UPLOAD_IDLE_TIMEOUT" in answer and b"connection: close" in answer.lower()
    assert 0.9 < after < 10, after
    with httpx.Client(base_url=guarded_server.url, timeout=30,
                      headers={"Authorization": f"Bearer {ALICE}"}) as c:
        assert c.get("/jobs").json()["numberMatched"] == 0  # nothing half-uploaded was kept
        job = submit(c).json()["jobID"]
        assert wait_for(c, job)["status"] == "successful"


def test_a_trickling_upload_is_stopped_at_the_total_time_limit(guarded_server):
    answer, after = _raw_upload(guarded_server, ALICE, [b"0 0 0\n"] * 100, pause=0.5)
    assert answer.startswith(b"HTTP/1.1 408"), answer[:200]
    assert b"FEATDET_UPLOAD_TIMEOUT" in answer
    assert 2.5 < after < 10, after


def test_one_key_cannot_queue_more_than_its_quota(guarded_server):
    with httpx.Client(base_url=guarded_server.url, timeout=30, headers={"Authorization": f"Bearer {ALICE}"}) as a, \
         httpx.Client(base_url=guarded_server.url, timeout=30, headers={"Authorization": f"Bearer {BOB}"}) as b:
        slow = submit(a, params=SLOW).json()["jobID"]
        r = submit(a)
        body = assert_problem(r, 429, "quota-exceeded")
        assert "FEATDET_MAX_JOBS_PER_KEY = 1" in body["detail"] and int(r.headers["Retry-After"]) >= 1
        other = submit(b)  # another key is not held back
        assert other.status_code == 201, other.text
        assert a.delete(f"/jobs/{slow}").status_code == 200
        assert wait_for(b, other.json()["jobID"])["status"] == "successful"
        again = submit(a)
        assert again.status_code == 201, again.text
        assert wait_for(a, again.json()["jobID"])["status"] == "successful"
        assert 'featdet_jobs_rejected_total{reason="quota-exceeded"} 1' in a.get("/metrics").text

"""Bad uploads, bad parameters, bad requests: each a precise problem, the service unharmed."""

from __future__ import annotations

import os
import time
import uuid

import httpx
import pytest
from svc_helpers import SAMPLE, SLOW, Server, assert_problem, served, submit, wait_for

from service import files
from service.store import Job, JobStatus, SQLiteJobStore


@pytest.mark.parametrize(
    ("params", "field", "words"),
    [
        ({"alpha": 7}, "params.alpha", "must be a number in (0, 1). Got 7 instead"),
        ({"alpha": True}, "params.alpha", "Got True instead"),
        ({"rounds": 0}, "params.rounds", "'rounds' parameter"),
        ({"weight": "fancy"}, "params.weight", "one of 'bilateral'"),
        ({"radius": 500}, "params.radius", "(0, 50]"),
        ({"colour": 1}, "params.colour", "Unknown parameter 'colour'"),
        ({"truth": 5}, "params.truth", "must be the name of a vertex property"),
        ({"truth": ""}, "params.truth", "must be the name of a vertex property"),
        ("[1, 2]", "params", "must be a JSON object"),
        ('{"alpha": 0.1', "params", "not valid JSON"),
        ("NaN", "params", "must be a JSON object"),
    ],
)
def test_bad_parameters_are_rejected_before_queueing(client, server, params, field, words):
    before = client.get("/jobs", params={"limit": 1}).json()["numberMatched"]
    body = assert_problem(submit(client, params=params), 422, "invalid-parameter", field)
    assert words in body["detail"]
    assert client.get("/jobs", params={"limit": 1}).json()["numberMatched"] == before
    assert not _stray_dirs(server)


def _stray_dirs(server: Server) -> list[str]:
    store = SQLiteJobStore(server.data_dir / "jobs.sqlite3", server.data_dir)
    known = {j.job_id for j in store.list(limit=10_000)[0]}
    return [d for d in os.listdir(server.data_dir / "jobs") if d not in known]


def test_bad_uploads(client, server):
    sample = SAMPLE.read_bytes()
    r = client.post("/jobs", data={"params": "{}"}, files={"other": ("x.ply", sample)})
    assert_problem(r, 422, "invalid-upload", "other")
    r = client.post("/jobs", files={"params": (None, "{}")})
    assert_problem(r, 422, "invalid-upload", "file")
    body = assert_problem(submit(client, filename="cloud.docx"), 415, "unsupported-format", "file")
    assert ".ply" in body["detail"] and "docx" in body["detail"]
    assert_problem(submit(client, filename="cloud"), 415, "unsupported-format", "file")
    assert_problem(submit(client, content=b""), 422, "invalid-upload", "file")
    r = client.post("/jobs", files=[("file", ("a.ply", sample)), ("file", ("b.ply", sample))])
    assert_problem(r, 422, "invalid-upload", "file")
    assert_problem(client.post("/jobs", json={"file": "x"}), 415, "invalid-upload")
    # A body cut off before its closing boundary.
    raw = (b"--XyZ\r\nContent-Disposition: form-data; name=\"file\"; filename=\"a.ply\"\r\n\r\n" + sample[:1000])
    r = client.post("/jobs", content=raw, headers={"content-type": "multipart/form-data; boundary=XyZ"})
    assert_problem(r, 400, "invalid-upload")
    assert not _stray_dirs(server)


def test_oversized_upload_is_refused_while_streaming(client, server):
    big = os.urandom(1_500_000)  # the test server's limit is 1 MB
    body = assert_problem(submit(client, content=big), 413, "payload-too-large")
    assert "1 MB" in body["detail"] and "FEATDET_MAX_UPLOAD_MB" in body["detail"]

    # Chunked (no Content-Length): the limit is enforced on the bytes as they arrive.
    def chunks():
        yield b"--B0\r\nContent-Disposition: form-data; name=\"file\"; filename=\"big.ply\"\r\n\r\n"
        for _ in range(30):
            yield os.urandom(64 * 1024)
        yield b"\r\n--B0--\r\n"

    r = client.post("/jobs", content=chunks(), headers={"content-type": "multipart/form-data; boundary=B0"})
    assert_problem(r, 413, "payload-too-large")
    assert not _stray_dirs(server)
    assert client.get("/health").status_code == 200


def test_unreadable_cloud_is_refused_or_fails(client):
    # What the header shows is refused before queueing, with the reader's message ...
    body = assert_problem(submit(client, content=b"ply\nformat ascii 1.0\nelement vertex 3\nend_header\n1 2\n",
                                 filename="bad.ply"), 422, "invalid-cloud", "file")
    assert "has no properties" in body["detail"]
    # ... what only the body shows becomes a failed job whose message is the reader's.
    r = submit(client, content=b"1 2 3\n4 5 nope\n", filename="bad.xyz")
    info = wait_for(client, r.json()["jobID"])
    assert info["status"] == "failed" and "line 2" in info["message"] and "nope" in info["message"]
    body = assert_problem(client.get(f"/jobs/{info['jobID']}/results"), 404, "job-failed")
    assert info["message"] in body["detail"]

    r = submit(client, params={"truth": "no_such_property"})
    info = wait_for(client, r.json()["jobID"])
    assert info["status"] == "failed" and "no_such_property" in info["message"]


def test_unknown_jobs_routes_and_queries(client):
    missing = str(uuid.uuid4())
    for r in (client.get(f"/jobs/{missing}"), client.get(f"/jobs/{missing}/results"),
              client.delete(f"/jobs/{missing}")):
        assert_problem(r, 404, "no-such-job")
    assert_problem(client.get("/nowhere"), 404, "not-found")
    assert_problem(client.put("/jobs"), 405, "method-not-allowed")
    assert_problem(client.get("/jobs", params={"limit": 0}), 422, "invalid-request", "query.limit")
    assert_problem(client.get("/jobs", params={"offset": "x"}), 422, "invalid-request", "query.offset")


def test_results_not_ready(client, server):
    # A job row that no worker will take: the answer must be OGC's result-not-ready.
    store = SQLiteJobStore(server.data_dir / "jobs.sqlite3", server.data_dir)
    job_id = str(uuid.uuid4())
    jobs = server.data_dir / "jobs"
    store.create(Job(job_id=job_id, status=JobStatus.accepted, input_path=files.input_path(jobs, job_id, "ply"),
                     result_dir=files.result_dir(jobs, job_id), input_format="ply", input_bytes=1))
    try:
        body = assert_problem(client.get(f"/jobs/{job_id}/results"), 404, "result-not-ready")
        assert body["type"] == "http://www.opengis.net/def/exceptions/ogcapi-processes-1/1.0/result-not-ready"
        assert_problem(client.get(f"/jobs/{job_id}/results", params={"format": "xml"}), 422,
                       "invalid-request", "query.format")
    finally:
        assert client.delete(f"/jobs/{job_id}").json()["status"] == "dismissed"


def test_service_unharmed_after_errors(client):
    # Runs after the error tests in this module: the service still does real work.
    assert client.get("/health").json() == {"status": "ok"}
    assert client.get("/ready").status_code == 200
    info = wait_for(client, submit(client, params={"truth": "label"}).json()["jobID"])
    assert info["status"] == "successful"


@pytest.fixture(scope="module")
def tight_server(tmp_path_factory):
    """One worker and no waiting room: a second unfinished job is refused."""
    yield from served(tmp_path_factory, "tight", {"FEATDET_WORKERS": "1", "FEATDET_MAX_QUEUE": "0"})


def test_full_queue_answers_429_with_retry_after(tight_server):
    with httpx.Client(base_url=tight_server.url, timeout=30) as client:
        slow = submit(client, params=SLOW)
        assert slow.status_code == 201
        try:
            body = assert_problem(submit(client), 429, "queue-full")
            r = submit(client)
            assert int(r.headers["retry-after"]) >= 1
            assert "retry in" in body["detail"]
            assert client.get("/jobs").json()["numberMatched"] == 1  # refused jobs leave no trace
        finally:
            client.delete(f"/jobs/{slow.json()['jobID']}")
        # Once the cancelled job's worker is replaced, a place is free again.
        # (A new worker loads the compiled kernels first: minutes on a loaded machine.)
        deadline = time.monotonic() + 180
        while True:
            ready = client.get("/ready")  # 503 while the killed worker is being replaced
            if ready.status_code == 200 and ready.json()["running"] == 0:
                break
            assert time.monotonic() < deadline, f"the replaced worker is not ready: {ready.text}"
            time.sleep(0.05)
        ok = submit(client)
        assert ok.status_code == 201, ok.text
        assert wait_for(client, ok.json()["jobID"])["status"] == "successful"
        metrics = client.get("/metrics").text
        assert 'featdet_jobs_rejected_total{reason="queue-full"} 2' in metrics

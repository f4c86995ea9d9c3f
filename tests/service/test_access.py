"""Access: API keys and isolation between them, request ids, structured logs, file names."""

from __future__ import annotations

import hashlib
import json
import os
import re
import sqlite3

import httpx
import pytest
from svc_helpers import SAMPLE, Server, assert_problem, served, submit, wait_for

from service.auth import KeyRing, owner_id
from service.settings import Settings, SettingsError

ALICE, BOB = "alice-key-0123456789abcdef", "bob-key-fedcba9876543210"


@pytest.fixture(scope="module")
def keyed(tmp_path_factory):
    yield from served(tmp_path_factory, "keyed",
                      {"FEATDET_API_KEYS": f"{ALICE}, {BOB}", "FEATDET_LOG_LEVEL": "info"})


def _client(server: Server, key: str | None = None) -> httpx.Client:
    headers = {"Authorization": f"Bearer {key}"} if key else {}
    return httpx.Client(base_url=server.url, timeout=30, headers=headers)


def _records(server: Server) -> list[dict]:
    return [json.loads(x) for x in server.log().split("\n") if x.startswith("{")]


# -- API keys ---------------------------------------------------------------------------
@pytest.mark.parametrize(("method", "path"), [
    ("GET", "/jobs"), ("POST", "/jobs"), ("GET", "/jobs/0f4c2a8e-6a53-4cf6-9f8e-2b1d8f1e6c3a"),
    ("DELETE", "/jobs/0f4c2a8e-6a53-4cf6-9f8e-2b1d8f1e6c3a"),
    ("GET", "/jobs/0f4c2a8e-6a53-4cf6-9f8e-2b1d8f1e6c3a/results"), ("GET", "/metrics"),
])
def test_requests_without_a_valid_key_get_401(keyed, method, path):
    with _client(keyed) as anon, _client(keyed, "wrong-key-0123456789abcdef") as wrong:
        r = anon.request(method, path)
        body = assert_problem(r, 401, "unauthorized")
        assert r.headers["www-authenticate"] == 'Bearer realm="featdet"'
        assert "Authorization: Bearer" in body["detail"]
        r = wrong.request(method, path)
        assert_problem(r, 401, "unauthorized")
        assert r.headers["www-authenticate"] == 'Bearer realm="featdet", error="invalid_token"'
        r = anon.request(method, path, headers={"Authorization": f"Basic {ALICE}"})
        assert_problem(r, 401, "unauthorized")
        assert 'error="invalid_request"' in r.headers["www-authenticate"]


def test_open_endpoints_need_no_key(keyed):
    with _client(keyed) as anon:
        for path in ("/health", "/ready", "/", "/openapi.json", "/samples/cube.ply"):
            assert anon.get(path).status_code == 200, path


def test_a_refused_upload_is_not_read_or_stored(keyed):
    with _client(keyed) as anon:
        before = set(os.listdir(keyed.data_dir / "jobs"))
        assert_problem(submit(anon), 401, "unauthorized")
        assert set(os.listdir(keyed.data_dir / "jobs")) == before


def test_each_key_sees_only_its_own_jobs(keyed):
    with _client(keyed, ALICE) as alice, _client(keyed, BOB) as bob:
        mine = submit(alice, params={"truth": "label"}).json()["jobID"]
        assert wait_for(alice, mine)["status"] == "successful"
        theirs = submit(bob).json()["jobID"]
        wait_for(bob, theirs)
        missing = "0f4c2a8e-6a53-4cf6-9f8e-2b1d8f1e6c3a"
        for path in (f"/jobs/{mine}", f"/jobs/{mine}/results", f"/jobs/{mine}/results?format=ply"):
            other, absent = bob.get(path), bob.get(path.replace(mine, missing))
            body = assert_problem(other, 404, "no-such-job")
            # Exactly as if the job did not exist (only the id differs).
            assert body["detail"].replace(mine, "X") == absent.json()["detail"].replace(missing, "X")
        assert_problem(bob.delete(f"/jobs/{mine}"), 404, "no-such-job")
        assert alice.get(f"/jobs/{mine}").json()["status"] == "successful"  # untouched
        assert {j["jobID"] for j in bob.get("/jobs").json()["jobs"]} == {theirs}
        listing = alice.get("/jobs").json()
        assert {j["jobID"] for j in listing["jobs"]} == {mine} and listing["numberMatched"] == 1
        assert alice.get(f"/jobs/{mine}/results").json()["counts"]["points"] == 2904


def test_the_store_keeps_a_hash_not_the_key(keyed):
    with _client(keyed, ALICE) as alice:
        job_id = submit(alice).json()["jobID"]
        wait_for(alice, job_id)
    db = sqlite3.connect(keyed.data_dir / "jobs.sqlite3")
    (owner,) = db.execute("SELECT owner FROM jobs WHERE job_id = ?", (job_id,)).fetchone()
    db.close()
    assert owner == "sha256:" + hashlib.sha256(ALICE.encode()).hexdigest() == owner_id(ALICE)
    for path in keyed.data_dir.rglob("*"):
        if path.is_file():
            assert ALICE.encode() not in path.read_bytes(), path
    assert ALICE not in keyed.log() and BOB not in keyed.log()


def test_keys_are_compared_in_constant_time(monkeypatch):
    import hmac

    ring = KeyRing([ALICE, BOB, "third-key-0123456789abcdef"])
    calls = []
    real = hmac.compare_digest
    monkeypatch.setattr(hmac, "compare_digest", lambda a, b: calls.append(1) or real(a, b))
    assert ring.owner_of(ALICE) == owner_id(ALICE)  # the first key matches ...
    assert len(calls) == 3  # ... and every key is still compared
    calls.clear()
    assert ring.owner_of("nobody-0123456789abcdef") is None and len(calls) == 3
    assert not KeyRing().enabled


def test_key_settings_are_checked_and_never_echoed():
    with pytest.raises(SettingsError) as info:
        Settings.load({"FEATDET_API_KEYS": "short"})
    assert "FEATDET_API_KEYS" in str(info.value) and "short" not in str(info.value)
    s = Settings.load({"FEATDET_API_KEYS": f"{ALICE},{BOB}"})
    assert s.api_keys == (ALICE, BOB) and ALICE not in repr(s)


# -- request ids and structured logs ---------------------------------------------------------
def test_every_response_has_a_request_id(keyed):
    with _client(keyed, ALICE) as c:
        responses = [c.get("/health"), c.get("/nowhere"), c.put("/jobs"), c.get("/jobs", params={"limit": 0}),
                     c.get("/jobs", headers={"Authorization": "Bearer nope-0123456789abcdef"}),
                     submit(c, filename="x.docx")]
        ids = [r.headers["x-request-id"] for r in responses]
        assert all(re.fullmatch(r"[0-9a-f]{32}", i) for i in ids) and len(set(ids)) == len(ids)
        r = c.get("/health", headers={"X-Request-ID": "ci-run-42:step/7"})
        assert r.headers["x-request-id"] == "ci-run-42:step/7"  # a sane one is kept
        for insane in (b"x" * 200, b"a b", "é".encode(), b"a\tb", b"<script>"):
            r = c.get("/health", headers={"X-Request-ID": insane})
            assert re.fullmatch(r"[0-9a-f]{32}", r.headers["x-request-id"]), insane


def test_500_answers_carry_the_request_id_too():
    import asyncio

    from service.app import create_app

    app = create_app(Settings())

    @app.get("/boom")
    def boom() -> None:
        raise RuntimeError("boom")

    async def ask() -> httpx.Response:
        transport = httpx.ASGITransport(app=app, raise_app_exceptions=False)
        async with httpx.AsyncClient(transport=transport, base_url="http://test") as c:
            return await c.get("/boom", headers={"X-Request-ID": "req-500"})

    r = asyncio.run(ask())
    assert_problem(r, 500, "internal-error")
    assert r.headers["x-request-id"] == "req-500" and "RuntimeError" not in r.text


def test_access_log_is_json_lines_with_ids(keyed):
    with _client(keyed, ALICE) as c:
        r = submit(c, params={"truth": "label"})
        job_id = r.json()["jobID"]
        wait_for(c, job_id)
        c.get(f"/jobs/{job_id}", headers={"X-Request-ID": "poll-1"})
        c.get("/jobs", params={"limit": 0}, headers={"X-Request-ID": "bad-query-1"})
    import time

    deadline = time.monotonic() + 10  # the access line is written once the answer is sent
    records = _records(keyed)
    while not any(x.get("request_id") == "bad-query-1" for x in records):
        assert time.monotonic() < deadline, "no access-log line for the last request"
        time.sleep(0.05)
        records = _records(keyed)
    for rec in records:
        assert {"time", "level", "logger", "message", "request_id"} <= set(rec), rec
        assert re.fullmatch(r"\d{4}-\d\d-\d\dT\d\d:\d\d:\d\d\.\d{3}Z", rec["time"])
    access = [x for x in records if x["logger"] == "featdet.service.access"]
    post = next(x for x in access if x["request_id"] == r.headers["x-request-id"])
    assert post["method"] == "POST" and post["path"] == "/jobs" and post["status"] == 201
    assert post["job_id"] == job_id and post["duration_ms"] >= 0
    poll = next(x for x in access if x["request_id"] == "poll-1")
    assert poll["status"] == 200 and poll["job_id"] == job_id and poll["path"] == f"/jobs/{job_id}"
    bad = next(x for x in access if x["request_id"] == "bad-query-1")
    assert bad["status"] == 422 and "job_id" not in bad


# -- upload file names never reach the file system ---------------------------------------------
@pytest.mark.parametrize("name", ["../../../../tmp/evil.ply", "/etc/evil.ply", "..\\..\\evil.ply",
                                  "evil.ply\r\nX-Injected: 1", "ünïcödé/évil.PLY", "a" * 300 + ".ply"])
def test_upload_file_names_never_become_paths(client, server, name):
    raw = (b"--B\r\nContent-Disposition: form-data; name=\"file\"; filename=\"" + name.encode("utf-8")
           + b"\"\r\n\r\n" + SAMPLE.read_bytes() + b"\r\n--B--\r\n")
    r = client.post("/jobs", content=raw, headers={"content-type": "multipart/form-data; boundary=B"})
    assert r.status_code in (201, 415), r.text
    if r.status_code == 201:
        job_id = r.json()["jobID"]
        assert os.listdir(server.data_dir / "jobs" / job_id)[0] == "input.ply"
        assert wait_for(client, job_id)["status"] == "successful"
        assert "evil" not in json.dumps(client.get(f"/jobs/{job_id}").json())
    for root, dirs, names in os.walk(server.data_dir):
        assert not any("evil" in n for n in dirs + names)
    assert not os.path.exists("/tmp/evil.ply") and not os.path.exists("/etc/evil.ply")

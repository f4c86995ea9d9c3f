"""The job flow over HTTP: submit, poll, results in every format, list, dismiss, remove."""

from __future__ import annotations

import io
import time
from datetime import datetime

import numpy as np
import pytest
from svc_helpers import SAMPLE, SAMPLE_POINTS, SLOW, assert_problem, submit, wait_for

import featdet
from featdet.cli import main as featdet_cli
from service.schemas import Diagnostics, ResolvedParameters

STATUS_KEYS = {"type", "processID", "jobID", "status", "message", "progress",
               "created", "started", "finished", "updated", "worker", "cluster", "links"}


def rfc3339(s: str) -> datetime:
    assert s.endswith("Z")
    return datetime.fromisoformat(s.replace("Z", "+00:00"))


def test_full_flow_with_ground_truth(client, tmp_path):
    r = submit(client, params={"truth": "label"})
    assert r.status_code == 201, r.text
    info = r.json()
    assert set(info) == STATUS_KEYS
    assert r.headers["location"] == f"/jobs/{info['jobID']}"
    assert info["status"] == "accepted" and info["progress"] == 0
    assert {link["rel"] for link in info["links"]} >= {"self", "http://www.opengis.net/def/rel/ogc/1.0/results"}

    seen_progress = []
    deadline = time.monotonic() + 90
    while info["status"] in ("accepted", "running") and time.monotonic() < deadline:
        seen_progress.append(info["progress"])
        time.sleep(0.05)
        info = client.get(r.headers["location"]).json()
    assert info["status"] == "successful", info
    assert info["worker"].startswith("local pid ") and info["cluster"] is None, info
    assert info["progress"] == 100
    assert seen_progress == sorted(seen_progress)  # never goes back
    created, started, finished = (rfc3339(info[k]) for k in ("created", "started", "finished"))
    assert created <= started <= finished <= rfc3339(info["updated"])

    res = client.get(f"/jobs/{info['jobID']}/results")
    assert res.status_code == 200 and res.headers["content-type"].startswith("application/json")
    body = res.json()
    assert set(body) == {"jobID", "labels", "counts", "metrics", "parameters", "diagnostics", "timings"}
    labels = np.array(body["labels"])
    assert labels.shape == (SAMPLE_POINTS,) and set(np.unique(labels)) <= {0, 1, 2}
    assert body["counts"]["points"] == SAMPLE_POINTS
    assert body["counts"]["feature"] == int((labels == 1).sum())
    assert body["counts"]["boundary"] == int((labels == 2).sum())
    # Metrics are those of the library on the same labels and ground truth.
    cloud = featdet.read_cloud(SAMPLE)
    expected = featdet.score(labels != 0, featdet.truth_from_cloud(cloud, "label"))
    assert body["metrics"] == expected
    params = body["parameters"]
    assert set(params) == set(ResolvedParameters.model_fields)  # documented == served
    assert params["truth"] == "label" and params["preset"] == "default"
    assert params["spacing"] > 0 and params["radius_abs"] > 0
    diag = body["diagnostics"]
    assert set(diag) == set(Diagnostics.model_fields)  # documented == served
    assert diag["labelled_share"] == pytest.approx(body["counts"]["feature_or_boundary"] / SAMPLE_POINTS)
    assert diag["spacing"] == pytest.approx(params["spacing"]) and isinstance(diag["warnings"], list)
    assert body["timings"]["total"] > 0

    # PLY: byte for byte what `featdet detect -o` writes.
    ply = client.get(f"/jobs/{info['jobID']}/results", params={"format": "ply"})
    assert ply.status_code == 200 and ply.headers["content-type"] == "application/x-ply"
    assert "attachment" in ply.headers["content-disposition"]
    cli_out = tmp_path / "cli.ply"
    assert featdet_cli(["detect", str(SAMPLE), "-o", str(cli_out), "--no-progress"]) == 0
    assert ply.content == cli_out.read_bytes()

    npy = client.get(f"/jobs/{info['jobID']}/results", params={"format": "npy"})
    assert npy.status_code == 200
    arr = np.load(io.BytesIO(npy.content), allow_pickle=False)
    assert arr.dtype == np.uint8 and np.array_equal(arr, labels)


def test_without_truth_metrics_are_null(client):
    r = submit(client, params={"alpha": 0.1, "rounds": 2})
    assert r.status_code == 201, r.text
    info = wait_for(client, r.json()["jobID"])
    assert info["status"] == "successful", info
    body = client.get(f"/jobs/{info['jobID']}/results").json()
    assert body["metrics"] is None
    assert body["parameters"]["alpha"] == 0.1 and body["parameters"]["rounds"] == 2
    assert body["parameters"]["truth"] is None
    assert body["counts"]["feature_or_boundary"] == int((np.array(body["labels"]) > 0).sum())


def test_list_jobs_pages_and_filters(client):
    ids = [submit(client).json()["jobID"] for _ in range(3)]  # 2 workers: one waits
    for job_id in ids:
        assert wait_for(client, job_id)["status"] == "successful"
    page = client.get("/jobs", params={"limit": 2}).json()
    assert page["numberMatched"] >= 3 and len(page["jobs"]) == 2
    assert [j["jobID"] for j in page["jobs"]] == ids[::-1][:2]  # newest first
    nxt = next(link["href"] for link in page["links"] if link["rel"] == "next")
    page2 = client.get(nxt).json()
    assert page2["jobs"][0]["jobID"] == ids[0]
    assert any(link["rel"] == "prev" for link in page2["links"])
    ok = client.get("/jobs", params={"status": "successful", "limit": 1000}).json()
    assert {j["status"] for j in ok["jobs"]} == {"successful"} and set(ids) <= {j["jobID"] for j in ok["jobs"]}
    both = client.get("/jobs?status=failed&status=dismissed&limit=1000").json()
    assert {j["status"] for j in both["jobs"]} <= {"failed", "dismissed"}
    assert_problem(client.get("/jobs", params={"status": "done"}), 422, "invalid-request", "query.status.0")


def test_cancel_running_job(client, server):
    r = submit(client, params=SLOW)
    job_id = r.json()["jobID"]
    wait_for(client, job_id, statuses=("running",), timeout=30)
    d = client.delete(f"/jobs/{job_id}")
    assert d.status_code == 200
    assert d.json()["status"] == "dismissed"
    assert client.get(f"/jobs/{job_id}").json()["status"] == "dismissed"
    assert_problem(client.get(f"/jobs/{job_id}/results"), 404, "job-dismissed")
    job_dir = server.data_dir / "jobs" / job_id
    deadline = time.monotonic() + 10
    while job_dir.exists() and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not job_dir.exists()
    # The killed worker is replaced and the service goes on.
    after = submit(client).json()["jobID"]
    assert wait_for(client, after)["status"] == "successful"
    assert client.get(f"/jobs/{job_id}").json()["status"] == "dismissed"


def test_cancel_queued_job(client):
    blockers = [submit(client, params=SLOW).json()["jobID"] for _ in range(2)]  # both workers busy
    queued = submit(client).json()["jobID"]
    try:
        assert client.get(f"/jobs/{queued}").json()["status"] == "accepted"
        assert client.delete(f"/jobs/{queued}").json()["status"] == "dismissed"
    finally:
        for job_id in blockers:
            client.delete(f"/jobs/{job_id}")
    time.sleep(0.5)
    info = client.get(f"/jobs/{queued}").json()
    assert info["status"] == "dismissed" and info["started"] is None


def test_delete_finished_job_removes_it_and_its_files(client, server):
    job_id = submit(client).json()["jobID"]
    assert wait_for(client, job_id)["status"] == "successful"
    assert (server.data_dir / "jobs" / job_id / "results" / "result.json").is_file()
    d = client.delete(f"/jobs/{job_id}")
    assert d.status_code == 200 and d.json()["status"] == "dismissed"
    assert "removed" in d.json()["message"]
    assert not (server.data_dir / "jobs" / job_id).exists()
    assert_problem(client.get(f"/jobs/{job_id}"), 404, "no-such-job")
    assert_problem(client.get(f"/jobs/{job_id}/results"), 404, "no-such-job")
    assert_problem(client.delete(f"/jobs/{job_id}"), 404, "no-such-job")


def test_job_ids_are_unguessable_uuids(client):
    import uuid

    ids = {submit(client, params={"rounds": 1}).json()["jobID"] for _ in range(2)}
    assert len(ids) == 2
    for job_id in ids:
        assert uuid.UUID(job_id).version == 4
        wait_for(client, job_id)

"""Liveness, readiness, Prometheus metrics, the landing page and the sample download."""

from __future__ import annotations

from svc_helpers import SAMPLE, submit, wait_for


def test_health(client):
    r = client.get("/health")
    assert r.status_code == 200 and r.json() == {"status": "ok"}


def test_ready_reports_the_pool(client):
    body = client.get("/ready").json()
    assert body["status"] == "ready"
    assert body["workers"] == 2 and body["live_workers"] >= 1
    assert body["max_queue"] == 32


def test_metrics_are_prometheus_text(client):
    wait_for(client, submit(client, params={"rounds": 1}).json()["jobID"])
    r = client.get("/metrics")
    assert r.status_code == 200 and r.headers["content-type"].startswith("text/plain; version=0.0.4")
    text = r.text
    for status in ("accepted", "running", "successful", "failed", "dismissed"):
        assert f'featdet_jobs{{status="{status}"}}' in text
    for name in ("featdet_queue_depth", "featdet_workers 2", "featdet_jobs_submitted_total",
                 'featdet_job_duration_seconds_bucket{le="+Inf"}', "featdet_job_duration_seconds_count"):
        assert name in text
    samples = [line for line in text.splitlines() if line and not line.startswith("#")]
    for line in samples:
        name_labels, value = line.rsplit(" ", 1)
        float(value)
        assert name_labels.startswith(("featdet_", "process_")), line  # ours and the standard ones
    assert any(line.startswith("process_resident_memory_bytes ") for line in samples)
    assert not any("_created" in line for line in samples)
    count = next(float(line.split()[-1]) for line in samples
                 if line.startswith("featdet_job_duration_seconds_count"))
    assert count >= 1


def test_landing_page_links(client):
    body = client.get("/").json()
    hrefs = {link["href"] for link in body["links"]}
    assert {"/openapi.json", "/jobs", "/samples/cube.ply", "/health", "/ready"} <= hrefs
    for href in hrefs:
        assert client.get(href).status_code == 200, href


def test_sample_download(client):
    r = client.get("/samples/cube.ply")
    assert r.status_code == 200 and r.content == SAMPLE.read_bytes()
    assert r.content.startswith(b"ply\nformat binary_little_endian 1.0\n")

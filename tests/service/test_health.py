"""Liveness, readiness, Prometheus metrics, the landing page and the sample download."""

from __future__ import annotations

from datetime import datetime, timedelta, timezone
from pathlib import Path

from prometheus_client.parser import text_string_to_metric_families
from svc_helpers import SAMPLE, submit, wait_for

from service.metrics import ServiceMetrics
from service.store import Job, JobStatus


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


def _samples(metrics: ServiceMetrics) -> dict[tuple[str, tuple], float]:
    return {(s.name, tuple(sorted(s.labels.items()))): s.value
            for family in text_string_to_metric_families(metrics.render()) for s in family.samples}


def test_each_app_counts_on_its_own_registry():
    """Two ServiceMetrics in one process (as two apps) neither clash nor share counts;
    a 3 s job lands in the le=5 bucket and not in le=2.5."""
    a, b = ServiceMetrics(), ServiceMetrics()
    start = datetime(2026, 1, 1, tzinfo=timezone.utc)
    job = Job("j", JobStatus.successful, Path("in.ply"), Path("results"), "ply", 1,
              started=start, finished=start + timedelta(seconds=3))
    a.job_finished(job)
    a.upload_rejected("queue-full")
    sa, sb = _samples(a), _samples(b)
    assert sa[("featdet_job_duration_seconds_bucket", (("le", "5.0"),))] == 1
    assert sa[("featdet_job_duration_seconds_bucket", (("le", "2.5"),))] == 0
    assert sa[("featdet_job_duration_seconds_sum", ())] == 3
    assert sa[("featdet_jobs_finished_total", (("status", "successful"),))] == 1
    assert sa[("featdet_jobs_rejected_total", (("reason", "queue-full"),))] == 1
    assert sb[("featdet_job_duration_seconds_count", ())] == 0
    assert sb[("featdet_jobs_finished_total", (("status", "successful"),))] == 0
    assert ("featdet_jobs_rejected_total", (("reason", "queue-full"),)) not in sb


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

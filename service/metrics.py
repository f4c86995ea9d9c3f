"""Prometheus metrics, written by ``prometheus_client`` on a registry of the app's own.

Gauges are read at scrape time from the store and the executor (a collector, so a scrape
always sees the current values); counters and the duration histogram count what this
process has seen since it started. The standard ``process_*`` metrics describe the API
process (not its worker processes).

Each :class:`ServiceMetrics` has its own ``CollectorRegistry`` rather than the library's
global one, so several apps in one process (the tests start many) never clash over names.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Mapping

from prometheus_client import (CollectorRegistry, Counter, Histogram, ProcessCollector,
                               disable_created_metrics, generate_latest)
from prometheus_client.core import GaugeMetricFamily, Metric
from prometheus_client.registry import Collector

from .executor import ExecutorStats
from .store import Job, JobStatus

# Without this every counter and histogram gets a second family, ``<name>_created`` (its
# creation time); process_start_time_seconds says the same once. Process-wide, as the
# library has it: the service owns its process.
disable_created_metrics()

DURATION_BUCKETS = (0.1, 0.25, 0.5, 1, 2.5, 5, 10, 30, 60, 120, 300, 600, 1800, 3600)

#: The media type of :meth:`ServiceMetrics.render`'s text (what ``generate_latest`` writes).
CONTENT_TYPE = "text/plain; version=0.0.4; charset=utf-8"


class ServiceMetrics:
    """Counters updated as jobs are submitted, rejected and finished, and the gauges of
    the store and executor registered by :meth:`watch`."""

    def __init__(self) -> None:
        self.registry = CollectorRegistry()
        self._submitted = Counter("featdet_jobs_submitted", "Jobs accepted by POST /jobs.",
                                  registry=self.registry)
        self._rejected = Counter("featdet_jobs_rejected", "Submissions refused, by reason (problem type).",
                                 ["reason"], registry=self.registry)
        self._finished = Counter("featdet_jobs_finished", "Jobs that reached a final status.",
                                 ["status"], registry=self.registry)
        for s in JobStatus:  # every final status is shown from the start, at 0
            if s.finished:
                self._finished.labels(status=s.value)
        self._duration = Histogram("featdet_job_duration_seconds",
                                   "Run time of successful jobs, from start to finish.",
                                   buckets=DURATION_BUCKETS, registry=self.registry)
        ProcessCollector(registry=self.registry)  # reads /proc at scrape time; absent elsewhere

    def watch(self, count_by_status: Callable[[], Mapping[JobStatus, int]],
              executor_stats: Callable[[], ExecutorStats]) -> None:
        """Report the store's and the executor's state, read at every scrape."""
        self.registry.register(_StateCollector(count_by_status, executor_stats))

    def job_submitted(self) -> None:
        self._submitted.inc()

    def upload_rejected(self, reason: str) -> None:
        self._rejected.labels(reason=reason).inc()

    def job_finished(self, job: Job) -> None:
        self._finished.labels(status=job.status.value).inc()
        d = job.duration_s
        if job.status == JobStatus.successful and d is not None:
            self._duration.observe(d)

    def render(self) -> str:
        """Every metric, in the Prometheus text exposition format 0.0.4."""
        return generate_latest(self.registry).decode("utf-8")


class _StateCollector(Collector):
    """The gauges read from the store and the executor when scraped."""

    def __init__(self, count_by_status: Callable[[], Mapping[JobStatus, int]],
                 executor_stats: Callable[[], ExecutorStats]) -> None:
        self._count_by_status = count_by_status
        self._executor_stats = executor_stats

    def collect(self) -> Iterator[Metric]:
        by_status = self._count_by_status()
        jobs = GaugeMetricFamily("featdet_jobs", "Jobs in the store by status.", labels=["status"])
        for s in JobStatus:
            jobs.add_metric([s.value], by_status.get(s, 0))
        yield jobs
        ex = self._executor_stats()
        for name, help_, value in (
            ("featdet_queue_depth", "Jobs waiting for a free worker.", ex.queued),
            ("featdet_jobs_running", "Jobs handed to a worker process.", ex.busy),
            ("featdet_memory_reserved_bytes",
             "Estimated peak memory of the running jobs (their admission reservations).", ex.reserved_bytes),
            ("featdet_queue_waiting_for_memory",
             "1 when the next queued job waits for memory rather than for a worker.", int(ex.waiting_for_memory)),
            ("featdet_workers", "Configured worker processes.", ex.workers),
            ("featdet_workers_live", "Worker processes ready to take a job.", ex.live_workers),
        ):
            yield GaugeMetricFamily(name, help_, value=value)
        info = GaugeMetricFamily("featdet_executor_info",
                                 "Where jobs run: executor 'local' or 'dask', and the Dask scheduler's address.",
                                 labels=["executor", "cluster"])
        info.add_metric([ex.executor, ex.cluster or ""], 1)
        yield info
        per_worker = GaugeMetricFamily("featdet_worker_jobs_running", "Jobs each live worker runs now.",
                                       labels=["worker"])
        for worker, n in ex.worker_jobs:
            per_worker.add_metric([worker], n)
        yield per_worker

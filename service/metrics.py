"""Prometheus metrics, in the text exposition format (no client library needed).

Gauges are read at scrape time from the store and the executor; counters and the
duration histogram count what this process has seen since it started.
"""

from __future__ import annotations

import threading
from collections.abc import Mapping

from .executor import ExecutorStats
from .store import Job, JobStatus

DURATION_BUCKETS = (0.1, 0.25, 0.5, 1, 2.5, 5, 10, 30, 60, 120, 300, 600, 1800, 3600)


class ServiceMetrics:
    """Counters updated as jobs are submitted, rejected and finished."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self.submitted = 0
        self.rejected: dict[str, int] = {}
        self.finished: dict[str, int] = {s.value: 0 for s in JobStatus if s.finished}
        self.bucket_counts = [0] * len(DURATION_BUCKETS)
        self.duration_sum = 0.0
        self.duration_count = 0

    def job_submitted(self) -> None:
        with self._lock:
            self.submitted += 1

    def upload_rejected(self, reason: str) -> None:
        with self._lock:
            self.rejected[reason] = self.rejected.get(reason, 0) + 1

    def job_finished(self, job: Job) -> None:
        with self._lock:
            self.finished[job.status.value] = self.finished.get(job.status.value, 0) + 1
            d = job.duration_s
            if job.status == JobStatus.successful and d is not None:
                self.duration_sum += d
                self.duration_count += 1
                for i, bound in enumerate(DURATION_BUCKETS):
                    if d <= bound:
                        self.bucket_counts[i] += 1

    def render(self, by_status: Mapping[JobStatus, int], executor: ExecutorStats) -> str:
        lines: list[str] = []

        def metric(name: str, kind: str, help_: str, samples: list[tuple[str, float]]) -> None:
            lines.append(f"# HELP {name} {help_}")
            lines.append(f"# TYPE {name} {kind}")
            for labels, value in samples:
                lines.append(f"{name}{labels} {_num(value)}")

        metric("featdet_jobs", "gauge", "Jobs in the store by status.",
               [(f'{{status="{s.value}"}}', by_status.get(s, 0)) for s in JobStatus])
        metric("featdet_queue_depth", "gauge", "Jobs waiting for a free worker.",
               [("", executor.queued)])
        metric("featdet_jobs_running", "gauge", "Jobs handed to a worker process.",
               [("", executor.busy)])
        metric("featdet_memory_reserved_bytes", "gauge",
               "Estimated peak memory of the running jobs (their admission reservations).",
               [("", executor.reserved_bytes)])
        metric("featdet_queue_waiting_for_memory", "gauge",
               "1 when the next queued job waits for memory rather than for a worker.",
               [("", int(executor.waiting_for_memory))])
        metric("featdet_workers", "gauge", "Configured worker processes.", [("", executor.workers)])
        metric("featdet_workers_live", "gauge", "Worker processes ready to take a job.",
               [("", executor.live_workers)])
        metric("featdet_executor_info", "gauge",
               "Where jobs run: executor 'local' or 'dask', and the Dask scheduler's address.",
               [(f'{{executor="{executor.executor}",cluster="{_label(executor.cluster or "")}"}}', 1)])
        metric("featdet_worker_jobs_running", "gauge", "Jobs each live worker runs now.",
               [(f'{{worker="{_label(w)}"}}', n) for w, n in executor.worker_jobs])
        with self._lock:
            metric("featdet_jobs_submitted_total", "counter", "Jobs accepted by POST /jobs.",
                   [("", self.submitted)])
            metric("featdet_jobs_rejected_total", "counter",
                   "Submissions refused, by reason (problem type).",
                   [(f'{{reason="{r}"}}', n) for r, n in sorted(self.rejected.items())])
            metric("featdet_jobs_finished_total", "counter", "Jobs that reached a final status.",
                   [(f'{{status="{s}"}}', n) for s, n in sorted(self.finished.items())])
            name = "featdet_job_duration_seconds"
            lines.append(f"# HELP {name} Run time of successful jobs, from start to finish.")
            lines.append(f"# TYPE {name} histogram")
            for bound, n in zip(DURATION_BUCKETS, self.bucket_counts):
                lines.append(f'{name}_bucket{{le="{_num(bound)}"}} {n}')
            lines.append(f'{name}_bucket{{le="+Inf"}} {self.duration_count}')
            lines.append(f"{name}_sum {_num(self.duration_sum)}")
            lines.append(f"{name}_count {self.duration_count}")
        return "\n".join(lines) + "\n"


def _label(v: str) -> str:
    """A Prometheus label value, escaped."""
    return v.replace("\\", "\\\\").replace('"', '\\"').replace("\n", "\\n")


def _num(v: float) -> str:
    return repr(float(v)) if isinstance(v, float) and not float(v).is_integer() else str(int(v))

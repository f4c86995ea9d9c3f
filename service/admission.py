"""Memory-aware admission: may the next queued job start beside the running ones?

Each job's peak memory is estimated before it runs (:mod:`service.memory`).  A job
checked alone against the machine's free memory is not enough when several workers
start large jobs together: each fits alone, together they swap or meet the OOM
killer.  So the executor asks a :class:`MemoryGate` before it hands a job to a free
worker, with what every running job has reserved:

* **Machine headroom** = free memory now (MemAvailable, lowered to the container's
  headroom) minus what the running jobs have reserved but not yet allocated.  A
  running job's allocation so far is its worker's resident memory over that worker's
  idle size (measured when it became warm); a job that already holds its peak leaves
  nothing outstanding, one that just started leaves almost all of its estimate.
* **Budget headroom** (``FEATDET_MEMORY_BUDGET_MB``, optional) = the budget minus
  the estimates of the running jobs.

A job starts when its estimate fits in both; else it waits at the head of the queue
(first in, first out: a large job is not overtaken by smaller ones and cannot
starve) until a running job ends.  With nothing running it always starts, and the
worker's own check (:func:`service.memory.check`) refuses it with a precise message
if the machine cannot hold it.  A job larger than the whole budget can never start:
it is failed at once (uploads whose header shows this are refused with 413).
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from dataclasses import dataclass
from enum import Enum

from . import memory


@dataclass(frozen=True)
class Reservation:
    """Memory a running job was admitted with."""

    need: int  # bytes, the job's estimate
    pid: int | None  # its worker process
    idle_rss: int | None  # that worker's resident memory before any job


class Verdict(str, Enum):
    start = "start"
    wait = "wait"
    never = "never"


@dataclass(frozen=True)
class Decision:
    verdict: Verdict
    headroom: int | None  # bytes the job could have had now (None: unbounded)
    reason: str  # for logs and for the failure message of a job that can never start


def _mb(n: float) -> str:
    return f"{n / memory.MB:,.0f} MB"


class MemoryGate:
    """Decides, from memory alone, whether a job may start now (see the module docstring).

    ``free`` and ``rss`` read the machine (injected in tests): ``free()`` is the memory a
    new allocation can get (bytes or None), ``rss(pid)`` a process's resident bytes.
    """

    def __init__(
        self,
        budget_mb: float = 0.0,
        *,
        free: Callable[[], int | None] | None = None,
        rss: Callable[[int | None], int | None] = memory.process_rss,
    ):
        self.budget = int(budget_mb * memory.MB) if budget_mb and budget_mb > 0 else None
        self._free = free if free is not None else (lambda: memory.available_bytes()[0])
        self.rss = rss

    def outstanding(self, r: Reservation) -> int:
        """Bytes of ``r`` its job has not allocated yet (all of them if unknown)."""
        rss = self.rss(r.pid)
        if rss is None or r.idle_rss is None:
            return r.need
        return max(0, r.need - max(0, rss - r.idle_rss))

    def decide(self, need: int | None, running: Iterable[Reservation]) -> Decision:
        running = list(running)
        need = int(need or 0)
        if self.budget is not None and need > self.budget:
            return Decision(Verdict.never, self.budget,
                            f"The job would need about {_mb(need)} of memory, more than the "
                            f"{_mb(self.budget)} budget for all running jobs (FEATDET_MEMORY_BUDGET_MB); "
                            "send a smaller cloud or a smaller radius.")
        room: list[tuple[int, str]] = []
        free = self._free()
        if free is not None:
            pending = sum(self.outstanding(r) for r in running)
            room.append((free - pending, f"{_mb(free)} free on the machine, {_mb(pending)} of it "
                                         "promised to running jobs"))
        if self.budget is not None:
            used = sum(r.need for r in running)
            room.append((self.budget - used, f"{_mb(used)} of the {_mb(self.budget)} budget reserved "
                                             "by running jobs"))
        headroom, why = min(room) if room else (None, "no bound")
        if not running or headroom is None or need <= headroom:
            return Decision(Verdict.start, headroom, why)
        return Decision(Verdict.wait, headroom,
                        f"needs about {_mb(need)}, {_mb(max(headroom, 0))} can be had now ({why})")

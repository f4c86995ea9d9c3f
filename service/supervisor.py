"""What both executors share: one supervisor thread that owns their state.

:class:`~service.executor.LocalProcessExecutor` and :class:`~service.dask_executor.DaskExecutor`
both run every decision (start a job, record its end, cancel, time out, stop) in one
thread, fed by a queue of events, so that no state is shared between callbacks. The
loop, the event queue, ``cancel`` and the hook called when a job finished live here;
each executor says how it handles an event (:meth:`Supervised._handle`) and what it
checks after each one (:meth:`Supervised._after_event`: time limits, dispatching).
"""

from __future__ import annotations

import logging
import queue
import threading
from collections.abc import Callable

from .store import Job, JobStore

log = logging.getLogger("featdet.service.executor")

#: Called in the supervisor thread once a job reached a final status through the executor.
FinishedHook = Callable[[Job], None]


class Supervised:
    """Base of the executors: the supervisor thread and its event queue.

    Events are tuples, ``(kind, ...)``: ``("stop",)`` ends the loop after
    :meth:`_stop_all`; ``("tick",)`` comes every :attr:`TICK_S` without events; any
    other kind goes to :meth:`_handle`. Subclasses set ``store``, ``_lock`` and
    ``_accepting`` and call :meth:`_init_supervisor` in their ``__init__``.
    """

    TICK_S = 0.25
    #: The supervisor thread's name (and what its errors are logged as).
    THREAD_NAME = "featdet-executor"

    store: JobStore
    _lock: threading.Lock
    _accepting: bool

    def _init_supervisor(self, on_finished: FinishedHook | None) -> None:
        self._events: queue.Queue[tuple] = queue.Queue()
        self._thread: threading.Thread | None = None
        self._on_finished = on_finished

    # -- the subclass's part ------------------------------------------------------------
    def _handle(self, event: tuple) -> None:
        raise NotImplementedError

    def _after_event(self) -> None:
        """Run after every event (and tick): check deadlines, start what can start."""
        raise NotImplementedError

    def _stop_all(self) -> None:
        raise NotImplementedError

    # -- shared ---------------------------------------------------------------------------
    def cancel(self, job_id: str) -> None:
        self._events.put(("cancel", job_id))

    def _start_supervisor(self) -> None:
        self._thread = threading.Thread(target=self._run, name=self.THREAD_NAME, daemon=True)
        self._thread.start()

    def _stop_supervisor(self, timeout: float = 30.0) -> None:
        """Stop accepting jobs, then let the supervisor stop everything and end."""
        with self._lock:
            self._accepting = False
        if self._thread is not None:
            self._events.put(("stop",))
            self._thread.join(timeout=timeout)
            self._thread = None

    def _run(self) -> None:
        while True:
            try:
                event = self._events.get(timeout=self.TICK_S)
            except queue.Empty:
                event = ("tick",)
            try:
                if event[0] == "stop":
                    self._stop_all()
                    return
                self._handle(event)
                self._after_event()
            except Exception:  # the supervisor must survive anything
                log.exception("%s supervisor error on %r", self.THREAD_NAME, event)

    def _finished(self, job_id: str) -> None:
        if self._on_finished is None:
            return
        job = self.store.get(job_id)
        if job is not None and job.status.finished:
            try:
                self._on_finished(job)
            except Exception:
                log.exception("on_finished hook failed for job %s", job_id)

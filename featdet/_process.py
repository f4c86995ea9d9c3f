"""Process-wide thread settings of the ``featdet`` command line (imports only ``os``/``sys``).

A ``featdet detect`` process (and ``segment``, ``lines``, ``reconstruct``) runs one
detection on the main thread; its parallel work is Numba's (``prange`` kernels on
every core). Two thread pools would otherwise compete with Numba's threads for the
cores:

- OpenBLAS (NumPy's and SciPy's copies) starts one thread per core when it loads and
  keeps them spinning for a while after each BLAS call. featdet's hot paths make no
  BLAS calls (the 3x3 eigenproblems and sums are in the kernels), so the command line
  asks for one BLAS thread (``OPENBLAS_NUM_THREADS=1``): no BLAS threads at all.
- Numba's threading layer: the ``workqueue`` layer, whose idle threads sleep, instead
  of OpenMP's, whose idle threads spin between parallel regions (``libgomp`` took
  ~4 % of a 1M-point run's CPU) and take the core from the main thread's serial work.
  ``workqueue`` is not safe for parallel kernels launched from several Python threads
  at once; the local commands launch them from the main thread only (the service,
  which runs jobs in other threads, keeps Numba's default).

These take effect only before NumPy and Numba load, so :func:`apply_cli_defaults`
sets them (``os.environ.setdefault``: a value the user exported wins) only while
NumPy is not imported yet, i.e. when the command line starts the process; a caller
that imports :func:`featdet.cli.main` into a running program (tests) changes nothing.
"""

from __future__ import annotations

import os
import sys

#: Environment defaults of the local commands (docs/architecture.md, "Threads").
CLI_ENV = {
    "OPENBLAS_NUM_THREADS": "1",
    "NUMBA_THREADING_LAYER": "workqueue",
}

#: Subcommands that run one detection on the main thread.
LOCAL_COMMANDS = ("detect", "segment", "lines", "reconstruct")


def apply_cli_defaults(command: str | None, environ=None) -> dict[str, str]:
    """Set :data:`CLI_ENV` (where unset) for a local ``command``; return what was set.

    Nothing is set for other commands (``serve``, ``submit``, ...) or once NumPy is
    imported (the settings could not take effect, and would leak into a host program).
    """
    environ = os.environ if environ is None else environ
    if command not in LOCAL_COMMANDS or "numpy" in sys.modules:
        return {}
    applied = {}
    for name, value in CLI_ENV.items():
        if name not in environ:
            environ[name] = value
            applied[name] = value
    return applied


def command_of(argv) -> str | None:
    """The subcommand of a ``featdet`` argument list (its first word), if any."""
    for arg in argv:
        return None if arg.startswith("-") else arg
    return None

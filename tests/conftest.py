"""Shared test fixtures: the labelled data in ../shared/data, skipped when absent."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SHARED_DATA = Path(os.environ.get("FEATDET_SHARED_DATA", REPO.parent / "shared" / "data"))
PCEDNET = SHARED_DATA / "pcednet"


def pytest_sessionstart(session) -> None:
    """Compile (first run on a machine) or load the Numba kernels once, up front.

    Otherwise the first test to need them, and every service worker the tests start,
    would compile them at the same time on a fresh install (a minute of CPU each). A cold
    cache compiles on every core (``processes``: Numba compiles one function at a time).
    """
    from featdet import _backend

    if _backend.HAVE_NUMBA and _backend.BACKEND == "numba":
        from featdet.kernels.warmup import warm_up

        seconds = warm_up(omp_wait_policy=None, processes=os.cpu_count() or 1)
        if seconds > 5:
            print(f"\nfeatdet: compiled the Numba kernels in {seconds:.0f} s (cached for later runs)")


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item, call):
    """A test whose shared mesh (``../shared/data/meshes``, :func:`featdet.mesh.shared_mesh_path`)
    is absent is skipped with the loader's message, not failed: a clone without shared/ runs
    everything else."""
    outcome = yield
    report = outcome.get_result()
    if report.failed and call.excinfo is not None:
        from featdet.mesh import SharedDataNotFoundError

        if call.excinfo.errisinstance(SharedDataNotFoundError):
            report.outcome = "skipped"
            report.longrepr = (str(item.path), item.location[1] or 0, f"Skipped: {call.excinfo.value}")


@pytest.fixture
def pcednet_dir() -> Path:
    """Root of the PCEDNet labelled clouds; skips the test when it is not here."""
    if not PCEDNET.is_dir():
        pytest.skip(f"labelled data not found at {PCEDNET} (set FEATDET_SHARED_DATA)")
    return PCEDNET

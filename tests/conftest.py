"""Shared test fixtures: the labelled data in ../shared/data, skipped when absent."""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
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
        from featdet.kernels.warmup import warm_processes, warm_up

        seconds = warm_up(omp_wait_policy=None, processes=warm_processes())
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


class Runs:
    """Detections that several tests of a module compare, each run once (the :func:`runs` fixture).

    :meth:`detect` is ``featdet.detect(points, params)``, tiled through the builtin ``map`` when
    ``params`` has ``tile_points``, kept by the cloud's name, the backend and the parameters as resolved (``{}`` and
    ``{"crease_faces": True}`` are one run). The tests only read what it returns (its arrays are read-only).
    """

    def __init__(self) -> None:
        self._done: dict[tuple[str, str], object] = {}

    def detect(self, cloud: str, points: np.ndarray, params: dict | None = None):
        """The detection of ``points`` (the cloud named ``cloud``) with ``params``; run on the first call."""
        import featdet
        from featdet import _backend
        from featdet.params import parse_params

        resolved = parse_params(params)
        key = (cloud, _backend.BACKEND, json.dumps(resolved.model_dump(), sort_keys=True, default=str))
        if key not in self._done:
            done = featdet.detect(points, params, map_tiles=map if resolved.tile_points else None)
            for value in vars(done).values():  # shared between tests: a test that writes into it fails loudly
                if isinstance(value, np.ndarray):
                    value.setflags(write=False)
            self._done[key] = done
        return self._done[key]


@pytest.fixture(scope="module")
def runs() -> Runs:
    """A module's :class:`Runs`: its detections are dropped with the module."""
    return Runs()


@pytest.fixture(scope="session")
def shared_runs() -> Runs:
    """The :class:`Runs` of clouds that tests of several modules compare (named alike in each)."""
    return Runs()


@pytest.fixture(scope="module")
def noisy_cube():
    """A 12 000-point cube with noise of half a mean spacing an axis (:func:`noise_support.noisy_cube`):
    (cube, noisy points). Noisy enough that the filtered faces keep some features (at 0.3 spacings
    face_edges_smooth's veto removes none)."""
    import noise_support

    return noise_support.noisy_cube(0.5)


@pytest.fixture(scope="module")
def mildly_noisy_cube():
    """The cube of :func:`noisy_cube` with noise of 0.3 mean spacings: (cube, noisy points)."""
    import noise_support

    return noise_support.noisy_cube(0.3)

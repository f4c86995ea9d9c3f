"""Loading the cached kernels (featdet.kernels._jit.KernelCache) gives the kernels Numba's own path gives."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from featdet import _backend

needs_numba = pytest.mark.skipif(not _backend.HAVE_NUMBA, reason="numba is not installed")


def _fresh(code: str, *args: str) -> list[str]:
    """The words a fresh interpreter prints running ``code`` (the Numba backend, this checkout)."""
    root = str(Path(__file__).resolve().parents[1])
    env = dict(os.environ, FEATDET_BACKEND="numba", PYTHONPATH=root + os.pathsep + os.environ.get("PYTHONPATH", ""))
    return subprocess.run([sys.executable, "-c", code, *args], env=env, capture_output=True, text=True, timeout=900,
                          check=True).stdout.split()


def _kernel_modules():
    import importlib
    import pkgutil

    import featdet.kernels

    return [importlib.import_module(f"featdet.kernels.{m.name}") for m in pkgutil.iter_modules(featdet.kernels.__path__)]


@needs_numba
def test_every_cached_kernel_loads_through_the_kernel_cache():
    from numba.core.dispatcher import Dispatcher

    from featdet.kernels._jit import KernelCache

    dispatchers = [(m.__name__, name, f) for m in _kernel_modules() for name, f in vars(m).items()
                   if isinstance(f, Dispatcher) and f.__module__ == m.__name__]
    assert len(dispatchers) > 50
    plain = [(m, name) for m, name, f in dispatchers if not isinstance(f._cache, KernelCache)]
    assert not plain, f"kernels decorated with numba.njit instead of featdet.kernels._jit.njit: {plain}"


# A fresh interpreter loads the cached kernels (lean or through Numba's full refresh),
# runs a detection and reports its digest and whether Numba's registries were imported.
LOAD_PROBE = """
import hashlib, sys
from featdet.kernels import _jit
_jit.LEAN_LOAD = sys.argv[1] == "lean"
import featdet
from featdet import synthetic
c = synthetic.cube(3000, seed=4)
d = featdet.detect(featdet.PointCloud.from_arrays(c.points), None)
h = hashlib.sha256()
for a in (d.feature, d.boundary, d.saliency, d.boundary_score):
    h.update(a.tobytes())
print(h.hexdigest(), "numba.np.arraymath" in sys.modules)
"""


@needs_numba
def test_lean_kernel_loading_gives_the_same_detection():
    from featdet.kernels.warmup import warm_up

    warm_up()  # every kernel on disk: the probes load them, none compiles
    lean, full = (_fresh(LOAD_PROBE, mode) for mode in ("lean", "full"))
    assert lean[0] == full[0]
    assert (lean[1], full[1]) == ("False", "True")  # the lean load imported none of Numba's registries


@needs_numba
def test_loading_every_kernel_imports_none_of_numbas_registries():
    # A kernel whose cached environment names a module of Numba's registries (a NumPy
    # method such as ndarray.any() compiles to one) would import it, and scipy.linalg
    # with it, back into every process that loads the kernel.
    from featdet.kernels.warmup import warm_up

    warm_up()  # every kernel on disk
    probe = ("import sys\nfrom featdet.kernels.warmup import warm_up\nwarm_up()\n"
             "print(*sorted(m for m in ('numba.np.arraymath', 'scipy.linalg') if m in sys.modules), 'end')")
    assert _fresh(probe) == ["end"]

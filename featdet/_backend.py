"""Which implementation the per-neighbourhood kernels run: compiled Numba or NumPy.

``BACKEND`` is ``"numba"`` (the compiled kernels of :mod:`featdet.kernels`) when
Numba is installed, else ``"numpy"`` (the reference path, plain NumPy/SciPy). The
environment variable ``FEATDET_BACKEND=numpy`` (or ``numba``) overrides the choice at
import; tests and callers may also assign ``featdet._backend.BACKEND`` at run time,
since every kernel looks it up per call.

Both backends give the same results (tests/test_kernels.py), up to round-off and to
ties (equal distances, equal costs, equal half values) that either may break its own
way.
"""

from __future__ import annotations

import gc
import importlib.util
import os
import warnings

ENV_VAR = "FEATDET_BACKEND"
CHOICES = ("numba", "numpy")

#: Whether Numba can be imported (checked without importing it).
HAVE_NUMBA = importlib.util.find_spec("numba") is not None


def _initial_backend() -> str:
    env = os.environ.get(ENV_VAR, "").strip().lower()
    if env in ("", "auto"):
        return "numba" if HAVE_NUMBA else "numpy"
    if env not in CHOICES:
        warnings.warn(f"{ENV_VAR}={env!r} is not one of {CHOICES}; using the default", stacklevel=2)
        return "numba" if HAVE_NUMBA else "numpy"
    if env == "numba" and not HAVE_NUMBA:
        warnings.warn(f"{ENV_VAR}=numba but Numba is not installed; using numpy", stacklevel=2)
        return "numpy"
    return env


#: The active backend, ``"numba"`` or ``"numpy"``.
BACKEND = _initial_backend()


def use_numba() -> bool:
    """True when the compiled kernels should run (and can be imported)."""
    global BACKEND
    if BACKEND != "numba":
        return False
    if not _IMPORTED:
        # Numba's import creates ~10^5 objects that live as long as the process: no
        # cyclic collection while it runs (they are never garbage; ~0.03 CPU-s of
        # gen-0/1 passes), and the permanent generation afterwards, so that no later
        # full collection walks them.
        collecting = gc.isenabled()
        gc.disable()
        try:
            from .kernels import grid  # noqa: F401  (imports numba once; every kernel module uses it)
            gc.freeze()
        except Exception as exc:  # pragma: no cover - a broken Numba installation
            warnings.warn(f"Numba kernels unavailable ({exc}); falling back to numpy", stacklevel=2)
            BACKEND = "numpy"
            return False
        finally:
            if collecting:
                gc.enable()
        _IMPORTED.append(True)
    return True


_IMPORTED: list = []


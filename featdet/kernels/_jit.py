"""Numba options and the ``njit`` decorator shared by every kernel module (imports nothing of featdet).

:func:`njit` is ``numba.njit`` whose on-disk cache (``cache=True``) is a
:class:`KernelCache`: it loads a cached kernel without refreshing Numba's whole CPU
target context first (see the class).
"""

from __future__ import annotations

from numba import njit as _numba_njit
from numba.core.caching import FunctionCache
from numba.core.runtime import rtsys

# Compiled code is cached on disk beside each module: a process loads it, not compiles.
_JIT = dict(cache=True, nogil=True)
_PJIT = dict(cache=True, nogil=True, parallel=True)

# Fast-math flags of the vectorised scans: reassociation lets LLVM use SIMD sums;
# no "nnan"/"ninf", so comparisons with NaN keep their meaning.
_FM = {"reassoc", "contract", "nsz"}

#: Whether :class:`KernelCache` loads without the full refresh (False: Numba's own path;
#: tests compare both).
LEAN_LOAD = True

# The private parts of numba.core.caching.Cache this relies on (else: Numba's own path).
_HAS_LOAD_PARTS = all(hasattr(FunctionCache, name)
                      for name in ("_load_overload", "_guard_against_spurious_io_errors"))


class KernelCache(FunctionCache):
    """Numba's on-disk cache of one kernel, loaded without refreshing the whole target context.

    ``FunctionCache.load_overload`` first refreshes the CPU target context, which
    imports every typing and lowering registry of Numba (~70 modules; one of them,
    ``numba.np.arraymath``, imports ``scipy.linalg`` for its BLAS check): ~0.3 CPU-s,
    once per process, before the first cached kernel runs. Rebuilding a cached
    kernel needs none of them, only Numba's runtime (NRT, for the arrays it
    allocates), which this initialises instead. A cache miss compiles as before, and
    every compilation refreshes the context itself (``numba.core.compiler.CompilerBase``),
    so nothing compiled ever sees a partial context.
    """

    def load_overload(self, sig, target_context):
        if not (LEAN_LOAD and _HAS_LOAD_PARTS):
            return super().load_overload(sig, target_context)
        rtsys.initialize(target_context)
        with self._guard_against_spurious_io_errors():
            return self._load_overload(sig, target_context)
        return None  # the guard swallowed a spurious I/O error: compile instead


def njit(**options):
    """``numba.njit(**options)``; with ``cache=True`` the cache is a :class:`KernelCache`."""
    cache = options.pop("cache", False)

    def decorate(func):
        dispatcher = _numba_njit(**options)(func)
        if cache:
            # What Dispatcher.enable_caching() does, with the class above.
            dispatcher._cache = KernelCache(dispatcher.py_func)
        return dispatcher

    return decorate

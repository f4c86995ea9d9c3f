"""Numba options shared by every kernel module (imports nothing of featdet)."""

from __future__ import annotations

# Compiled code is cached on disk beside each module: a process loads it, not compiles.
_JIT = dict(cache=True, nogil=True)
_PJIT = dict(cache=True, nogil=True, parallel=True)

# Fast-math flags of the vectorised scans: reassociation lets LLVM use SIMD sums;
# no "nnan"/"ninf", so comparisons with NaN keep their meaning.
_FM = {"reassoc", "contract", "nsz"}

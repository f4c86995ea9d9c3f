"""Exceptions raised by featdet.

Every error a user can cause is a subclass of :class:`FeatdetError` (and of
``ValueError``), so callers (the CLI, the service) can turn it into a precise
message without catching programming errors by accident.
"""

from __future__ import annotations


class FeatdetError(ValueError):
    """Base class of all user-facing featdet errors."""


class CloudFormatError(FeatdetError):
    """The input is not a point cloud featdet can read (bad file, bad values)."""


class ParameterError(FeatdetError):
    """A detection parameter is unknown or out of its allowed range.

    Attributes
    ----------
    parameter : str or None
        Name of the offending parameter (``None`` for whole-object errors).
    """

    def __init__(self, message: str, parameter: str | None = None):
        super().__init__(message)
        self.parameter = parameter


class CloudTooSmallError(FeatdetError):
    """The cloud has fewer points than the method needs."""


class TileMemoryError(FeatdetError, MemoryError):
    """A tile needs more memory than any cluster worker has room for (tiled detection on
    Dask, :func:`featdet.tiling.dask_map`): smaller tiles or larger workers."""

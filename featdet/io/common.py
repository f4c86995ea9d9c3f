"""What every reader shares: the checked :class:`~featdet.cloud.PointCloud` it returns
(:func:`_build_cloud`, :func:`_checked`), property names, limits, the fast text tokenizer (text and
ASCII PLY bodies) and the atomic writes.
"""

from __future__ import annotations

import os
import re
import stat
import tempfile
import warnings
from dataclasses import dataclass
from typing import BinaryIO, Callable

import numpy as np

from ..cloud import PointCloud
from ..errors import CloudFormatError


#: Largest coordinate (or normal component) magnitude accepted: squares and sums of
#: squares of differences stay finite far beyond it.
MAX_COORDINATE = 1e100


# A number as the text readers accept it (used to tell a header from data and to
# point at the bad token when parsing fails).
_NUMBER = re.compile(
    rb"[+-]?(?:(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?|nan|inf|infinity)", re.IGNORECASE
)


@dataclass(frozen=True)
class CloudInfo:
    """What a cloud file's header declares.

    ``points`` is the declared number of points; ``data_bytes`` the bytes a reader
    will hold while reading (the file's data, or an NPZ's uncompressed arrays).
    """

    points: int
    data_bytes: int


def _check_max_points(n: int, max_points: int | None) -> None:
    if max_points is not None and n > max_points:
        raise CloudFormatError(f"cloud has {n} points, more than the limit of {max_points}")


def _check_name(name: str) -> str:
    # PLY names are whitespace-free ASCII words; checking at read time means every
    # cloud we return can be written back.
    if not name or not name.isascii() or not name.isprintable() or any(c.isspace() for c in name):
        raise CloudFormatError(
            f"property name {name!r} is not valid; names must be printable ASCII without spaces"
        )
    return name


def _build_cloud(
    props: dict[str, np.ndarray],
    source_format: str,
    lines: np.ndarray | None = None,
    owned: bool = False,
) -> PointCloud:
    """Assemble a checked :class:`PointCloud` from per-point properties.

    Parameters
    ----------
    props : dict of str to ndarray, shape (N,)
        Every property in input order; must hold ``x``, ``y`` and ``z``.
    source_format : str
        Stored as ``PointCloud.source_format``.
    lines : ndarray of int, shape (N,), optional
        1-based file line of each point, quoted in error messages.
    owned : bool
        The arrays are the reader's own and writable (e.g. fields of the record array
        ``np.fromfile`` returned): kept as they are when native-endian, not copied
        (memory: at 10M points each float64 column copy is 80 MB of fresh pages).
    """
    for axis in "xyz":
        if axis not in props:
            raise CloudFormatError(f"vertex element has no {axis!r} property")
    # Owned, writable, native-endian copies (inputs may be read-only file buffers).
    props = {k: v if owned and v.dtype.isnative and v.flags.writeable
             else np.array(v, dtype=v.dtype.newbyteorder("="), order="C") for k, v in props.items()}
    n = props["x"].shape[0]
    points = np.empty((n, 3), dtype=np.float64)
    for i, axis in enumerate("xyz"):
        points[:, i] = props[axis]
    normals = None
    if all(k in props for k in ("nx", "ny", "nz")):
        normals = np.empty((n, 3), dtype=np.float64)
        for i, name in enumerate(("nx", "ny", "nz")):
            normals[:, i] = props[name]
    return _checked(PointCloud(points, normals, props, source_format), lines)


def _checked(cloud: PointCloud, lines: np.ndarray | None = None) -> PointCloud:
    """``cloud`` if it has points and its coordinates (and normals) are finite and in range;
    ``lines`` (1-based file line of each point) are quoted in the messages."""
    if len(cloud) == 0:
        raise CloudFormatError("the cloud has no points")
    _check_finite(cloud.points, "coordinates", lines)
    if cloud.normals is not None:
        _check_finite(cloud.normals, "normals", lines)
    return cloud


def _check_finite(values: np.ndarray, what: str, lines: np.ndarray | None) -> None:
    if values.size and -MAX_COORDINATE <= values.min() and values.max() <= MAX_COORDINATE:
        return  # every value finite and in range (NaN fails both): two reductions, no temporaries
    bad = ~np.isfinite(values).all(axis=1)
    if bad.any():
        first = int(np.argmax(bad))
        where = f"point {first}" + (f", line {int(lines[first])}" if lines is not None else "")
        raise CloudFormatError(f"{what} contain NaN or infinite values (first at {where})")
    # Finite but so large that distances between points overflow to inf (a flipped
    # exponent bit gives 9e307): neighbour searches would then return no neighbours.
    bad = (np.abs(values) > MAX_COORDINATE).any(axis=1)
    if bad.any():
        first = int(np.argmax(bad))
        where = f"point {first}" + (f", line {int(lines[first])}" if lines is not None else "")
        value = float(values[first][np.argmax(np.abs(values[first]))])
        raise CloudFormatError(
            f"{what} contain values too large to compute with ({value:g} at {where}); "
            f"at most {MAX_COORDINATE:g} in magnitude"
        )


@dataclass
class _Lines:
    """Token layout of a text buffer, computed without a Python loop.

    Attributes
    ----------
    starts, ends : ndarray of int64, shape (L,)
        Byte offsets of each line (``ends`` excludes the newline).
    tokens : ndarray of int64, shape (L,)
        Number of whitespace-separated tokens on each line.
    """

    starts: np.ndarray
    ends: np.ndarray
    tokens: np.ndarray

    @classmethod
    def of(cls, buf: bytes) -> "_Lines":
        a = np.frombuffer(buf, dtype=np.uint8)
        # Control bytes count as separators too; numbers next to them then fail to
        # parse and are reported, rather than being glued to their neighbours.
        space = a <= 32
        first = ~space
        first[1:] &= space[:-1]  # a token starts where non-space follows space
        token_starts = np.flatnonzero(first)
        newlines = np.flatnonzero(a == 10)
        starts = np.concatenate(([0], newlines + 1))
        ends = np.concatenate((newlines, [a.size]))
        # Tokens before each line end, differenced: tokens per line.
        before_end = np.searchsorted(token_starts, ends)
        tokens = np.diff(np.concatenate(([0], before_end)))
        return cls(starts, ends, tokens)

    def text(self, buf: bytes, line: int) -> bytes:
        return buf[self.starts[line]:self.ends[line]]


def _parse_numbers(
    buf: bytes, lines: _Lines, rows: np.ndarray, width: int, line_offset: int = 0
) -> np.ndarray:
    """Parse ``rows`` (line indices, each with ``width`` tokens) into a float64 (R, width) array.

    Lines between the first and last row must be blank. ``line_offset`` is added
    to line numbers in messages.
    """
    chunk = buf[lines.starts[rows[0]]:lines.ends[rows[-1]]]
    values = None
    try:
        with warnings.catch_warnings():
            # Older numpy only warns when parsing stops early; make that an error.
            warnings.simplefilter("error", DeprecationWarning)
            values = np.fromstring(chunk, dtype=np.float64, sep=" ")
    except (ValueError, DeprecationWarning):
        pass
    if values is None or values.size != rows.size * width:
        _raise_bad_token(buf, lines, rows, line_offset)
    return values.reshape(rows.size, width)


def _raise_bad_token(buf: bytes, lines: _Lines, rows: np.ndarray, line_offset: int) -> None:
    # Error path only: find the first token that is not a number, for the message.
    for row in rows:
        for col, token in enumerate(lines.text(buf, int(row)).split(), start=1):
            if not _NUMBER.fullmatch(token):
                shown = token[:20].decode("latin-1")
                raise CloudFormatError(
                    f"line {int(row) + 1 + line_offset}, column {col}: {shown!r} is not a number"
                )
    raise CloudFormatError("cannot parse the numbers in the file")


def _positional_names(width: int) -> list[str]:
    names = ["x", "y", "z"]
    if width >= 6:
        names += ["nx", "ny", "nz"]
    if width in (4, 7):
        names.append("label")
    return names


def _atomic_write(path: str | os.PathLike, write: Callable[[BinaryIO], None]) -> None:
    """Write via ``write(file)`` into a temporary file next to ``path``, then rename it over ``path``."""
    path = os.fspath(path)
    directory = os.path.dirname(os.path.abspath(path))
    try:
        mode = stat.S_IMODE(os.stat(path).st_mode)  # replacing: keep the permissions
    except OSError:
        mode = 0o666 & ~_umask()
    fd, tmp = tempfile.mkstemp(prefix="." + os.path.basename(path) + ".", suffix=".tmp", dir=directory)
    try:
        with os.fdopen(fd, "wb") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, mode)  # mkstemp creates 0600
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise


def _umask() -> int:
    # Read without changing it where possible (os.umask() sets it, racing other threads).
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError, IndexError):
        pass
    mask = os.umask(0o022)
    os.umask(mask)
    return mask

"""What an uploaded cloud's header declares, checked before the job is queued.

``declared_points(path, ext)`` reads only the header of a PLY, NPY or NPZ file (at
most 64 KiB, plus the zip directory of an NPZ) and returns the number of points it
declares, after the checks that need nothing but the header and the file size: the
format is valid, the vertex element has scalar x y z, and the declared counts fit
in the file (a header claiming 10^12 vertices costs nothing).  Text formats (.xyz,
.txt, .csv) have no header count: ``None``, and the worker's reader tells.

The checks are the readers' own (``featdet.io``'s header parsers), so an upload the
API accepts here fails in the worker only for what is in the body (bad numbers,
NaN coordinates, ...).  Raises :class:`featdet.errors.CloudFormatError` with the
reader's message.
"""

from __future__ import annotations

import zipfile
from dataclasses import dataclass
from pathlib import Path

from featdet import io as fio
from featdet.errors import CloudFormatError

TEXT_FORMATS = ("xyz", "txt", "csv")


@dataclass(frozen=True)
class Declared:
    """What a header declares: the number of points, and the bytes the reader will
    hold while reading (the file's data, or an NPZ's uncompressed arrays)."""

    points: int
    data_bytes: int


def declared_points(path: Path, ext: str) -> Declared | None:
    """What the header of ``path`` (format ``ext``) declares; None for text formats."""
    ext = ext.lower().lstrip(".")
    if ext in TEXT_FORMATS:
        return None
    size = path.stat().st_size
    if size == 0:
        raise CloudFormatError("empty file")
    try:
        with open(path, "rb") as f:
            if ext == "ply":
                return _ply(f, size)
            if ext == "npy":
                return _npy(f, size)
            if ext == "npz":
                return _npz(f)
    except CloudFormatError:
        raise
    except Exception as exc:  # what a malformed header makes numpy / zipfile raise
        raise CloudFormatError(f"cannot parse the {ext.upper()} file: {exc}") from exc
    raise CloudFormatError(f"unsupported format '.{ext}'")


def _ply(f, size: int) -> Declared:
    header = fio._parse_ply_header(f.read(fio.PLY_HEADER_LIMIT + 1), size)
    vertex = fio._vertex_element(header)
    # The same minimum-size bound as featdet.io._read_ply, before any allocation.
    available = size - header.data_offset
    needed = sum(e.count * e.min_size(header.ascii) for e in header.elements)
    if header.ascii:
        needed = max(needed - 1, 0)
    if needed > available:
        raise CloudFormatError(
            f"PLY header declares {fio._describe_counts(header.elements)} but the file holds only "
            f"{available} bytes of data (expected at least {needed})"
        )
    return Declared(int(vertex.count), int(available))


def _npy(f, size: int) -> Declared:
    header = fio._npy_header(f, "NPY array")
    room = max(size - header.offset, 0)
    if header.nbytes > room:
        raise CloudFormatError(
            f"NPY array declares shape {header.shape} ({header.nbytes} bytes) but holds only "
            f"{room} bytes of data"
        )
    structured = header.dtype.names is not None
    if structured:
        if len(header.shape) != 1:
            raise CloudFormatError(f"structured NPY array has shape {header.shape}; expected (N,)")
        for axis in "xyz":
            if axis not in header.dtype.names:
                raise CloudFormatError(f"structured NPY array has no {axis!r} field")
    elif len(header.shape) != 2 or header.shape[1] not in (3, 4, 6, 7) or header.dtype.kind not in "iuf":
        raise CloudFormatError(
            f"NPY array has shape {header.shape} and dtype {header.dtype}; expected a numeric "
            "(N, 3), (N, 4), (N, 6) or (N, 7) array (x y z [nx ny nz] [label]) or a "
            "structured array with fields x, y, z"
        )
    return Declared(int(header.shape[0]), int(header.nbytes))


def _npz(f) -> Declared:
    try:
        archive = zipfile.ZipFile(f)
    except (zipfile.BadZipFile, OSError, ValueError) as exc:
        raise CloudFormatError(f"not an NPZ file: {exc}") from exc
    with archive:
        members = {i.filename[:-4]: i for i in archive.infolist() if i.filename.endswith(".npy")}
        if "points" not in members:
            keys = ", ".join(members) or "none"
            raise CloudFormatError(f"NPZ file has no 'points' array (arrays: {keys})")
        info = members["points"]
        with archive.open(info) as member:
            header = fio._npy_header(member, "NPZ array 'points'")
        if len(header.shape) != 2 or header.shape[1] != 3 or header.dtype.kind not in "iuf":
            raise CloudFormatError(
                f"NPZ array 'points' has shape {header.shape} and dtype {header.dtype}; "
                "expected a numeric (N, 3) array"
            )
        room = max(info.file_size - header.offset, 0)
        if header.nbytes > room:
            raise CloudFormatError(
                f"NPZ array 'points' declares shape {header.shape} ({header.nbytes} bytes) but "
                f"holds only {room} bytes of data"
            )
        # Every (N,) member is read too: count their uncompressed sizes (a zip bomb of
        # highly compressible members must not pass as a small upload).
        total = sum(i.file_size for i in members.values())
        return Declared(int(header.shape[0]), int(total))

"""XYZ, TXT and CSV: whitespace- or comma-separated columns, with an optional header line.

Parsed with NumPy over the whole buffer (no Python loop per line); the token layout (:class:`~featdet.io.common._Lines`) gives
line and column numbers for every message.
"""

from __future__ import annotations

import re
from typing import BinaryIO

import numpy as np

from ..cloud import PointCloud
from ..errors import CloudFormatError
from .common import _Lines, _NUMBER, _build_cloud, _check_max_points, _check_name, _parse_numbers, _positional_names


def _read_text(buf: bytes, fmt: str, max_points: int | None) -> PointCloud:
    """Read ``x y z [nx ny nz] [label]`` columns, or columns named by a header line."""
    blank = not buf.strip()
    if buf.startswith(b"\xef\xbb\xbf"):  # UTF-8 byte order mark (spreadsheet exports)
        buf = b"   " + buf[3:]  # blanks keep every byte offset
    if b"#" in buf:
        buf = re.sub(rb"#[^\n]*", b"", buf)  # comments; newlines stay, so do line numbers
    spaced = buf.replace(b",", b" ") if b"," in buf else buf
    lines = _Lines.of(spaced)
    if spaced is not buf:
        _check_commas(buf, lines)
    buf = spaced
    nonblank = np.flatnonzero(lines.tokens)
    if nonblank.size == 0:
        raise CloudFormatError("empty file" if blank else "the file holds no data lines")
    names, header_line = _text_header(buf, lines, int(nonblank[0]))
    rows = nonblank[1:] if names is not None else nonblank
    if rows.size == 0:
        raise CloudFormatError("the file holds no data lines, only a header")
    width = _check_columns(lines, rows, names, header_line)
    if names is None:
        names = _positional_names(width)
    _check_max_points(rows.size, max_points)
    values = _parse_numbers(buf, lines, rows, width)
    props: dict[str, np.ndarray] = {}
    for j, name in enumerate(names):
        column = values[:, j]
        if name not in ("x", "y", "z", "nx", "ny", "nz"):
            column = _maybe_int32(column)
        props[name] = np.ascontiguousarray(column)
    return _build_cloud(props, fmt, lines=rows + 1)


def _check_commas(buf: bytes, lines: _Lines) -> None:
    # In CSV mode every value but the last on a line is followed by one comma.
    a = np.frombuffer(buf, dtype=np.uint8)
    commas_before_end = np.searchsorted(np.flatnonzero(a == 44), lines.ends)
    commas = np.diff(np.concatenate(([0], commas_before_end)))
    bad = (lines.tokens > 0) & (commas != lines.tokens - 1)
    if bad.any():
        i = int(np.argmax(bad))
        raise CloudFormatError(
            f"line {i + 1} has {lines.tokens[i]} values but {commas[i]} commas (empty field?)"
        )


def _text_header(buf: bytes, lines: _Lines, first: int) -> tuple[list[str] | None, int]:
    """Return the column names if line ``first`` is a header (no token is a number), else None."""
    tokens = lines.text(buf, first).split()
    if any(_NUMBER.fullmatch(t) for t in tokens):
        return None, first  # data (a bad token on it is reported by the parser)
    if tokens[0].startswith(b"//"):  # CloudCompare writes "//X,Y,Z,..."
        tokens[0] = tokens[0][2:]
        tokens = [t for t in tokens if t]
    names = []
    for token in tokens:
        name = token.decode("utf-8", errors="replace")
        low = name.lower()
        names.append(_check_name(low if low in ("x", "y", "z", "nx", "ny", "nz") else name))
    where = f"header on line {first + 1}"
    for i, name in enumerate(names):
        if name in names[:i]:
            raise CloudFormatError(f"{where} names column {name!r} twice")
    for axis in "xyz":
        if axis not in names:
            hint = " (separate columns with spaces, tabs or commas)" if len(names) == 1 else ""
            raise CloudFormatError(f"{where} has no {axis!r} column{hint}")
    return names, first


def _check_columns(lines: _Lines, rows: np.ndarray, names: list[str] | None, header_line: int) -> int:
    counts = lines.tokens[rows]
    if names is not None:
        width = len(names)
        expected = f"{width} (from the header on line {header_line + 1})"
    else:
        width = int(counts[0])
        if not 3 <= width <= 7:
            raise CloudFormatError(f"line {rows[0] + 1} has {width} columns, expected 3 to 7")
        if width == 5:
            raise CloudFormatError(
                f"line {rows[0] + 1} has 5 columns; without a header line the columns must be "
                "x y z [nx ny nz] [label] (3, 4, 6 or 7 columns)"
            )
        expected = f"{width} as on line {rows[0] + 1}"
    bad = counts != width
    if bad.any():
        i = int(np.argmax(bad))
        raise CloudFormatError(f"line {rows[i] + 1} has {counts[i]} columns, expected {expected}")
    return width


def _maybe_int32(column: np.ndarray) -> np.ndarray:
    """Integer-valued text columns (labels, classes) become int32; others stay float64."""
    info = np.iinfo(np.int32)
    with np.errstate(invalid="ignore"):
        if np.all((column == np.round(column)) & (column >= info.min) & (column <= info.max)):
            return column.astype(np.int32)
    return column


def read(f: BinaryIO, size: int, fmt: str, max_points: int | None) -> PointCloud:
    """The cloud in the text file ``f`` (``fmt``: xyz, txt or csv; the front's reader signature)."""
    return _read_text(f.read(), fmt, max_points)

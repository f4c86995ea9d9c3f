"""Reading and writing point clouds.

Readers turn a file into a :class:`~featdet.cloud.PointCloud`; every problem with
the input raises :class:`~featdet.errors.CloudFormatError` with one precise
message (the original exception, if any, is chained as ``__cause__``).

Supported inputs (by extension, or the ``format`` argument of :func:`read_cloud`):

``.ply``
    ASCII, binary little endian and binary big endian. The ``vertex`` element must
    have scalar ``x y z``; ``nx ny nz`` become the normals; every scalar vertex
    property is kept with its dtype (list properties are skipped). The header is
    parsed here and the vertex data read with NumPy; plyfile is only used when
    variable-length rows come before or inside the vertex element.
``.xyz``, ``.txt``, ``.csv``
    Whitespace- or comma-separated columns ``x y z [nx ny nz] [label]``, or any
    columns named by a header line such as ``x,y,z,nx,ny,nz,label`` (CloudCompare's
    ``//X,Y,Z`` form too). ``#`` starts a comment.
``.npy``
    A numeric array of shape (N, 3), (N, 4), (N, 6) or (N, 7) with the columns
    above, or a structured array of shape (N,) with named fields.
``.npz``
    ``points`` (N, 3) required, ``normals`` (N, 3) optional; every other (N,)
    numeric array becomes a property (other arrays are ignored).

Security: sizes declared by a file (PLY element counts, NPY shapes) are checked
against the file size and ``max_points`` *before* anything is allocated, so a
small file claiming 10^12 points is refused at once. :func:`inspect_cloud` runs
just those header checks (the readers' own) and tells the declared point count,
e.g. for a server deciding whether to queue an upload.

Writers (:func:`write_cloud_ply`, :func:`write_result_ply`) write binary
little-endian PLY atomically: to a temporary file in the target directory,
then renamed over the target.
"""

from __future__ import annotations

import os
import re
import stat
import tempfile
import warnings
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import BinaryIO, Callable

import numpy as np
import numpy.lib.format as npy_format

from .cloud import PointCloud
from .errors import CloudFormatError

__all__ = [
    "SUPPORTED_FORMATS",
    "CloudInfo",
    "detect_format",
    "inspect_cloud",
    "read_cloud",
    "write_cloud_ply",
    "write_result_ply",
    "LABEL_COLORS",
]

#: File extensions :func:`read_cloud` understands.
SUPPORTED_FORMATS: tuple[str, ...] = (".ply", ".xyz", ".txt", ".csv", ".npy", ".npz")

#: RGB written by :func:`write_result_ply` for labels 0 (non-feature), 1 (feature), 2 (boundary).
LABEL_COLORS = np.array([[200, 200, 200], [220, 30, 30], [30, 90, 230]], dtype=np.uint8)

#: Largest coordinate (or normal component) magnitude accepted: squares and sums of
#: squares of differences stay finite far beyond it.
MAX_COORDINATE = 1e100

#: The PLY header must end within this many bytes (real headers are < 1 KiB).
PLY_HEADER_LIMIT = 64 * 1024

_TEXT_FORMATS = ("xyz", "txt", "csv")

# PLY type names (both spellings) -> numpy type code, without byte order.
_PLY_TYPES: dict[str, str] = {
    "char": "i1", "int8": "i1",
    "uchar": "u1", "uint8": "u1",
    "short": "i2", "int16": "i2",
    "ushort": "u2", "uint16": "u2",
    "int": "i4", "int32": "i4",
    "uint": "u4", "uint32": "u4",
    "float": "f4", "float32": "f4",
    "double": "f8", "float64": "f8",
}
# numpy type code -> the PLY name writers use.
_PLY_NAMES = {"i1": "char", "u1": "uchar", "i2": "short", "u2": "ushort",
              "i4": "int", "u4": "uint", "f4": "float", "f8": "double"}
_PLY_FORMATS = {"ascii": "=", "binary_little_endian": "<", "binary_big_endian": ">"}

# A number as the text readers accept it (used to tell a header from data and to
# point at the bad token when parsing fails).
_NUMBER = re.compile(
    rb"[+-]?(?:(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?|nan|inf|infinity)", re.IGNORECASE
)


# --------------------------------------------------------------------------- formats


def detect_format(path: str | os.PathLike) -> str:
    """Return the format of ``path``: ``"ply"``, ``"xyz"``, ``"txt"``, ``"csv"``, ``"npy"`` or ``"npz"``.

    The extension decides (case-insensitive). A file without an extension is
    recognised by its magic bytes (PLY, NPY or NPZ); text files need an extension.

    Raises
    ------
    CloudFormatError
        Unsupported extension, or no extension and no recognisable magic.
    """
    suffix = Path(path).suffix.lower()
    if suffix:
        return _normalise_format(suffix)
    try:
        with open(path, "rb") as f:
            magic = f.read(6)
    except OSError as exc:
        raise CloudFormatError(f"cannot read the file: {exc.strerror or exc}") from exc
    if magic[:3] == b"ply" and magic[3:4] in (b"\n", b"\r"):
        return "ply"
    if magic == b"\x93NUMPY":
        return "npy"
    if magic[:4] == b"PK\x03\x04":
        return "npz"
    raise CloudFormatError(
        f"cannot tell the format of a file without an extension; supported: {_supported()}"
    )


def _supported() -> str:
    return ", ".join(SUPPORTED_FORMATS)


def _normalise_format(fmt: str) -> str:
    ext = "." + fmt.lower().lstrip(".")
    if ext not in SUPPORTED_FORMATS:
        raise CloudFormatError(f"unsupported format {ext!r}; supported: {_supported()}")
    return ext[1:]


# --------------------------------------------------------------------------- reading


def read_cloud(
    path: str | os.PathLike,
    format: str | None = None,
    *,
    max_points: int | None = None,
) -> PointCloud:
    """Read a point cloud file.

    Parameters
    ----------
    path : str or path-like
        The file to read.
    format : str, optional
        ``"ply"``, ``"xyz"``, ``"txt"``, ``"csv"``, ``"npy"`` or ``"npz"`` (a
        leading dot is allowed); by default :func:`detect_format` decides.
    max_points : int, optional
        Refuse clouds with more points than this, before reading their data.

    Returns
    -------
    PointCloud
        ``points`` float64 (N, 3) C-contiguous and finite; ``normals`` float64
        (N, 3) when the file has ``nx ny nz``, else None; ``properties`` every
        per-point property in input order with its dtype (native byte order).

    Raises
    ------
    CloudFormatError
        The file cannot be read, is not a valid cloud, or is over ``max_points``.
    """
    if max_points is not None and (isinstance(max_points, bool) or int(max_points) < 1):
        raise ValueError(f"max_points must be a positive integer or None, got {max_points!r}")
    fmt = _normalise_format(format) if format is not None else detect_format(path)

    def read(f: BinaryIO, size: int) -> PointCloud:
        if fmt == "ply":
            return _read_ply(f, size, max_points)
        if fmt == "npy":
            return _read_npy(f, size, max_points)
        if fmt == "npz":
            return _read_npz(f, max_points)
        return _read_text(f.read(), fmt, max_points)

    return _with_file(path, fmt, read)


@dataclass(frozen=True)
class CloudInfo:
    """What a cloud file's header declares.

    ``points`` is the declared number of points; ``data_bytes`` the bytes a reader
    will hold while reading (the file's data, or an NPZ's uncompressed arrays).
    """

    points: int
    data_bytes: int


def inspect_cloud(path: str | os.PathLike, format: str | None = None) -> CloudInfo | None:
    """The point count a cloud file declares, from its header alone.

    Runs the checks of :func:`read_cloud` that need nothing but the header and the
    file size (a valid format; a vertex element with scalar x y z; declared counts
    the file can hold), reading at most the header (64 KiB) and an NPZ's zip
    directory, so a header claiming 10^12 points costs nothing. A file that passes
    can still fail :func:`read_cloud` for what is in its body (bad numbers, NaN).

    Parameters
    ----------
    path : str or path-like
    format : str, optional
        As for :func:`read_cloud`.

    Returns
    -------
    CloudInfo or None
        None for text formats (``.xyz``, ``.txt``, ``.csv``), which declare no count.

    Raises
    ------
    CloudFormatError
        The header is invalid or declares more than the file holds.
    """
    fmt = _normalise_format(format) if format is not None else detect_format(path)
    if fmt in _TEXT_FORMATS:
        return None

    def inspect(f: BinaryIO, size: int) -> CloudInfo:
        if fmt == "ply":
            _, vertex, available = _ply_header_checked(f, size)
            return CloudInfo(int(vertex.count), int(available))
        if fmt == "npy":
            header = _npy_header(f, "NPY array")
            _npy_fits(header, size, "NPY array")
            _check_npy_layout(header.shape, header.dtype)
            return CloudInfo(int(header.shape[0]), int(header.nbytes))
        with _npz_archive(f) as archive:
            members = _npz_members(archive)
            info = members["points"]
            with archive.open(info) as member:
                header = _npy_header(member, "NPZ array 'points'")
            _check_npz_points(header)
            _npy_fits(header, info.file_size, "NPZ array 'points'")
            # Every (N,) member is read too: count their uncompressed sizes (a zip bomb
            # of highly compressible members must not pass as a small upload).
            return CloudInfo(int(header.shape[0]), int(sum(i.file_size for i in members.values())))

    return _with_file(path, fmt, inspect)


def _with_file(path: str | os.PathLike, fmt: str, task: Callable[[BinaryIO, int], object]):
    """``task(file, size)`` on ``path`` opened for reading, every failure a CloudFormatError."""
    try:
        size = os.path.getsize(path)
        if size == 0:
            raise CloudFormatError("empty file")
        with open(path, "rb") as f:
            return task(f, size)
    except CloudFormatError:
        raise
    except OSError as exc:
        raise CloudFormatError(f"cannot read the file: {exc.strerror or exc}") from exc
    except MemoryError as exc:
        raise CloudFormatError("not enough memory to read the cloud") from exc
    except Exception as exc:  # anything a malformed file makes numpy/zipfile raise
        raise CloudFormatError(f"cannot parse the {fmt.upper()} file: {exc}") from exc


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
    """
    for axis in "xyz":
        if axis not in props:
            raise CloudFormatError(f"vertex element has no {axis!r} property")
    # Owned, writable, native-endian copies (inputs may be read-only file buffers).
    props = {k: np.array(v, dtype=v.dtype.newbyteorder("="), order="C") for k, v in props.items()}
    n = props["x"].shape[0]
    if n == 0:
        raise CloudFormatError("the cloud has no points")
    points = np.empty((n, 3), dtype=np.float64)
    for i, axis in enumerate("xyz"):
        points[:, i] = props[axis]
    _check_finite(points, "coordinates", lines)
    normals = None
    if all(k in props for k in ("nx", "ny", "nz")):
        normals = np.empty((n, 3), dtype=np.float64)
        for i, name in enumerate(("nx", "ny", "nz")):
            normals[:, i] = props[name]
        _check_finite(normals, "normals", lines)
    return PointCloud(points, normals, props, source_format)


def _check_finite(values: np.ndarray, what: str, lines: np.ndarray | None) -> None:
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


# --------------------------------------------------------------------------- text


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


def _positional_names(width: int) -> list[str]:
    names = ["x", "y", "z"]
    if width >= 6:
        names += ["nx", "ny", "nz"]
    if width in (4, 7):
        names.append("label")
    return names


def _maybe_int32(column: np.ndarray) -> np.ndarray:
    """Integer-valued text columns (labels, classes) become int32; others stay float64."""
    info = np.iinfo(np.int32)
    with np.errstate(invalid="ignore"):
        if np.all((column == np.round(column)) & (column >= info.min) & (column <= info.max)):
            return column.astype(np.int32)
    return column


# --------------------------------------------------------------------------- PLY


@dataclass
class _PlyProperty:
    name: str
    code: str  # numpy type code of the values, e.g. "f4"
    count_code: str | None = None  # type code of a list's length; None for scalars

    def min_size(self, ascii: bool) -> int:
        """Fewest bytes one value of this property can take (a list: its length alone)."""
        if ascii:
            return 2  # one digit and a separator
        return int(np.dtype(self.count_code or self.code).itemsize)


@dataclass
class _PlyElement:
    name: str
    count: int
    properties: list[_PlyProperty]

    @property
    def has_lists(self) -> bool:
        return any(p.count_code is not None for p in self.properties)

    def min_size(self, ascii: bool) -> int:
        return sum(p.min_size(ascii) for p in self.properties)

    def dtype(self, byte_order: str) -> np.dtype:
        return np.dtype([(p.name, byte_order + p.code) for p in self.properties])


@dataclass
class _PlyHeader:
    format: str
    elements: list[_PlyElement]
    data_offset: int  # byte offset of the body
    lines: int  # number of header lines (for line numbers in ASCII bodies)

    @property
    def ascii(self) -> bool:
        return self.format == "ascii"


def _parse_ply_header(head: bytes, file_size: int) -> _PlyHeader:
    """Parse a PLY header from the first bytes of a file, without touching the body.

    Parameters
    ----------
    head : bytes
        At least the first ``PLY_HEADER_LIMIT`` bytes of the file (or all of it).
    file_size : int
        Size of the whole file in bytes.
    """
    if not (head.startswith(b"ply\n") or head.startswith(b"ply\r\n")):
        raise CloudFormatError("not a PLY file: missing 'ply' magic")
    truncated = len(head) < file_size or len(head) > PLY_HEADER_LIMIT
    head = head[:PLY_HEADER_LIMIT]
    fmt = None
    elements: list[_PlyElement] = []
    pos, number = 0, 0
    while True:
        end = head.find(b"\n", pos)
        if end == -1:
            if truncated:
                raise CloudFormatError(
                    f"PLY header has no 'end_header' line in its first {PLY_HEADER_LIMIT} bytes"
                )
            if head[pos:].strip() != b"end_header":
                raise CloudFormatError("PLY header has no 'end_header' line")
            end = len(head) - 1  # 'end_header' at the very end, without newline
        raw, pos, number = head[pos:end + 1], end + 1, number + 1
        words = raw.decode("latin-1").split()
        if number == 1 or not words or words[0] in ("comment", "obj_info"):
            continue
        keyword = words[0]
        if keyword == "end_header":
            break
        if keyword == "format":
            fmt = _ply_format(words, number)
        elif keyword == "element":
            elements.append(_ply_element(words, number, elements))
        elif keyword == "property":
            if not elements:
                raise CloudFormatError(f"PLY header line {number}: property before any element")
            elements[-1].properties.append(_ply_property(words, number, elements[-1]))
        else:
            raise CloudFormatError(f"PLY header line {number}: unknown keyword {keyword!r}")
    if fmt is None:
        raise CloudFormatError("PLY header has no 'format' line")
    for element in elements:
        if element.count and not element.properties:
            raise CloudFormatError(f"PLY element {element.name!r} has no properties")
    return _PlyHeader(fmt, elements, min(pos, file_size), number)


def _ply_format(words: list[str], number: int) -> str:
    if len(words) != 3:
        raise CloudFormatError(f"PLY header line {number}: malformed format line")
    if words[1] not in _PLY_FORMATS:
        raise CloudFormatError(
            f"unsupported PLY format {words[1]!r}; expected ascii, binary_little_endian "
            "or binary_big_endian"
        )
    if words[2] != "1.0":
        raise CloudFormatError(f"unsupported PLY version {words[2]!r}; expected 1.0")
    return words[1]


def _ply_element(words: list[str], number: int, elements: list[_PlyElement]) -> _PlyElement:
    if len(words) != 3 or not words[2].isascii() or not words[2].isdigit():
        raise CloudFormatError(
            f"PLY header line {number}: malformed element line {' '.join(words)[:80]!r}"
        )
    if any(e.name == words[1] for e in elements):
        raise CloudFormatError(f"PLY header declares the {words[1]!r} element twice")
    return _PlyElement(words[1], int(words[2]), [])


def _ply_property(words: list[str], number: int, element: _PlyElement) -> _PlyProperty:
    if len(words) == 5 and words[1] == "list":
        name, count_type, value_type = words[4], words[2], words[3]
        count_code = _ply_type(count_type, name)
        if count_code[0] == "f":
            raise CloudFormatError(f"property {name!r} has a non-integer list length type {count_type!r}")
        prop = _PlyProperty(name, _ply_type(value_type, name), count_code)
    elif len(words) == 3 and words[1] != "list":
        prop = _PlyProperty(words[2], _ply_type(words[1], words[2]))
    else:
        raise CloudFormatError(
            f"PLY header line {number}: malformed property line {' '.join(words)[:80]!r}"
        )
    if any(p.name == prop.name for p in element.properties):
        raise CloudFormatError(f"element {element.name!r} has two properties named {prop.name!r}")
    return prop


def _ply_type(type_name: str, prop: str) -> str:
    try:
        return _PLY_TYPES[type_name]
    except KeyError:
        raise CloudFormatError(
            f"property {prop!r} has unsupported type {type_name[:20]!r}; PLY types are "
            "char uchar short ushort int uint float double (or int8 ... float64)"
        ) from None


def _describe_counts(elements: list[_PlyElement]) -> str:
    parts = [f"{e.count} vertices" if e.name == "vertex" else f"{e.count} {e.name!r} elements"
             for e in elements if e.count]
    return " and ".join(parts) if parts else "no data"


def _vertex_element(header: _PlyHeader) -> _PlyElement:
    """Find and check the ``vertex`` element (before the body is read)."""
    vertex = next((e for e in header.elements if e.name == "vertex"), None)
    if vertex is None:
        names = ", ".join(e.name for e in header.elements)
        raise CloudFormatError(
            "no 'vertex' element" + (f" (elements: {names})" if names else " (no elements at all)")
        )
    if vertex.count == 0:
        raise CloudFormatError("the 'vertex' element is empty (0 vertices)")
    by_name = {_check_name(p.name): p for p in vertex.properties}
    for axis in "xyz":
        if axis not in by_name:
            raise CloudFormatError(f"vertex element has no {axis!r} property")
    for name in ("x", "y", "z", "nx", "ny", "nz"):
        if name in by_name and by_name[name].count_code is not None:
            what = "coordinates" if name in "xyz" else "normals"
            raise CloudFormatError(f"property {name!r} is a list property; point {what} must be scalars")
    return vertex


def _ply_header_checked(f: BinaryIO, size: int, max_points: int | None = None,
                        ) -> tuple[_PlyHeader, _PlyElement, int]:
    """Parse and check the header: (header, vertex element, bytes of data after it)."""
    header = _parse_ply_header(f.read(PLY_HEADER_LIMIT + 1), size)
    vertex = _vertex_element(header)
    _check_max_points(vertex.count, max_points)
    # Refuse counts the file cannot possibly hold before allocating anything.
    available = size - header.data_offset
    needed = sum(e.count * e.min_size(header.ascii) for e in header.elements)
    if header.ascii:
        needed = max(needed - 1, 0)  # the last value needs no separator
    if needed > available:
        raise CloudFormatError(
            f"PLY header declares {_describe_counts(header.elements)} but the file holds only "
            f"{available} bytes of data (expected at least {needed})"
        )
    return header, vertex, available


def _read_ply(f: BinaryIO, size: int, max_points: int | None) -> PointCloud:
    header, vertex, available = _ply_header_checked(f, size, max_points)
    if header.ascii:
        f.seek(header.data_offset)
        return _read_ply_ascii(f, header, vertex)
    return _read_ply_binary(f, header, vertex, available)


def _read_ply_binary(f: BinaryIO, header: _PlyHeader, vertex: _PlyElement, available: int) -> PointCloud:
    order = _PLY_FORMATS[header.format]
    before = header.elements[:header.elements.index(vertex)]
    if vertex.has_lists or any(e.has_lists for e in before):
        # Variable-length rows before or inside the vertex element: no fixed
        # stride to jump by, so let plyfile walk them (slower, rare).
        return _read_ply_with_plyfile(f, vertex)
    offset = sum(e.count * e.dtype(order).itemsize for e in before)
    if not any(e.has_lists for e in header.elements):
        extra = available - sum(e.count * e.dtype(order).itemsize for e in header.elements)
        # A whole row or more beyond what the header declares means the header
        # (counts or types) does not describe the data; a stray newline is fine.
        if extra >= vertex.dtype(order).itemsize:
            raise CloudFormatError(
                f"PLY body holds {extra} bytes more than the header declares; "
                "the header does not match the data"
            )
    f.seek(header.data_offset + offset)
    data = np.fromfile(f, dtype=vertex.dtype(order), count=vertex.count)
    if data.shape[0] != vertex.count:  # guarded by the size check; kept for safety
        raise CloudFormatError(f"PLY body ends after {data.shape[0]} of {vertex.count} vertices")
    return _build_cloud({p.name: data[p.name] for p in vertex.properties}, "ply")


def _read_ply_with_plyfile(f: BinaryIO, vertex: _PlyElement) -> PointCloud:
    """Read the vertex element with plyfile, which walks rows one by one (list properties)."""
    import plyfile

    f.seek(0)
    try:
        data = plyfile.PlyData.read(f, mmap=False)["vertex"].data
    except Exception as exc:
        raise CloudFormatError(f"cannot parse the PLY body: {exc}") from exc
    # List properties are not per-point scalars: they are not kept.
    props = {p.name: np.array(data[p.name]) for p in vertex.properties if p.count_code is None}
    return _build_cloud(props, "ply")


def _read_ply_ascii(f: BinaryIO, header: _PlyHeader, vertex: _PlyElement) -> PointCloud:
    body = f.read()
    lines = _Lines.of(body)
    nonblank = np.flatnonzero(lines.tokens)
    declared = sum(e.count for e in header.elements)
    # One line per element, as every writer (and plyfile) does.
    if nonblank.size != declared:
        more_or_fewer = "more" if nonblank.size > declared else "fewer"
        raise CloudFormatError(
            f"PLY body has {nonblank.size} lines, {more_or_fewer} than the "
            f"{_describe_counts(header.elements)} its header declares (one line each)"
        )
    if vertex.has_lists:
        # Rows of varying length: plyfile's line reader handles them (slower, rare).
        return _read_ply_with_plyfile(f, vertex)
    skip = sum(e.count for e in header.elements[:header.elements.index(vertex)])
    rows = nonblank[skip:skip + vertex.count]
    width = len(vertex.properties)
    bad = lines.tokens[rows] != width
    if bad.any():
        i = int(np.argmax(bad))
        raise CloudFormatError(
            f"PLY vertex {i} (line {rows[i] + 1 + header.lines}) has {lines.tokens[rows[i]]} "
            f"values, expected {width}"
        )
    values = _parse_numbers(body, lines, rows, width, line_offset=header.lines)
    props = {}
    for j, prop in enumerate(vertex.properties):
        props[prop.name] = _ascii_column(values[:, j], prop, rows + 1 + header.lines)
    return _build_cloud(props, "ply", lines=rows + 1 + header.lines)


def _ascii_column(column: np.ndarray, prop: _PlyProperty, lines: np.ndarray) -> np.ndarray:
    """Cast parsed float64 values to the declared type, refusing values it cannot hold."""
    dtype = np.dtype(prop.code)
    if dtype.kind == "f":
        with np.errstate(over="ignore"):  # out of float range: inf, refused later for coordinates
            return column.astype(dtype)
    info = np.iinfo(dtype)
    with np.errstate(invalid="ignore"):
        bad = ~((column == np.round(column)) & (column >= info.min) & (column <= info.max))
    if bad.any():
        i = int(np.argmax(bad))
        raise CloudFormatError(
            f"line {lines[i]}: value {float(column[i]):g} of property {prop.name!r} does not fit "
            f"its type {_PLY_NAMES[prop.code]}"
        )
    return column.astype(dtype)


# --------------------------------------------------------------------------- NPY / NPZ


@dataclass
class _NpyHeader:
    shape: tuple[int, ...]
    fortran: bool
    dtype: np.dtype
    offset: int  # bytes before the data

    @property
    def nbytes(self) -> int:
        return int(np.prod(self.shape, dtype=object)) * self.dtype.itemsize  # Python int: no overflow


def _npy_header(fp: BinaryIO, what: str) -> _NpyHeader:
    """Read the header of the ``.npy`` stream at ``fp`` (positioned at its magic).

    ``what`` names the array in messages (``"NPY array"``, ``"NPZ array 'points'"``).
    """
    try:
        version = npy_format.read_magic(fp)
        if version == (1, 0):
            shape, fortran, dtype = npy_format.read_array_header_1_0(fp)
        elif version == (2, 0):
            shape, fortran, dtype = npy_format.read_array_header_2_0(fp)
        else:
            from numpy.lib import _format_impl  # version 3.0 (utf-8 field names)

            shape, fortran, dtype = _format_impl._read_array_header(fp, version)
    except Exception as exc:
        raise CloudFormatError(f"{what} has an invalid NPY header: {exc}") from exc
    if dtype.hasobject:
        raise CloudFormatError(f"{what} holds Python objects; only numeric arrays are supported")
    return _NpyHeader(tuple(int(d) for d in shape), bool(fortran), dtype, fp.tell())


def _npy_fits(header: _NpyHeader, available: int, what: str) -> None:
    """Refuse a shape the stream (``available`` bytes from its magic on) cannot hold."""
    nbytes, room = header.nbytes, max(available - header.offset, 0)
    if nbytes > room:
        raise CloudFormatError(
            f"{what} declares shape {header.shape} ({nbytes} bytes) but holds only "
            f"{room} bytes of data"
        )


def _npy_data(fp: BinaryIO, header: _NpyHeader, available: int, what: str) -> np.ndarray:
    """Read the data after ``header``; ``available`` is the stream's size from its magic on."""
    _npy_fits(header, available, what)  # before reading: a forged shape allocates nothing
    nbytes = header.nbytes
    data = fp.read(nbytes)
    if len(data) != nbytes:
        raise CloudFormatError(f"{what} ends after {len(data)} of {nbytes} bytes of data")
    flat = np.frombuffer(data, dtype=header.dtype)
    if header.fortran:
        return flat.reshape(header.shape[::-1]).T
    return flat.reshape(header.shape)


def _numeric(a: np.ndarray, kinds: str = "biuf") -> bool:
    return a.dtype.fields is None and a.dtype.kind in kinds and a.dtype.subdtype is None


def _check_npy_layout(shape: tuple[int, ...], dtype: np.dtype) -> None:
    """An NPY cloud is a numeric (N, 3|4|6|7) array or a structured (N,) one with x, y, z."""
    if dtype.names is not None:
        if len(shape) != 1:
            raise CloudFormatError(f"structured NPY array has shape {shape}; expected (N,)")
        for axis in "xyz":
            if axis not in dtype.names:
                raise CloudFormatError(f"structured NPY array has no {axis!r} field")
    elif len(shape) != 2 or shape[1] not in (3, 4, 6, 7) or dtype.kind not in "iuf" or dtype.subdtype is not None:
        raise CloudFormatError(
            f"NPY array has shape {shape} and dtype {dtype}; expected a numeric "
            "(N, 3), (N, 4), (N, 6) or (N, 7) array (x y z [nx ny nz] [label]) or a "
            "structured array with fields x, y, z"
        )


def _read_npy(f: BinaryIO, size: int, max_points: int | None) -> PointCloud:
    header = _npy_header(f, "NPY array")
    _check_npy_layout(header.shape, header.dtype)
    _check_max_points(header.shape[0], max_points)
    arr = _npy_data(f, header, size, "NPY array")
    if arr.dtype.names is not None:
        return _from_structured(arr)
    names = _positional_names(arr.shape[1])
    return _build_cloud({name: arr[:, j] for j, name in enumerate(names)}, "npy")


def _from_structured(arr: np.ndarray) -> PointCloud:
    props = {}
    for name in arr.dtype.names:
        field = arr[name]
        if not _numeric(field) or field.ndim != 1:
            raise CloudFormatError(
                f"field {name!r} has dtype {arr.dtype.fields[name][0]}; fields must be numeric scalars"
            )
        props[_check_name(name)] = field
    return _build_cloud(props, "npy")


def _npz_archive(f: BinaryIO) -> zipfile.ZipFile:
    try:
        return zipfile.ZipFile(f)
    except (zipfile.BadZipFile, OSError, ValueError) as exc:
        raise CloudFormatError(f"not an NPZ file: {exc}") from exc


def _npz_members(archive: zipfile.ZipFile) -> dict[str, zipfile.ZipInfo]:
    """The archive's arrays by name; 'points' must be one of them."""
    members = {i.filename[:-4]: i for i in archive.infolist() if i.filename.endswith(".npy")}
    if "points" not in members:
        keys = ", ".join(members) or "none"
        raise CloudFormatError(f"NPZ file has no 'points' array (arrays: {keys})")
    return members


def _check_npz_points(h: _NpyHeader) -> None:
    if len(h.shape) != 2 or h.shape[1] != 3 or h.dtype.kind not in "iuf":
        raise CloudFormatError(
            f"NPZ array 'points' has shape {h.shape} and dtype {h.dtype}; "
            "expected a numeric (N, 3) array"
        )


def _read_npz(f: BinaryIO, max_points: int | None) -> PointCloud:
    with _npz_archive(f) as archive:
        members = _npz_members(archive)

        def check_points(h: _NpyHeader) -> bool:
            _check_npz_points(h)
            _check_max_points(h.shape[0], max_points)
            return True

        points = _npz_member(archive, members["points"], "points", check_points)
        n = points.shape[0]
        props = {"x": points[:, 0], "y": points[:, 1], "z": points[:, 2]}

        def check_normals(h: _NpyHeader) -> bool:
            if h.shape != (n, 3) or h.dtype.kind not in "iuf":
                raise CloudFormatError(
                    f"NPZ array 'normals' has shape {h.shape} and dtype {h.dtype}; "
                    f"expected a numeric ({n}, 3) array"
                )
            return True

        if "normals" in members:
            normals = _npz_member(archive, members["normals"], "normals", check_normals)
            props.update(nx=normals[:, 0], ny=normals[:, 1], nz=normals[:, 2])
        for key, info in members.items():
            if key in ("points", "normals"):
                continue
            # Only (N,) numeric arrays are per-point properties; others (metadata) are ignored.
            value = _npz_member(archive, info, key, lambda h: h.shape == (n,) and h.dtype.kind in "biuf")
            if value is None:
                continue
            if key in props:
                raise CloudFormatError(f"NPZ array {key!r} clashes with the coordinates or normals")
            props[_check_name(key)] = value
    return _build_cloud(props, "npz")


def _npz_member(
    archive: zipfile.ZipFile,
    info: zipfile.ZipInfo,
    key: str,
    accept: Callable[[_NpyHeader], bool],
) -> np.ndarray | None:
    """Read NPZ array ``key`` if ``accept(header)``, judged before any data is read; else None."""
    what = f"NPZ array {key!r}"
    with archive.open(info) as member:
        header = _npy_header(member, what)
        if not accept(header):
            return None
        return _npy_data(member, header, info.file_size, what)


# --------------------------------------------------------------------------- writing


def write_cloud_ply(
    path: str | os.PathLike,
    cloud: PointCloud,
    extra: dict[str, np.ndarray] | None = None,
    *,
    comments: tuple[str, ...] | list[str] = (),
) -> None:
    """Write ``cloud`` as a binary little-endian PLY, atomically.

    Every property of ``cloud.properties`` is written in order with its dtype
    (dtypes PLY lacks are widened or narrowed losslessly where possible: bool to
    uchar, 64-bit integers to int/uint when the values fit, else double; float16
    to float). ``x y z`` (float64) and ``nx ny nz`` (float32) are added from
    ``cloud.points``/``cloud.normals`` if the properties lack them.

    Parameters
    ----------
    path : str or path-like
        Target file; replaced only once the new file is complete.
    cloud : PointCloud
        The cloud, N points.
    extra : dict of str to ndarray, shape (N,), optional
        More properties. A name already in the cloud replaces that property in
        place (same position, the new dtype); new names are appended in order.
    comments : sequence of str, optional
        ``comment`` lines for the header (ASCII, one line each).

    Raises
    ------
    CloudFormatError
        A property has the wrong length, an invalid name or a dtype PLY cannot hold.
    """
    n = len(cloud)
    props = _writable_properties(cloud)
    for name, value in (extra or {}).items():
        props[name] = np.asarray(value)
    fields = [(_check_name(name), _ply_compatible(name, value, n)) for name, value in props.items()]
    for comment in comments:
        if not comment.isascii() or "\n" in comment or "\r" in comment:
            raise ValueError(f"PLY comments must be one line of ASCII, got {comment!r}")
    table = np.empty(n, dtype=[(name, value.dtype) for name, value in fields])
    for name, value in fields:
        table[name] = value
    lines = ["ply", "format binary_little_endian 1.0"]
    lines += [f"comment {c}" for c in comments]
    lines.append(f"element vertex {n}")
    lines += [f"property {_PLY_NAMES[value.dtype.str[1:]]} {name}" for name, value in fields]
    lines.append("end_header")
    head = ("\n".join(lines) + "\n").encode("ascii")

    def write(f: BinaryIO) -> None:
        f.write(head)
        f.write(table.view(np.uint8))  # the packed rows, without a copy

    _atomic_write(path, write)


def _writable_properties(cloud: PointCloud) -> dict[str, np.ndarray]:
    """``cloud.properties``, with coordinates and normals filled in from the arrays if missing."""
    props = {name: np.asarray(value) for name, value in cloud.properties.items()}
    if not all(k in props for k in "xyz"):
        pts = cloud.points
        props = {"x": pts[:, 0], "y": pts[:, 1], "z": pts[:, 2], **props}
    if cloud.normals is not None and not all(k in props for k in ("nx", "ny", "nz")):
        nrm = np.asarray(cloud.normals, dtype=np.float32)
        items = list(props.items())
        at = [k for k, _ in items].index("z") + 1  # right after the coordinates
        items[at:at] = [("nx", nrm[:, 0]), ("ny", nrm[:, 1]), ("nz", nrm[:, 2])]
        props = dict(items)
    return props


def _ply_compatible(name: str, value: np.ndarray, n: int) -> np.ndarray:
    """Return ``value`` as a little-endian array of a PLY type, shape (N,)."""
    if value.shape != (n,):
        raise CloudFormatError(f"property {name!r} has shape {value.shape}; expected ({n},)")
    kind, size = value.dtype.kind, value.dtype.itemsize
    if kind == "b":
        code = "u1"
    elif kind in "iu" and size <= 4:
        code = f"{kind}{size}"
    elif kind in "iu":
        info = np.iinfo(f"{kind}4")
        fits = n == 0 or (value.min() >= info.min and value.max() <= info.max)
        code = f"{kind}4" if fits else "f8"
    elif kind == "f":
        code = "f4" if size <= 4 else "f8"
    else:
        raise CloudFormatError(f"property {name!r} has dtype {value.dtype}, which PLY cannot store")
    return np.ascontiguousarray(value, dtype="<" + code)


def write_result_ply(path: str | os.PathLike, cloud: PointCloud, detection) -> None:
    """Write ``cloud`` with the detection results as a binary little-endian PLY, atomically.

    Every input vertex property is kept, plus:

    - ``scalar_label`` (uchar): 0 non-feature, 1 feature, 2 boundary;
    - ``scalar_saliency`` and ``scalar_boundary`` (float): saliency and boundary score;
    - ``nx ny nz`` (float), the estimated normals, if ``detection.normals_estimated``
      (replacing the input normals, or added);
    - ``red green blue`` (uchar) colouring the labels with :data:`LABEL_COLORS`
      (replacing input colours; an input ``alpha`` is kept).

    Parameters
    ----------
    path : str or path-like
        Target file; replaced only once the new file is complete.
    cloud : PointCloud
        The input cloud, N points.
    detection : featdet.result.Detection
        Its per-point arrays must have N entries.
    """
    n = len(cloud)
    labels = np.asarray(detection.labels)
    for name, value in (("labels", labels), ("saliency", detection.saliency),
                        ("boundary_score", detection.boundary_score)):
        if np.shape(value) != (n,):
            raise CloudFormatError(
                f"detection {name} has shape {np.shape(value)} but the cloud has {n} points"
            )
    extra: dict[str, np.ndarray] = {}
    if detection.normals_estimated:
        normals = np.asarray(detection.normals, dtype=np.float32)
        if normals.shape != (n, 3):
            raise CloudFormatError(f"detection normals have shape {normals.shape}; expected ({n}, 3)")
        extra.update(nx=normals[:, 0], ny=normals[:, 1], nz=normals[:, 2])
    rgb = LABEL_COLORS[np.minimum(labels, len(LABEL_COLORS) - 1)]
    extra.update(red=rgb[:, 0], green=rgb[:, 1], blue=rgb[:, 2])
    extra["scalar_label"] = labels.astype(np.uint8)
    extra["scalar_saliency"] = np.asarray(detection.saliency, dtype=np.float32)
    extra["scalar_boundary"] = np.asarray(detection.boundary_score, dtype=np.float32)
    write_cloud_ply(path, cloud, extra, comments=(
        "featdet result: scalar_label 0 non-feature, 1 feature, 2 boundary",
    ))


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

"""PLY: ASCII, binary little and big endian; reading the vertex element, and writing.

Own header parser, not plyfile's: the declared counts are checked against the file
size before anything is allocated, with one precise message per defect (the service
shows them). Own body read: ``np.fromfile`` of the packed rows (0.07 s against
plyfile's 2.5 s on a 200K-point binary PLY). plyfile reads only files whose rows vary
in length (list properties before or inside the vertex element).
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Any, BinaryIO

import numpy as np

from ..cloud import PointCloud
from ..errors import CloudFormatError
from .common import (CloudInfo, _Lines, _atomic_write, _build_cloud, _check_max_points, _check_name, _checked,
                     _parse_numbers)


#: RGB written by :func:`write_result_ply` for labels 0 (non-feature), 1 (feature), 2 (boundary).
LABEL_COLORS = np.array([[200, 200, 200], [220, 30, 30], [30, 90, 230]], dtype=np.uint8)


#: The PLY header must end within this many bytes (real headers are < 1 KiB).
PLY_HEADER_LIMIT = 64 * 1024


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
    if [(p.name, p.code) for p in vertex.properties] == [("x", "f8"), ("y", "f8"), ("z", "f8")]:
        # Rows of x y z doubles are the (N, 3) array itself: read into it (memory: no
        # record array and column copies beside it, 2/3 of the pages at 10M points).
        flat = np.fromfile(f, dtype=np.dtype(order + "f8"), count=3 * vertex.count)
        if flat.size != 3 * vertex.count:  # guarded by the size check; kept for safety
            raise CloudFormatError(f"PLY body ends after {flat.size // 3} of {vertex.count} vertices")
        if not flat.dtype.isnative:
            flat = flat.byteswap(inplace=True).view(flat.dtype.newbyteorder("="))
        # from_arrays keeps the C-contiguous float64 array as the points and views it.
        return _checked(PointCloud.from_arrays(flat.reshape(vertex.count, 3), source_format="ply"))
    data = np.fromfile(f, dtype=vertex.dtype(order), count=vertex.count)
    if data.shape[0] != vertex.count:  # guarded by the size check; kept for safety
        raise CloudFormatError(f"PLY body ends after {data.shape[0]} of {vertex.count} vertices")
    return _build_cloud({p.name: data[p.name] for p in vertex.properties}, "ply", owned=True)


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


#: Rows of the binary table packed at a time when writing: each column is copied into the
#: block in turn, so a block that stays in cache (64K rows of ~40 bytes: ~2.5 MB) is filled
#: at cache speed and is never faulted in afresh (a 1M-row block, ~40 MB, cost 2-3x the
#: CPU and wall time to write a 1M-point result).
WRITE_ROWS = 1 << 16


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
        props[name] = value if isinstance(value, _Cast) else np.asarray(value)
    # (name, values, PLY dtype): the values are cast a block at a time (no whole copy).
    fields = [(_check_name(name), value, _ply_dtype(name, value, n)) for name, value in props.items()]
    for comment in comments:
        if not comment.isascii() or "\n" in comment or "\r" in comment:
            raise ValueError(f"PLY comments must be one line of ASCII, got {comment!r}")
    dtype = np.dtype([(name, code) for name, _, code in fields])
    lines = ["ply", "format binary_little_endian 1.0"]
    lines += [f"comment {c}" for c in comments]
    lines.append(f"element vertex {n}")
    lines += [f"property {_PLY_NAMES[code.str[1:]]} {name}" for name, _, code in fields]
    lines.append("end_header")
    head = ("\n".join(lines) + "\n").encode("ascii")

    def write(f: BinaryIO) -> None:
        f.write(head)
        # The packed rows, a block at a time: a large cloud's table is never held whole.
        table = np.empty(min(n, WRITE_ROWS), dtype=dtype)
        for start in range(0, n, WRITE_ROWS):
            stop = min(n, start + WRITE_ROWS)
            block = table[: stop - start]
            for name, value, _ in fields:
                block[name] = value[start:stop]
            f.write(block.view(np.uint8))

    _atomic_write(path, write)


def _writable_properties(cloud: PointCloud) -> dict[str, np.ndarray]:
    """``cloud.properties``, with coordinates and normals filled in from the arrays if missing."""
    props = {name: np.asarray(value) for name, value in cloud.properties.items()}
    if not all(k in props for k in "xyz"):
        pts = cloud.points
        props = {"x": pts[:, 0], "y": pts[:, 1], "z": pts[:, 2], **props}
    if cloud.normals is not None and not all(k in props for k in ("nx", "ny", "nz")):
        nrm = np.asarray(cloud.normals)
        items = list(props.items())
        at = [k for k, _ in items].index("z") + 1  # right after the coordinates
        items[at:at] = [(f"n{a}", _Cast(nrm[:, i], np.float32)) for i, a in enumerate("xyz")]
        props = dict(items)
    return props


class _Cast:
    """A column written as ``dtype`` (cast a block at a time, never copied whole)."""

    def __init__(self, values: np.ndarray, dtype):
        self.values, self.dtype, self.shape = values, np.dtype(dtype), values.shape

    def __getitem__(self, key):
        return self.values[key].astype(self.dtype)


def _ply_dtype(name: str, value, n: int) -> np.dtype:
    """The little-endian PLY type ``value`` (shape (N,)) is written as."""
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
    return np.dtype("<" + code)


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
    # Memory: every column is cast as its block is written (a large cloud's float32
    # normals, say, are never copied whole).
    extra: dict[str, Any] = {}
    if detection.normals_estimated:
        normals = np.asarray(detection.normals)
        if normals.shape != (n, 3):
            raise CloudFormatError(f"detection normals have shape {normals.shape}; expected ({n}, 3)")
        extra.update({f"n{a}": _Cast(normals[:, i], np.float32) for i, a in enumerate("xyz")})
    rgb = LABEL_COLORS[np.minimum(labels, len(LABEL_COLORS) - 1)]
    extra.update(red=rgb[:, 0], green=rgb[:, 1], blue=rgb[:, 2])
    extra["scalar_label"] = labels.astype(np.uint8, copy=False)
    extra["scalar_saliency"] = _Cast(np.asarray(detection.saliency), np.float32)
    extra["scalar_boundary"] = _Cast(np.asarray(detection.boundary_score), np.float32)
    write_cloud_ply(path, cloud, extra, comments=(
        "featdet result: scalar_label 0 non-feature, 1 feature, 2 boundary",
    ))


def read(f: BinaryIO, size: int, fmt: str, max_points: int | None) -> PointCloud:
    """The cloud in the PLY file ``f`` of ``size`` bytes (the front's reader signature)."""
    return _read_ply(f, size, max_points)


def inspect(f: BinaryIO, size: int) -> CloudInfo:
    """The vertex count the header declares and the bytes of data after it."""
    _, vertex, available = _ply_header_checked(f, size)
    return CloudInfo(int(vertex.count), int(available))

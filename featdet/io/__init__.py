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
``.las``, ``.laz``
    ASPRS LAS 1.0-1.4, LAZ (LASzip) by laspy with lazrs, streamed in chunks; ``x y z``
    scaled, every other dimension a property (:mod:`.las`).

Security: sizes declared by a file (PLY element counts, NPY shapes) are checked
against the file size and ``max_points`` *before* anything is allocated, so a
small file claiming 10^12 points is refused at once. :func:`inspect_cloud` runs
just those header checks (the readers' own) and tells the declared point count,
e.g. for a server deciding whether to queue an upload.

Writers (:func:`write_cloud_ply`, :func:`write_result_ply`) write binary
little-endian PLY atomically: to a temporary file in the target directory,
then renamed over the target; :func:`write_result` picks the writer by the target's
extension (``.las``/``.laz``: :func:`.las.write_result_las`, which copies a LAS source's
points and header and adds ``label`` and ``saliency``).

Layout: this module is the front (format detection, :func:`read_cloud`,
:func:`inspect_cloud`, the format table); one module per format holds its reader
and header checks (:mod:`.ply`, which also writes, :mod:`.text`, :mod:`.npy` for NPY
and NPZ, :mod:`.las` for LAS and LAZ); :mod:`.common` assembles and checks the cloud
every reader returns.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import BinaryIO, Callable, NamedTuple

from ..cloud import PointCloud
from ..errors import CloudFormatError
from . import las, npy, ply, text
from .common import MAX_COORDINATE, CloudInfo
from .ply import LABEL_COLORS, PLY_HEADER_LIMIT, write_cloud_ply, write_result_ply

__all__ = [
    "SUPPORTED_FORMATS",
    "CloudInfo",
    "detect_format",
    "inspect_cloud",
    "read_cloud",
    "write_cloud_ply",
    "write_result",
    "write_result_ply",
    "LABEL_COLORS",
    "MAX_COORDINATE",
    "PLY_HEADER_LIMIT",
]


class _Format(NamedTuple):
    #: read(file, size, format, max_points) -> PointCloud
    read: Callable[[BinaryIO, int, str, int | None], PointCloud]
    #: inspect(file, size) -> CloudInfo from the header alone; None: no declared count
    inspect: Callable[[BinaryIO, int], CloudInfo] | None


#: Format name -> its reader and header inspector. A new format (LAS/LAZ: a module
#: featdet/io/las.py with ``read`` and ``inspect``) adds one entry here; the service
#: accepts uploads of every extension in SUPPORTED_FORMATS.
_FORMATS: dict[str, _Format] = {
    "ply": _Format(ply.read, ply.inspect),
    "xyz": _Format(text.read, None),
    "txt": _Format(text.read, None),
    "csv": _Format(text.read, None),
    "npy": _Format(npy.read_npy_file, npy.inspect_npy),
    "npz": _Format(npy.read_npz_file, npy.inspect_npz),
    "las": _Format(las.read, las.inspect),
    "laz": _Format(las.read, las.inspect_laz),
}

#: Formats whose results :func:`write_result` writes by copying the source file.
LAS_FORMATS = ("las", "laz")

#: File extensions :func:`read_cloud` understands.
SUPPORTED_FORMATS: tuple[str, ...] = tuple("." + name for name in _FORMATS)


def detect_format(path: str | os.PathLike) -> str:
    """Return the format of ``path``: ``"ply"``, ``"xyz"``, ``"txt"``, ``"csv"``, ``"npy"``,
    ``"npz"``, ``"las"`` or ``"laz"``.

    The extension decides (case-insensitive). A file without an extension is
    recognised by its magic bytes (PLY, NPY, NPZ or LAS); text files need an extension.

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
    if magic[:4] == b"LASF":
        return "las"  # LAZ too: the reader tells compressed points from the header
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


def read_cloud(
    path: str | os.PathLike,
    format: str | None = None,
    *,
    max_points: int | None = None,
    keep=None,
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
    keep : collection of str, optional
        LAS/LAZ only: read the coordinates and these dimensions (e.g. ``nx ny nz``),
        not every dimension (what a large scene's detection needs); other formats
        read everything.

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

    reader = _FORMATS[fmt].read
    if keep is not None and fmt in LAS_FORMATS:
        return _with_file(path, fmt, lambda f, size: las.read(f, size, fmt, max_points, keep))
    return _with_file(path, fmt, lambda f, size: reader(f, size, fmt, max_points))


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
    inspect = _FORMATS[fmt].inspect
    if inspect is None:
        return None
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


def write_result(path: str | os.PathLike, cloud: PointCloud, detection,
                 source: str | os.PathLike | None = None) -> None:
    """Write the labelled cloud to ``path``, in the format its extension names, atomically.

    ``.las``/``.laz``: a LAS/LAZ ``source`` (the file ``cloud`` was read from) is copied
    point by point with its header and ``label``/``saliency`` added
    (:func:`.las.write_result_las`); another source is written as a new LAS
    (:func:`.las.write_cloud_las`). Anything else: :func:`write_result_ply`.
    """
    suffix = Path(path).suffix.lower().lstrip(".")
    if suffix in LAS_FORMATS:
        if source is not None and cloud.source_format in LAS_FORMATS:
            las.write_result_las(path, source, detection)
        else:
            las.write_cloud_las(path, cloud, detection)
        return
    write_result_ply(path, cloud, detection)

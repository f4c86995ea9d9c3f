"""NPY and NPZ: numeric (N, 3|4|6|7) or structured (N,) arrays; NPZ ``points`` + ``normals``.

Headers are read with :mod:`numpy.lib.format`; the data by our own read, so that the
declared shape is checked against the bytes the stream holds before anything is
allocated (a forged shape costs nothing).
"""

from __future__ import annotations

import zipfile
from dataclasses import dataclass
from typing import BinaryIO, Callable

import numpy as np
import numpy.lib.format as npy_format

from ..cloud import PointCloud
from ..errors import CloudFormatError
from .common import CloudInfo, _build_cloud, _check_max_points, _check_name, _positional_names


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


def read_npy_file(f: BinaryIO, size: int, fmt: str, max_points: int | None) -> PointCloud:
    """The cloud in the NPY file ``f`` of ``size`` bytes (the front's reader signature)."""
    return _read_npy(f, size, max_points)


def read_npz_file(f: BinaryIO, size: int, fmt: str, max_points: int | None) -> PointCloud:
    """The cloud in the NPZ file ``f`` (the front's reader signature)."""
    return _read_npz(f, max_points)


def inspect_npy(f: BinaryIO, size: int) -> CloudInfo:
    """The row count an NPY header declares and the bytes of its data."""
    header = _npy_header(f, "NPY array")
    _npy_fits(header, size, "NPY array")
    _check_npy_layout(header.shape, header.dtype)
    return CloudInfo(int(header.shape[0]), int(header.nbytes))


def inspect_npz(f: BinaryIO, size: int) -> CloudInfo:
    """The row count of an NPZ's 'points' and the uncompressed bytes of its arrays."""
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

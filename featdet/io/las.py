"""LAS and LAZ (ASPRS LAS 1.0-1.4; LAZ = LASzip-compressed LAS), by laspy with lazrs.

Reading streams the points in chunks (``CHUNK_POINTS`` at a time: a LAZ file is never
decompressed whole) into one array per dimension. ``x y z`` are the scaled
coordinates (float64); every other dimension (intensity, return numbers, flags,
classification, GPS time, colours, extra bytes, ...) becomes a property with its own
dtype, named as laspy names it (extra-bytes names with spaces get ``_``); extra bytes
``nx ny nz`` become the normals.

Header checks (:func:`inspect`, also run by :func:`read` before allocating): the
declared point count against ``max_points``; for LAS, the point records the header
declares must fit in the file after the offset to the point data; for LAZ (whose size
the count does not tell) the chunk table that LASzip writes after the points must lie
inside the file, else the file is truncated. A body that still fails (a corrupt LAZ
chunk) raises the reader's message as a :class:`~featdet.errors.CloudFormatError`.

Writing labelled results (:func:`write_result_las`) re-reads the *source* file chunk
by chunk and writes every point in input order with all its dimensions as stored
(raw integer coordinates, bit fields, extra bytes), under a copy of the source header
(version, point format, scales, offsets, VLRs such as the CRS, EVLRs), plus two
extra-bytes dimensions: ``label`` (uint8: 0 non-feature, 1 feature, 2 boundary) and
``saliency`` (float32). Existing ``label``/``saliency`` extra bytes (a featdet result
read back) are overwritten. Any other input is written as a new LAS (point format 0,
scale 1e-6 of the extent; see :func:`write_cloud_las`).
"""

from __future__ import annotations

import os
from typing import BinaryIO

import numpy as np

from ..cloud import PointCloud
from ..errors import CloudFormatError
from .common import CloudInfo, _atomic_write, _build_cloud, _check_finite, _check_max_points

#: Points decompressed / copied at a time (a chunk of records plus its arrays).
CHUNK_POINTS = 1_000_000

#: Extra-bytes dimensions the results add: name -> (dtype, description).
RESULT_DIMS = {
    "label": (np.uint8, "0 none 1 feature 2 boundary"),
    "saliency": (np.float32, "featdet saliency delta"),  # <= 32 bytes each
}


def _laspy():
    try:
        import laspy
    except ImportError as exc:  # pragma: no cover - a dependency; said clearly if missing
        raise CloudFormatError("reading LAS/LAZ needs the 'laspy' and 'lazrs' packages") from exc
    return laspy


def _open(f: BinaryIO, fmt: str):
    laspy = _laspy()
    f.seek(0)
    try:
        return laspy.open(f, closefd=False)
    except laspy.errors.LaspyException as exc:
        raise CloudFormatError(f"not a valid {fmt.upper()} file: {exc}") from exc


def _check_header(reader, f: BinaryIO, size: int, fmt: str) -> CloudInfo:
    header = reader.header
    n = int(header.point_count)
    record = int(header.point_format.size)
    start = int(header.offset_to_point_data)
    compressed = bool(getattr(header, "are_points_compressed", fmt == "laz"))
    if start > size:
        raise CloudFormatError(
            f"truncated {fmt.upper()} file: the point data should start at byte {start:,} "
            f"but the file has {size:,} bytes"
        )
    if not compressed:
        need = n * record
        if start + need > size:
            held = (size - start) // max(record, 1)
            raise CloudFormatError(
                f"truncated {fmt.upper()} file: the header declares {n:,} points of {record} bytes "
                f"({need:,} bytes) but the file holds {size - start:,} bytes of points "
                f"({held:,} points)"
            )
    elif n > 0:
        # LASzip starts the point data with the offset of its chunk table, written last.
        here = f.tell()  # the reader's position: restored for its decompressor
        f.seek(start)
        raw = f.read(8)
        f.seek(here)
        if len(raw) < 8:
            raise CloudFormatError(f"truncated LAZ file: no point data after the header ({size:,} bytes)")
        table = int(np.frombuffer(raw, dtype="<i8")[0])
        if table != -1 and not (start + 8 <= table <= size - 8):
            raise CloudFormatError(
                f"truncated LAZ file: its chunk table should be at byte {table:,} but the file has "
                f"{size:,} bytes"
            )
    # Held while reading: the float64 coordinates plus one array per dimension.
    return CloudInfo(n, n * (24 + record))


def inspect(f: BinaryIO, size: int, fmt: str = "las") -> CloudInfo:
    """The point count the header declares (checked against the file size)."""
    with _open(f, fmt) as reader:
        return _check_header(reader, f, size, fmt)


def inspect_laz(f: BinaryIO, size: int) -> CloudInfo:
    return inspect(f, size, "laz")


def _property_name(name: str) -> str:
    return "_".join(name.split()) or "unnamed"


def _opened_chunks(f: BinaryIO, size: int, fmt: str, max_points: int | None):
    """The file's header checked, then (reader, n, chunks): ``chunks`` yields (start, stop,
    chunk) in order and fails if the body holds more or fewer points than the header says."""
    reader = _open(f, fmt)
    try:
        n = _check_header(reader, f, size, fmt).points
        _check_max_points(n, max_points)
        if n == 0:
            raise CloudFormatError("the cloud has no points")
    except BaseException:
        reader.close()
        raise

    def chunks():
        start = 0
        for chunk in reader.chunk_iterator(CHUNK_POINTS):
            stop = start + len(chunk)
            if stop > n:
                raise CloudFormatError(f"the {fmt.upper()} file holds more points than its header declares ({n:,})")
            yield start, stop, chunk
            start = stop
        if start != n:
            raise CloudFormatError(
                f"truncated {fmt.upper()} file: the header declares {n:,} points but {start:,} could be read"
            )

    return reader, n, chunks()


def read(f: BinaryIO, size: int, fmt: str, max_points: int | None, keep=None) -> PointCloud:
    """The cloud in the LAS/LAZ file ``f`` of ``size`` bytes, read in chunks.

    ``keep``: the only dimensions to read besides the coordinates (property names,
    e.g. ``nx ny nz`` or a ground truth); None reads every dimension.
    """
    if keep is not None:
        return _read_points(f, size, fmt, max_points, {_property_name(k) for k in keep})
    reader, n, chunks = _opened_chunks(f, size, fmt, max_points)
    with reader:
        dims = [d for d in reader.header.point_format.dimension_names if d not in ("X", "Y", "Z")]
        coords = {axis: np.empty(n) for axis in "xyz"}
        props: dict[str, np.ndarray] = {}
        for start, stop, chunk in chunks:
            for axis in "xyz":
                coords[axis][start:stop] = np.asarray(chunk[axis], dtype=np.float64)
            for d in dims:
                values = np.asarray(chunk[d])
                if values.ndim != 1:  # array-valued extra bytes: one property per element
                    for j in range(values.shape[1]):
                        key = f"{_property_name(d)}_{j}"
                        if key not in props:
                            props[key] = np.empty(n, dtype=values.dtype)
                        props[key][start:stop] = values[:, j]
                    continue
                key = _property_name(d)
                if key not in props:
                    props[key] = np.empty(n, dtype=values.dtype)
                props[key][start:stop] = values
    return _build_cloud({**coords, **props}, fmt)


def _read_points(f: BinaryIO, size: int, fmt: str, max_points: int | None, keep: set[str]) -> PointCloud:
    """:func:`read` of the coordinates (straight into the (N, 3) array, chunk by chunk)
    and the dimensions in ``keep`` only: a scene's other dimensions are never held
    (a labelled LAS/LAZ result re-reads them from the source)."""
    reader, n, chunks = _opened_chunks(f, size, fmt, max_points)
    with reader:
        dims = [d for d in reader.header.point_format.dimension_names if _property_name(d) in keep]
        points = np.empty((n, 3))
        props: dict[str, np.ndarray] = {}
        for start, stop, chunk in chunks:
            for i, axis in enumerate("xyz"):
                points[start:stop, i] = chunk[axis]
            for d in dims:
                values = np.asarray(chunk[d])
                if values.ndim == 1:
                    props.setdefault(_property_name(d), np.empty(n, dtype=values.dtype.newbyteorder("=")))
                    props[_property_name(d)][start:stop] = values
    _check_finite(points, "coordinates", None)
    normals = None
    if all(k in props for k in ("nx", "ny", "nz")):
        normals = np.stack([props[k].astype(np.float64) for k in ("nx", "ny", "nz")], axis=1)
        _check_finite(normals, "normals", None)
    return PointCloud(points, normals, {"x": points[:, 0], "y": points[:, 1], "z": points[:, 2], **props}, fmt)


def _result_header(source_header):
    """A copy of the source header with the result dimensions added (if not there)."""
    laspy = _laspy()
    header = source_header.copy() if hasattr(source_header, "copy") else source_header
    have = set(header.point_format.dimension_names)
    new = [laspy.ExtraBytesParams(name=name, type=np.dtype(dtype), description=desc)
           for name, (dtype, desc) in RESULT_DIMS.items() if name not in have]
    if new:
        header.add_extra_dims(new)
    return header


def _result_arrays(detection, n: int) -> dict[str, np.ndarray]:
    labels = np.asarray(detection.labels)
    saliency = np.asarray(detection.saliency, dtype=np.float32)
    for name, value in (("labels", labels), ("saliency", saliency)):
        if value.shape != (n,):
            raise CloudFormatError(f"detection {name} has shape {value.shape} but the cloud has {n} points")
    return {"label": labels.astype(np.uint8), "saliency": saliency}


def write_result_las(path: str | os.PathLike, source: str | os.PathLike, detection) -> None:
    """Write the LAS/LAZ file ``source`` with the detection's labels added, atomically.

    Parameters
    ----------
    path : str or path-like
        Target; ``.laz`` is compressed, anything else plain LAS.
    source : str or path-like
        The LAS/LAZ file the detection ran on (its N points, in order).
    detection : featdet.result.Detection
    """
    laspy = _laspy()
    compress = os.fspath(path).lower().endswith(".laz")

    def write(out: BinaryIO) -> None:
        with open(source, "rb") as src, laspy.open(src, closefd=False) as reader:
            n = int(reader.header.point_count)
            extra = _result_arrays(detection, n)
            header = _result_header(reader.header)
            names = [d for d in reader.header.point_format.dimension_names]
            evlrs = getattr(reader, "evlrs", None)
            with laspy.open(out, mode="w", header=header, do_compress=compress, closefd=False) as writer:
                start = 0
                for chunk in reader.chunk_iterator(CHUNK_POINTS):
                    stop = start + len(chunk)
                    rec = laspy.ScaleAwarePointRecord.zeros(len(chunk), header=header)
                    for d in names:  # raw values: X Y Z integers, bit fields, extra bytes
                        rec[d] = chunk[d]
                    for d, values in extra.items():
                        rec[d] = values[start:stop]
                    writer.write_points(rec)
                    start = stop
                if evlrs:
                    writer.write_evlrs(evlrs)
            if start != n:
                raise CloudFormatError(f"the source holds {start:,} points, not {n:,}")

    _atomic_write(path, write)


def write_cloud_las(path: str | os.PathLike, cloud: PointCloud, detection=None) -> None:
    """Write ``cloud`` (any source) as a new LAS/LAZ: point format 0 (LAS 1.4) with
    coordinates on a grid of 1e-6 of the extent, plus ``label``/``saliency`` if a
    ``detection`` is given. Other properties are not kept (a LAS source keeps them all
    with :func:`write_result_las`)."""
    laspy = _laspy()
    pts = cloud.points
    header = laspy.LasHeader(point_format=0, version="1.4")
    lo = pts.min(axis=0)
    ext = float(np.ptp(pts, axis=0).max()) or 1.0
    header.offsets = lo
    header.scales = np.full(3, ext * 1e-6)
    if detection is not None:
        header = _result_header(header)
    compress = os.fspath(path).lower().endswith(".laz")

    def write(out: BinaryIO) -> None:
        with laspy.open(out, mode="w", header=header, do_compress=compress, closefd=False) as writer:
            n = pts.shape[0]
            extra = _result_arrays(detection, n) if detection is not None else {}
            for start in range(0, n, CHUNK_POINTS):
                stop = min(n, start + CHUNK_POINTS)
                rec = laspy.ScaleAwarePointRecord.zeros(stop - start, header=header)
                rec.x, rec.y, rec.z = pts[start:stop, 0], pts[start:stop, 1], pts[start:stop, 2]
                for d, values in extra.items():
                    rec[d] = values[start:stop]
                writer.write_points(rec)

    _atomic_write(path, write)

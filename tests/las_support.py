"""LAS/LAZ test files written by laspy: every kind of dimension, a CRS record, extra bytes."""

from __future__ import annotations

from pathlib import Path

import numpy as np

#: The WKT record (LASF_Projection 2112) the files carry, as bytes.
WKT = b'PROJCS["WGS 84 / UTM zone 33N",GEOGCS["WGS 84"],UNIT["metre",1]]\x00'


def write_scene(path: Path, n: int = 20_000, *, version: str = "1.4", point_format: int = 6,
                seed: int = 0) -> Path:
    """Fandisk scaled to a 100 m scene in UTM coordinates (mm grid), with intensity,
    returns, classification, GPS time (and colours for formats 2, 3, 7, 8), a WKT VLR and
    an extra-bytes dimension with a space in its name."""
    import laspy

    from featdet.mesh import fandisk

    pts = fandisk(n, seed=seed).points * 100 + np.array([500_000.0, 4_000_000.0, 100.0])
    header = laspy.LasHeader(point_format=point_format, version=version)
    header.offsets = np.floor(pts.min(axis=0))
    header.scales = np.array([0.001, 0.001, 0.001])
    header.vlrs.append(laspy.VLR(user_id="LASF_Projection", record_id=2112, description="OGC WKT",
                                 record_data=WKT))
    header.add_extra_dims([laspy.ExtraBytesParams(name="my value", type=np.float32)])
    las = laspy.LasData(header)
    las.x, las.y, las.z = pts[:, 0], pts[:, 1], pts[:, 2]
    rng = np.random.default_rng(seed)
    las.intensity = rng.integers(0, 65535, n, dtype=np.uint16)
    las.classification = rng.integers(0, 20, n).astype(np.uint8)
    las.return_number = rng.integers(1, 4, n).astype(np.uint8)
    las.number_of_returns = np.full(n, 3, dtype=np.uint8)
    if "gps_time" in las.point_format.dimension_names:
        las.gps_time = np.arange(n) * 0.25
    if "red" in las.point_format.dimension_names:
        las.red = rng.integers(0, 65535, n, dtype=np.uint16)
    las["my value"] = rng.random(n).astype(np.float32)
    las.write(str(path))
    return path


def wkt_of(header) -> bytes | None:
    """The raw WKT record of a header (laspy parses the known record types)."""
    for vlr in header.vlrs:
        if vlr.record_id == 2112:
            data = getattr(vlr, "record_data", None)
            if data is None:
                data = vlr.record_data_bytes()
            return bytes(data)
    return None

"""Shared helpers of the featdet.io tests: PLY tables, writers and checks."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import plyfile

from featdet.cloud import PointCloud
from featdet.params import parse_params
from featdet.result import Detection

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"
CUBE = DATA / "pcednet" / "default" / "GT" / "CubeFractal2.ply"

N = 12
PLY_FIELDS = [
    ("x", "f4"), ("y", "f4"), ("z", "f4"),
    ("nx", "f4"), ("ny", "f4"), ("nz", "f4"),
    ("red", "u1"), ("green", "u1"), ("blue", "u1"), ("alpha", "u1"),
    ("intensity", "f8"), ("label", "i4"), ("ring", "u2"), ("flag", "i1"),
]


def vertex_table(n: int = N, seed: int = 0) -> np.ndarray:
    """A structured (n,) array with every PLY scalar type, normals and colours."""
    rng = np.random.default_rng(seed)
    arr = np.empty(n, dtype=PLY_FIELDS)
    for name, code in PLY_FIELDS:
        if code[0] == "f":
            arr[name] = rng.normal(size=n)
        else:
            info = np.iinfo(code)
            arr[name] = rng.integers(info.min, info.max, size=n, endpoint=True)
    return arr


def write_ply(path: Path, table: np.ndarray, *, text=False, byte_order="<", faces=None) -> Path:
    """Write ``table`` as the vertex element with plyfile (an independent writer)."""
    elements = [plyfile.PlyElement.describe(table, "vertex")]
    if faces is not None:
        face = np.empty(len(faces), dtype=[("vertex_indices", "O")])
        face["vertex_indices"] = [np.asarray(f, dtype=np.int32) for f in faces]
        elements.append(plyfile.PlyElement.describe(face, "face"))
    plyfile.PlyData(elements, text=text, byte_order=byte_order).write(str(path))
    return path


def ply_bytes(header_lines: list[str], body: bytes = b"") -> bytes:
    return ("\n".join(["ply", *header_lines, "end_header"]) + "\n").encode() + body


def assert_valid_cloud(cloud: PointCloud) -> None:
    n = len(cloud)
    assert n > 0
    assert cloud.points.dtype == np.float64 and cloud.points.shape == (n, 3)
    assert cloud.points.flags.c_contiguous
    assert np.isfinite(cloud.points).all()
    if cloud.normals is not None:
        assert cloud.normals.dtype == np.float64 and cloud.normals.shape == (n, 3)
    assert {"x", "y", "z"} <= set(cloud.properties)
    for value in cloud.properties.values():
        assert value.shape == (n,)


def make_detection(n: int, normals_estimated: bool = True, seed: int = 1) -> Detection:
    rng = np.random.default_rng(seed)
    normals = rng.normal(size=(n, 3))
    return Detection(
        feature=np.arange(n) % 3 == 1,
        boundary=np.arange(n) % 3 == 2,
        saliency=rng.random(n).astype(np.float32),
        boundary_score=rng.random(n).astype(np.float32),
        normals=normals / np.linalg.norm(normals, axis=1, keepdims=True),
        normals_estimated=normals_estimated,
        params=parse_params().resolve(1.0),
    )


def temp_files(directory: Path) -> list[str]:
    return [p.name for p in directory.iterdir() if p.name.endswith(".tmp")]


XYZ_PROPS = ["property float x", "property float y", "property float z"]
V3 = ["element vertex 1", *XYZ_PROPS]


def vertex_ply(body: bytes, count: int = 1, fmt: str = "ascii", extra: tuple[str, ...] = ()) -> bytes:
    """A PLY with ``count`` vertices of float x y z (+ ``extra`` property lines) and ``body``."""
    return ply_bytes([f"format {fmt} 1.0", f"element vertex {count}", *XYZ_PROPS, *extra], body)

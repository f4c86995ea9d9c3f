"""Tests of featdet.io: reading every format, writing PLY, and refusing bad input."""

from __future__ import annotations

import os
import re
import time
from io import BytesIO
from pathlib import Path

import numpy as np
import plyfile
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from featdet import io
from featdet.cloud import PointCloud
from featdet.errors import CloudFormatError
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


# --------------------------------------------------------------------------- formats


def test_detect_format():
    assert io.detect_format("a/b.PLY") == "ply"
    assert io.detect_format("c.csv") == "csv"
    assert set(io.SUPPORTED_FORMATS) == {".ply", ".xyz", ".txt", ".csv", ".npy", ".npz"}
    with pytest.raises(CloudFormatError, match=r"unsupported format '\.obj'; supported: \.ply"):
        io.detect_format("mesh.obj")


def test_detect_format_sniffs_files_without_extension(tmp_path):
    table = vertex_table()
    write_ply(tmp_path / "upload", table)
    assert io.detect_format(tmp_path / "upload") == "ply"
    assert len(io.read_cloud(tmp_path / "upload")) == N
    (tmp_path / "noext").write_text("1 2 3\n")
    with pytest.raises(CloudFormatError, match="without an extension"):
        io.read_cloud(tmp_path / "noext")
    assert len(io.read_cloud(tmp_path / "noext", format="xyz")) == 1


def test_mesh_files_are_refused(tmp_path):
    path = tmp_path / "mesh.obj"
    path.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    with pytest.raises(CloudFormatError, match=r"unsupported format '\.obj'"):
        io.read_cloud(path)
    with pytest.raises(CloudFormatError, match=r"unsupported format '\.stl'"):
        io.read_cloud(path, format="stl")


# --------------------------------------------------------------------------- PLY round trips


@pytest.mark.parametrize(
    "text, byte_order", [(True, "="), (False, "<"), (False, ">")], ids=["ascii", "binary_le", "binary_be"]
)
def test_ply_round_trip(tmp_path, text, byte_order):
    table = vertex_table()
    cloud = io.read_cloud(write_ply(tmp_path / "c.ply", table, text=text, byte_order=byte_order))
    assert_valid_cloud(cloud)
    assert cloud.source_format == "ply"
    assert list(cloud.properties) == [name for name, _ in PLY_FIELDS]
    for name, code in PLY_FIELDS:
        value = cloud.properties[name]
        assert value.dtype == np.dtype(code)  # original type, native byte order
        assert value.dtype.isnative
        np.testing.assert_array_equal(value, table[name])
    xyz = np.column_stack([table["x"], table["y"], table["z"]]).astype(np.float64)
    np.testing.assert_array_equal(cloud.points, xyz)
    np.testing.assert_array_equal(cloud.normals[:, 2], table["nz"].astype(np.float64))


def test_ply_without_normals(tmp_path):
    table = np.zeros(5, dtype=[("x", "f8"), ("y", "f8"), ("z", "f8")])
    table["x"] = np.arange(5)
    cloud = io.read_cloud(write_ply(tmp_path / "c.ply", table))
    assert cloud.normals is None
    assert cloud.properties["x"].dtype == np.float64


def test_ply_with_faces_after_vertices(tmp_path):
    table = vertex_table(4)
    path = write_ply(tmp_path / "mesh.ply", table, faces=[[0, 1, 2], [0, 2, 3]])
    cloud = io.read_cloud(path)
    assert len(cloud) == 4 and "vertex_indices" not in cloud.properties
    ascii_path = write_ply(tmp_path / "mesh_a.ply", table, faces=[[0, 1, 2]], text=True)
    assert len(io.read_cloud(ascii_path)) == 4


def test_ply_list_element_before_vertices_uses_plyfile(tmp_path):
    # Variable-length rows before the vertices: no fixed offset, the fallback walks them.
    table = vertex_table(3)
    face = np.empty(2, dtype=[("vertex_indices", "O")])
    face["vertex_indices"] = [np.array([0, 1, 2], np.int32), np.array([2, 1, 0, 1], np.int32)]
    elements = [plyfile.PlyElement.describe(face, "face"), plyfile.PlyElement.describe(table, "vertex")]
    plyfile.PlyData(elements, byte_order=">").write(str(tmp_path / "c.ply"))
    cloud = io.read_cloud(tmp_path / "c.ply")
    np.testing.assert_array_equal(cloud.properties["ring"], table["ring"])


@pytest.mark.parametrize("text", [True, False], ids=["ascii", "binary"])
def test_ply_vertex_list_property_is_dropped(tmp_path, text):
    # A list property in the vertex element (not a per-point scalar) is read past, not kept.
    table = np.empty(2, dtype=[("x", "f4"), ("tags", "O"), ("y", "f4"), ("z", "f4")])
    table["x"], table["y"], table["z"] = [1, 2], [3, 4], [5, 6]
    table["tags"] = [np.array([5, 6], np.int32), np.array([7], np.int32)]
    el = plyfile.PlyElement.describe(table, "vertex")
    plyfile.PlyData([el], text=text).write(str(tmp_path / "c.ply"))
    cloud = io.read_cloud(tmp_path / "c.ply")
    assert list(cloud.properties) == ["x", "y", "z"]
    np.testing.assert_array_equal(cloud.points, [[1, 3, 5], [2, 4, 6]])


def test_ply_header_variants(tmp_path):
    # CRLF header, comments and obj_info, spelled type names, trailing newline after the body.
    body = np.array([(1.0, 2.0, 3.0)], dtype="<f4,<f4,<f4").tobytes() + b"\n"
    head = (b"ply\r\nformat binary_little_endian 1.0\r\ncomment made by hand\r\nobj_info x\r\n"
            b"element vertex 1\r\nproperty float32 x\r\nproperty float32 y\r\nproperty float32 z\r\n"
            b"end_header\r\n")
    path = tmp_path / "c.ply"
    path.write_bytes(head + body)
    np.testing.assert_array_equal(io.read_cloud(path).points, [[1.0, 2.0, 3.0]])


def test_ascii_ply_with_crlf_and_no_final_newline(tmp_path):
    path = tmp_path / "c.ply"
    path.write_bytes(vertex_ply(b"1 2 3\r\n\r\n4 5 6", count=2).replace(b"\n", b"\r\n"))
    np.testing.assert_array_equal(io.read_cloud(path).points, [[1, 2, 3], [4, 5, 6]])


# --------------------------------------------------------------------------- text


def test_xyz_columns(tmp_path):
    rng = np.random.default_rng(2)
    xyz = rng.normal(size=(6, 3))
    nrm = rng.normal(size=(6, 3))
    label = np.arange(6) % 2
    cases = {
        3: (xyz, ["x", "y", "z"]),
        4: (np.column_stack([xyz, label]), ["x", "y", "z", "label"]),
        6: (np.column_stack([xyz, nrm]), ["x", "y", "z", "nx", "ny", "nz"]),
        7: (np.column_stack([xyz, nrm, label]), ["x", "y", "z", "nx", "ny", "nz", "label"]),
    }
    for width, (values, names) in cases.items():
        path = tmp_path / f"c{width}.xyz"
        np.savetxt(path, values, fmt="%.17g", header="comment line", comments="# ")
        cloud = io.read_cloud(path)
        assert_valid_cloud(cloud)
        assert list(cloud.properties) == names and cloud.source_format == "xyz"
        np.testing.assert_array_equal(cloud.points, xyz)
        assert (cloud.normals is not None) == (width >= 6)
        if "label" in names:
            assert cloud.properties["label"].dtype == np.int32
            np.testing.assert_array_equal(cloud.properties["label"], label)


def test_txt_comments_blank_lines_and_tabs(tmp_path):
    path = tmp_path / "c.txt"
    path.write_bytes(b"\xef\xbb\xbf# scan 3\n\n1\t2\t3   # first\r\n\n4 5 6\r\n# end\n")
    cloud = io.read_cloud(path)
    np.testing.assert_array_equal(cloud.points, [[1, 2, 3], [4, 5, 6]])
    assert cloud.source_format == "txt"


def test_csv_with_header(tmp_path):
    path = tmp_path / "c.csv"
    path.write_text("x,y,z,nx,ny,nz,label,intensity\n"
                    "0,0,0,0,0,1,1,0.5\n"
                    "1, 0, 0, 0, 1, 0, 2, 0.25\n")
    cloud = io.read_cloud(path)
    assert list(cloud.properties) == ["x", "y", "z", "nx", "ny", "nz", "label", "intensity"]
    assert cloud.properties["label"].dtype == np.int32
    assert cloud.properties["intensity"].dtype == np.float64
    np.testing.assert_array_equal(cloud.normals, [[0, 0, 1], [0, 1, 0]])
    assert cloud.source_format == "csv"


def test_header_names_any_order_and_cloudcompare_style(tmp_path):
    path = tmp_path / "c.txt"
    path.write_text("//X,Y,Z,R,G,B\n1,2,3,255,0,0\n4,5,6,0,255,0\n")
    cloud = io.read_cloud(path)
    assert list(cloud.properties) == ["x", "y", "z", "R", "G", "B"]
    path.write_text("label z y x\n7 3 2 1\n")
    cloud = io.read_cloud(path)
    np.testing.assert_array_equal(cloud.points, [[1, 2, 3]])
    assert list(cloud.properties) == ["label", "z", "y", "x"]


# --------------------------------------------------------------------------- NPY / NPZ


@pytest.mark.parametrize("width", [3, 6, 7])
def test_npy_plain(tmp_path, width):
    arr = np.random.default_rng(3).normal(size=(8, width)).astype(np.float32)
    np.save(tmp_path / "c.npy", arr)
    cloud = io.read_cloud(tmp_path / "c.npy")
    assert_valid_cloud(cloud)
    assert cloud.source_format == "npy"
    assert all(v.dtype == np.float32 for v in cloud.properties.values())
    np.testing.assert_array_equal(cloud.points, arr[:, :3].astype(np.float64))
    assert (cloud.normals is not None) == (width >= 6)


def test_npy_fortran_order(tmp_path):
    arr = np.asfortranarray(np.arange(12, dtype=np.float64).reshape(4, 3))
    np.save(tmp_path / "c.npy", arr)
    np.testing.assert_array_equal(io.read_cloud(tmp_path / "c.npy").points, arr)


def test_npy_structured(tmp_path):
    # Big-endian fields, as a file written on another machine would have.
    table = vertex_table(7).astype([(n, c if c in ("u1", "i1") else ">" + c) for n, c in PLY_FIELDS])
    np.save(tmp_path / "c.npy", table)
    cloud = io.read_cloud(tmp_path / "c.npy")
    assert list(cloud.properties) == [n for n, _ in PLY_FIELDS]
    for name, code in PLY_FIELDS:
        assert cloud.properties[name].dtype == np.dtype(code)
        np.testing.assert_array_equal(cloud.properties[name], table[name])
    assert cloud.normals is not None


def test_npz(tmp_path):
    rng = np.random.default_rng(4)
    points = rng.normal(size=(9, 3))
    normals = rng.normal(size=(9, 3)).astype(np.float32)
    np.savez(tmp_path / "c.npz", points=points, normals=normals,
             ring=np.arange(9, dtype=np.uint16), spacing=np.float64(0.1), grid=np.zeros((2, 2)))
    cloud = io.read_cloud(tmp_path / "c.npz")
    assert list(cloud.properties) == ["x", "y", "z", "nx", "ny", "nz", "ring"]
    assert cloud.properties["ring"].dtype == np.uint16
    assert cloud.properties["nx"].dtype == np.float32
    np.testing.assert_array_equal(cloud.points, points)
    np.testing.assert_array_equal(cloud.normals, normals.astype(np.float64))
    np.savez_compressed(tmp_path / "d.npz", points=points)
    assert io.read_cloud(tmp_path / "d.npz").normals is None


def test_returned_arrays_are_writable_copies(tmp_path):
    np.savez(tmp_path / "c.npz", points=np.zeros((3, 3)), ring=np.arange(3))
    cloud = io.read_cloud(tmp_path / "c.npz")
    assert all(v.flags.writeable and v.flags.owndata for v in cloud.properties.values())


# --------------------------------------------------------------------------- writing


def test_write_cloud_ply_round_trip(tmp_path):
    table = vertex_table()
    cloud = io.read_cloud(write_ply(tmp_path / "in.ply", table, byte_order=">"))
    io.write_cloud_ply(tmp_path / "out.ply", cloud, {"score": np.linspace(0, 1, N)})
    data = plyfile.PlyData.read(str(tmp_path / "out.ply"))
    assert data.byte_order == "<" and not data.text
    vertex = data["vertex"].data
    assert list(vertex.dtype.names) == [n for n, _ in PLY_FIELDS] + ["score"]
    for name, code in PLY_FIELDS:
        assert vertex.dtype[name] == np.dtype(code).newbyteorder("<")
        np.testing.assert_array_equal(vertex[name], table[name])
    again = io.read_cloud(tmp_path / "out.ply")
    assert [v.dtype for v in again.properties.values()][:len(PLY_FIELDS)] == [
        v.dtype for v in cloud.properties.values()]


def test_write_cloud_ply_converts_types_ply_lacks(tmp_path):
    cloud = PointCloud.from_arrays(
        np.arange(9.0).reshape(3, 3),
        normals=np.eye(3),
        small=np.array([1, 2, 3], dtype=np.int64),
        huge=np.array([0, 1, 2**40], dtype=np.int64),
        mask=np.array([True, False, True]),
        half=np.array([0.5, 1, 2], dtype=np.float16),
    )
    io.write_cloud_ply(tmp_path / "c.ply", cloud)
    vertex = plyfile.PlyData.read(str(tmp_path / "c.ply"))["vertex"].data
    assert vertex.dtype["small"] == np.dtype("<i4")
    assert vertex.dtype["huge"] == np.dtype("<f8") and vertex["huge"][2] == 2**40
    assert vertex.dtype["mask"] == np.dtype("u1") and list(vertex["mask"]) == [1, 0, 1]
    assert vertex.dtype["half"] == np.dtype("<f4")


def test_write_cloud_ply_fills_missing_coordinates_and_normals(tmp_path):
    cloud = PointCloud(np.arange(6.0).reshape(2, 3), np.eye(3)[:2], {"w": np.array([1, 2], np.uint8)})
    io.write_cloud_ply(tmp_path / "c.ply", cloud)
    again = io.read_cloud(tmp_path / "c.ply")
    assert list(again.properties) == ["x", "y", "z", "nx", "ny", "nz", "w"]
    np.testing.assert_array_equal(again.points, cloud.points)
    assert again.properties["nx"].dtype == np.float32


@pytest.mark.parametrize(
    "extra, fragment",
    [
        ({"bad name": np.zeros(3)}, "property name 'bad name' is not valid"),
        ({"short": np.zeros(2)}, r"property 'short' has shape \(2,\); expected \(3,\)"),
        ({"z2": np.zeros(3, dtype=complex)}, "PLY cannot store"),
    ],
)
def test_write_cloud_ply_refuses_bad_properties(tmp_path, extra, fragment):
    cloud = PointCloud.from_arrays(np.zeros((3, 3)))
    with pytest.raises(CloudFormatError, match=fragment):
        io.write_cloud_ply(tmp_path / "c.ply", cloud, extra)
    assert list(tmp_path.iterdir()) == []  # nothing written, not even a temp file


def test_write_result_ply(tmp_path):
    cloud = io.read_cloud(write_ply(tmp_path / "in.ply", vertex_table()))
    det = make_detection(N)
    io.write_result_ply(tmp_path / "out.ply", cloud, det)
    assert temp_files(tmp_path) == []
    data = plyfile.PlyData.read(str(tmp_path / "out.ply"))
    assert data.byte_order == "<" and not data.text
    vertex = data["vertex"].data
    # Input properties kept in order (normals and colours replaced in place), results appended.
    assert list(vertex.dtype.names) == [n for n, _ in PLY_FIELDS] + [
        "scalar_label", "scalar_saliency", "scalar_boundary"]
    types = {name: vertex.dtype[name].str for name in vertex.dtype.names}
    assert types["scalar_label"] == "|u1"
    assert types["scalar_saliency"] == types["scalar_boundary"] == "<f4"
    assert types["nx"] == types["ny"] == types["nz"] == "<f4"
    assert types["red"] == types["green"] == types["blue"] == types["alpha"] == "|u1"
    assert types["intensity"] == "<f8" and types["ring"] == "<u2" and types["flag"] == "|i1"
    labels = det.labels
    np.testing.assert_array_equal(vertex["scalar_label"], labels)
    np.testing.assert_array_equal(vertex["scalar_saliency"], det.saliency)
    np.testing.assert_array_equal(vertex["scalar_boundary"], det.boundary_score)
    np.testing.assert_array_equal(vertex["nx"], det.normals[:, 0].astype(np.float32))
    rgb = np.column_stack([vertex["red"], vertex["green"], vertex["blue"]])
    np.testing.assert_array_equal(rgb[labels == 0], np.tile([200, 200, 200], ((labels == 0).sum(), 1)))
    np.testing.assert_array_equal(rgb[labels == 1], np.tile([220, 30, 30], ((labels == 1).sum(), 1)))
    np.testing.assert_array_equal(rgb[labels == 2], np.tile([30, 90, 230], ((labels == 2).sum(), 1)))
    np.testing.assert_array_equal(vertex["alpha"], cloud.properties["alpha"])
    np.testing.assert_array_equal(vertex["x"], cloud.properties["x"])
    np.testing.assert_array_equal(vertex["intensity"], cloud.properties["intensity"])


def test_write_result_ply_adds_normals_and_colours(tmp_path):
    cloud = PointCloud.from_arrays(np.random.default_rng(5).normal(size=(6, 3)), label=np.arange(6))
    io.write_result_ply(tmp_path / "out.ply", cloud, make_detection(6))
    names = plyfile.PlyData.read(str(tmp_path / "out.ply"))["vertex"].data.dtype.names
    assert list(names) == ["x", "y", "z", "label", "nx", "ny", "nz", "red", "green", "blue",
                           "scalar_label", "scalar_saliency", "scalar_boundary"]


def test_write_result_ply_keeps_input_normals_when_not_estimated(tmp_path):
    cloud = io.read_cloud(write_ply(tmp_path / "in.ply", vertex_table()))
    io.write_result_ply(tmp_path / "out.ply", cloud, make_detection(N, normals_estimated=False))
    vertex = plyfile.PlyData.read(str(tmp_path / "out.ply"))["vertex"].data
    np.testing.assert_array_equal(vertex["nx"], cloud.properties["nx"])


def test_write_result_ply_checks_lengths(tmp_path):
    cloud = PointCloud.from_arrays(np.zeros((4, 3)))
    with pytest.raises(CloudFormatError, match="detection labels has shape"):
        io.write_result_ply(tmp_path / "out.ply", cloud, make_detection(5))


def test_atomic_write(tmp_path, monkeypatch):
    target = tmp_path / "out.ply"
    cloud = PointCloud.from_arrays(np.zeros((3, 3)))
    target.write_bytes(b"previous")
    os.chmod(target, 0o640)
    io.write_cloud_ply(target, cloud)
    assert temp_files(tmp_path) == [] and sorted(p.name for p in tmp_path.iterdir()) == ["out.ply"]
    assert (target.stat().st_mode & 0o777) == 0o640  # permissions of the replaced file kept
    before = target.read_bytes()

    def crash(src, dst):
        raise OSError("disk full")

    monkeypatch.setattr(io.os, "replace", crash)
    with pytest.raises(OSError, match="disk full"):
        io.write_cloud_ply(target, PointCloud.from_arrays(np.ones((5, 3))))
    assert target.read_bytes() == before  # never half-written
    assert temp_files(tmp_path) == [] and [p.name for p in tmp_path.iterdir()] == ["out.ply"]


def test_new_file_mode_follows_umask(tmp_path):
    io.write_cloud_ply(tmp_path / "new.ply", PointCloud.from_arrays(np.zeros((1, 3))))
    mask = os.umask(0o022)
    os.umask(mask)
    assert ((tmp_path / "new.ply").stat().st_mode & 0o777) == 0o666 & ~mask


# --------------------------------------------------------------------------- errors

XYZ_PROPS = ["property float x", "property float y", "property float z"]
V3 = ["element vertex 1", *XYZ_PROPS]


def vertex_ply(body: bytes, count: int = 1, fmt: str = "ascii", extra: tuple[str, ...] = ()) -> bytes:
    """A PLY with ``count`` vertices of float x y z (+ ``extra`` property lines) and ``body``."""
    return ply_bytes([f"format {fmt} 1.0", f"element vertex {count}", *XYZ_PROPS, *extra], body)


BLE = "binary_little_endian"
ERROR_CASES = [
    ("empty.ply", b"", "empty file"),
    ("empty.xyz", b"", "empty file"),
    ("empty.npy", b"", "empty file"),
    ("magic.ply", b"plx\nformat ascii 1.0\n", "not a PLY file: missing 'ply' magic"),
    ("noend.ply", b"ply\nformat ascii 1.0\nelement vertex 1\n", "no 'end_header' line"),
    ("longhead.ply", b"ply\nformat ascii 1.0\ncomment " + b"a" * 70000 + b"\n",
     "no 'end_header' line in its first 65536 bytes"),
    ("nofmt.ply", ply_bytes(V3, b"0 0 0\n"), "PLY header has no 'format' line"),
    ("fmt.ply", ply_bytes(["format binary_middle_endian 1.0", *V3]), "unsupported PLY format"),
    ("ver.ply", ply_bytes(["format ascii 2.0", *V3]), "unsupported PLY version '2.0'"),
    ("kw.ply", ply_bytes(["format ascii 1.0", "elements vertex 1"]), "line 3: unknown keyword 'elements'"),
    ("count.ply", ply_bytes(["format ascii 1.0", "element vertex -1"]), "malformed element line"),
    ("orphan.ply", ply_bytes(["format ascii 1.0", "property float x"]), "property before any element"),
    ("novertex.ply", ply_bytes(["format ascii 1.0"]), "no 'vertex' element"),
    ("faces.ply", ply_bytes(["format ascii 1.0", "element face 1", "property list uchar int vertex_indices"],
                            b"3 0 1 2\n"), "no 'vertex' element (elements: face)"),
    ("zero.ply", vertex_ply(b"", count=0, fmt=BLE), "'vertex' element is empty"),
    ("noz.ply", ply_bytes(["format ascii 1.0", "element vertex 1", "property float x", "property float y"],
                          b"0 0\n"), "vertex element has no 'z' property"),
    ("listx.ply", ply_bytes(["format ascii 1.0", "element vertex 1", "property list uchar float x",
                             "property float y", "property float z"], b"1 0 0 0\n"),
     "property 'x' is a list property; point coordinates must be scalars"),
    ("type.ply", vertex_ply(b"0 0 0 0\n", extra=("property uint64 red",)),
     "property 'red' has unsupported type 'uint64'"),
    ("dup.ply", vertex_ply(b"", extra=("property float x",)), "two properties named 'x'"),
    ("short.ply", vertex_ply(b"\0" * 20, count=3, fmt=BLE),
     "PLY header declares 3 vertices but the file holds only 20 bytes of data (expected at least 36)"),
    ("trail.ply", vertex_ply(b"\0" * 24, fmt=BLE), "PLY body holds 12 bytes more than the header declares"),
    ("lines.ply", vertex_ply(b"0 0 0\n1 1 1\n"), "PLY body has 2 lines, more than"),
    ("fewlines.ply", vertex_ply(b"0 0 0\n\n\n\n\n\n\n\n", count=2),
     "PLY body has 1 lines, fewer than the 2 vertices"),
    ("width.ply", vertex_ply(b"0 0      \n"), "PLY vertex 0 (line 8) has 2 values, expected 3"),
    ("word.ply", vertex_ply(b"0 zero 0\n"), "line 8, column 2: 'zero' is not a number"),
    ("uchar.ply", vertex_ply(b"0 0 0 300\n", extra=("property uchar red",)),
     "line 9: value 300 of property 'red' does not fit its type uchar"),
    ("nan.ply", vertex_ply(b"0 0 0\n1 nan 2\n", count=2),
     "coordinates contain NaN or infinite values (first at point 1, line 9)"),
    ("cols.xyz", b"0 0 0\n1 1 1\n2 2 2\n\n2 2\n", "line 5 has 2 columns, expected 3 as on line 1"),
    ("cols2.xyz", b"# c\n0 0\n", "line 2 has 2 columns, expected 3 to 7"),
    ("cols5.xyz", b"0 0 0 0 0\n", "line 1 has 5 columns; without a header line"),
    ("header.csv", b"x,y,z\n1,2,3\n1,2\n", "line 3 has 2 columns, expected 3 (from the header on line 1)"),
    ("noz.csv", b"x,y,w\n1,2,3\n", "header on line 1 has no 'z' column"),
    ("twice.csv", b"x,y,z,X\n1,2,3,4\n", "names column 'x' twice"),
    ("comma.csv", b"1,2,,3\n", "line 1 has 3 values but 3 commas (empty field?)"),
    ("word.xyz", b"1 2 3\n4 five 6\n", "line 2, column 2: 'five' is not a number"),
    ("glued.xyz", b"1 2 3\n4 1.5.5 6\n", "line 2, column 2: '1.5.5' is not a number"),
    ("onlyhead.csv", b"x,y,z\n", "no data lines, only a header"),
    ("semicolon.csv", b"x;y;z\n1;2;3\n", "has no 'x' column (separate columns with spaces, tabs or commas)"),
    ("hex.xyz", b"0x1 2 3\n", "line 1, column 1: '0x1' is not a number"),
    ("onlycomments.txt", b"# nothing\n# here\n", "the file holds no data lines"),
    ("inf.xyz", b"0 0 0\n1 1 1\n1 inf 1\n",
     "coordinates contain NaN or infinite values (first at point 2, line 3)"),
    ("nrm.xyz", b"0 0 0 0 0 nan\n", "normals contain NaN or infinite values (first at point 0"),
    ("bad.npy", b"\x93NUMPY garbage", "invalid NPY header"),
    ("notzip.npz", b"PK\x03\x04 garbage", "NPZ"),
]


@pytest.mark.parametrize("name, content, fragment", ERROR_CASES, ids=[c[0] for c in ERROR_CASES])
def test_error_messages(tmp_path, name, content, fragment):
    path = tmp_path / name
    path.write_bytes(content)
    with pytest.raises(CloudFormatError) as info:
        io.read_cloud(path)
    assert fragment in str(info.value)


def test_npy_shape_errors(tmp_path):
    np.save(tmp_path / "a.npy", np.zeros((4, 5)))
    with pytest.raises(CloudFormatError, match=r"NPY array has shape \(4, 5\)"):
        io.read_cloud(tmp_path / "a.npy")
    np.save(tmp_path / "b.npy", np.array(["a", "b"]))
    with pytest.raises(CloudFormatError, match="NPY array has shape"):
        io.read_cloud(tmp_path / "b.npy")
    np.save(tmp_path / "c.npy", np.zeros(3, dtype=[("x", "f8"), ("y", "f8")]))
    with pytest.raises(CloudFormatError, match="structured NPY array has no 'z' field"):
        io.read_cloud(tmp_path / "c.npy")
    np.save(tmp_path / "d.npy", np.array([1, "a"], dtype=object), allow_pickle=True)
    with pytest.raises(CloudFormatError, match="holds Python objects"):
        io.read_cloud(tmp_path / "d.npy")
    np.save(tmp_path / "e.npy", np.array([[0, np.nan, 0]]))
    with pytest.raises(CloudFormatError, match="first at point 0"):
        io.read_cloud(tmp_path / "e.npy")


def test_npz_errors(tmp_path):
    np.savez(tmp_path / "a.npz", xyz=np.zeros((3, 3)))
    with pytest.raises(CloudFormatError, match=r"NPZ file has no 'points' array \(arrays: xyz\)"):
        io.read_cloud(tmp_path / "a.npz")
    np.savez(tmp_path / "b.npz", points=np.zeros((3, 2)))
    with pytest.raises(CloudFormatError, match=r"NPZ array 'points' has shape \(3, 2\)"):
        io.read_cloud(tmp_path / "b.npz")
    np.savez(tmp_path / "c.npz", points=np.zeros((3, 3)), normals=np.zeros((2, 3)))
    with pytest.raises(CloudFormatError, match=r"NPZ array 'normals' has shape \(2, 3\)"):
        io.read_cloud(tmp_path / "c.npz")
    np.savez(tmp_path / "d.npz", points=np.zeros((3, 3)), x=np.zeros(3))
    with pytest.raises(CloudFormatError, match="clashes with the coordinates"):
        io.read_cloud(tmp_path / "d.npz")


def test_missing_file(tmp_path):
    with pytest.raises(CloudFormatError, match="cannot read the file"):
        io.read_cloud(tmp_path / "nope.ply")


def test_errors_chain_their_cause(tmp_path):
    (tmp_path / "bad.npy").write_bytes(b"\x93NUMPY\x01\x00garbage")
    with pytest.raises(CloudFormatError) as info:
        io.read_cloud(tmp_path / "bad.npy")
    assert info.value.__cause__ is not None


# --------------------------------------------------------------------------- size limits


def huge_ply(path: Path, count: int, fmt: str = "binary_little_endian") -> Path:
    path.write_bytes(ply_bytes([f"format {fmt} 1.0", f"element vertex {count}", "property float x",
                                "property float y", "property float z"], b"\0" * 1234))
    return path


@pytest.mark.parametrize("fmt", ["binary_little_endian", "binary_big_endian", "ascii"])
def test_huge_declared_count_is_refused_from_the_header(tmp_path, monkeypatch, fmt):
    path = huge_ply(tmp_path / "huge.ply", 10**12, fmt)
    size = path.stat().st_size

    # Prove nothing past the header is read or allocated: any body reader fails the test.
    def forbidden(*args, **kwargs):
        raise AssertionError("the body must not be read")

    monkeypatch.setattr(io.np, "fromfile", forbidden)
    monkeypatch.setattr(io, "_Lines", forbidden)
    start = time.perf_counter()
    with pytest.raises(CloudFormatError) as info:
        io.read_cloud(path)
    assert time.perf_counter() - start < 1.0
    message = str(info.value)
    assert "PLY header declares 1000000000000 vertices but the file holds only 1234 bytes" in message
    assert size - 1234 < io.PLY_HEADER_LIMIT


def test_huge_count_in_another_element(tmp_path):
    path = tmp_path / "c.ply"
    path.write_bytes(ply_bytes(["format binary_little_endian 1.0", *V3, f"element face {10**12}",
                                "property list uchar int vertex_indices"], b"\0" * 12))
    with pytest.raises(CloudFormatError, match="declares 1 vertices and 1000000000000 'face' elements"):
        io.read_cloud(path)


def test_max_points(tmp_path):
    path = huge_ply(tmp_path / "c.ply", 12_000_000)
    with pytest.raises(CloudFormatError, match="cloud has 12000000 points, more than the limit of 5000000"):
        io.read_cloud(path, max_points=5_000_000)
    np.savetxt(tmp_path / "c.xyz", np.zeros((11, 3)))
    with pytest.raises(CloudFormatError, match="cloud has 11 points, more than the limit of 10"):
        io.read_cloud(tmp_path / "c.xyz", max_points=10)
    assert len(io.read_cloud(tmp_path / "c.xyz", max_points=11)) == 11
    np.save(tmp_path / "c.npy", np.zeros((11, 3)))
    with pytest.raises(CloudFormatError, match="cloud has 11 points"):
        io.read_cloud(tmp_path / "c.npy", max_points=10)
    np.savez(tmp_path / "c.npz", points=np.zeros((11, 3)))
    with pytest.raises(CloudFormatError, match="cloud has 11 points"):
        io.read_cloud(tmp_path / "c.npz", max_points=10)
    with pytest.raises(ValueError, match="max_points"):
        io.read_cloud(tmp_path / "c.npz", max_points=0)


def test_forged_npy_shape_is_refused_before_allocation(tmp_path):
    header = {"descr": "<f8", "fortran_order": False, "shape": (10**12, 3)}
    with open(tmp_path / "c.npy", "wb") as f:
        np.lib.format.write_array_header_1_0(f, header)
        f.write(b"\0" * 48)
    expected = r"declares shape \(1000000000000, 3\) \(24000000000000 bytes\) but holds only 48 bytes"
    with pytest.raises(CloudFormatError, match=expected):
        io.read_cloud(tmp_path / "c.npy")


# --------------------------------------------------------------------------- fuzzing


def _valid_plys() -> list[bytes]:
    """Small valid PLYs: ASCII, LE, BE; faces after the vertices; faces before them (plyfile path)."""
    vertex = plyfile.PlyElement.describe(vertex_table(5, seed=9), "vertex")
    face = np.empty(2, dtype=[("vertex_indices", "O")])
    face["vertex_indices"] = [np.array([0, 1, 2], np.int32), np.array([2, 3, 4, 0], np.int32)]
    face = plyfile.PlyElement.describe(face, "face")
    variants = [([vertex], True, "="), ([vertex], False, "<"), ([vertex], False, ">"),
                ([vertex, face], True, "="), ([vertex, face], False, "<"), ([face, vertex], False, ">")]
    out = []
    for elements, text, order in variants:
        buf = BytesIO()
        plyfile.PlyData(elements, text=text, byte_order=order).write(buf)
        out.append(buf.getvalue())
    return out


VALID_PLYS = _valid_plys()
# The file path from tmp_path is overwritten by every example, so sharing it is fine.
SETTINGS = settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])


def _check_read(path: Path) -> None:
    try:
        cloud = io.read_cloud(path)
    except CloudFormatError:
        return
    assert_valid_cloud(cloud)


@SETTINGS
@given(content=st.binary(max_size=600), ext=st.sampled_from(io.SUPPORTED_FORMATS))
def test_random_bytes_never_crash(tmp_path, content, ext):
    path = tmp_path / f"fuzz{ext}"
    path.write_bytes(content)
    _check_read(path)


@SETTINGS
@given(
    base=st.sampled_from(VALID_PLYS),
    edits=st.lists(
        st.tuples(st.sampled_from(["flip", "insert", "delete", "truncate"]),
                  st.floats(0, 1, exclude_max=True), st.integers(0, 255)),
        min_size=1, max_size=4,
    ),
)
def test_mutated_ply_never_crashes(tmp_path, base, edits):
    data = bytearray(base)
    for kind, where, byte in edits:
        if not data:
            break
        # Bias half of the edits into the header, where they matter most.
        end = data.find(b"end_header")
        span = end + 10 if end > 0 and byte % 2 else len(data)
        i = int(where * span) % len(data)
        if kind == "flip":
            data[i] = byte
        elif kind == "insert":
            data.insert(i, byte)
        elif kind == "delete":
            del data[i]
        else:
            del data[i:]
    path = tmp_path / "fuzz.ply"
    path.write_bytes(bytes(data))
    _check_read(path)


@SETTINGS
@given(base=st.sampled_from(VALID_PLYS), count=st.integers(0, 10**20))
def test_any_declared_count_never_crashes(tmp_path, base, count):
    path = tmp_path / "fuzz.ply"
    path.write_bytes(base.replace(b"element vertex 5", f"element vertex {count}".encode(), 1))
    _check_read(path)


# --------------------------------------------------------------------------- real data and speed


@pytest.mark.skipif(not CUBE.exists(), reason=f"PCEDNet sample not found at {CUBE}")
def test_pcednet_cube_fractal():
    cloud = io.read_cloud(CUBE)
    assert len(cloud) == 7212
    assert cloud.normals is not None
    for name in ("red", "green", "blue", "alpha"):
        assert cloud.properties[name].dtype == np.uint8
    assert_valid_cloud(cloud)


@pytest.mark.slow
def test_million_line_text_is_fast(tmp_path):
    values = np.random.default_rng(0).normal(size=(1_000_000, 7))
    np.savetxt(tmp_path / "big.xyz", values, fmt="%.6f")
    start = time.perf_counter()
    cloud = io.read_cloud(tmp_path / "big.xyz")
    assert time.perf_counter() - start < 5.0
    assert len(cloud) == 1_000_000


# -- inspect_cloud: the header checks alone ------------------------------------------
def _clouds_on_disk(tmp_path):
    pts = np.random.default_rng(0).random((50, 3))
    cloud = PointCloud(pts)
    io.write_cloud_ply(tmp_path / "c.ply", cloud)
    np.save(tmp_path / "c.npy", pts)
    np.savez(tmp_path / "c.npz", points=pts, label=np.arange(50))
    np.savetxt(tmp_path / "c.xyz", pts)
    return tmp_path


def test_inspect_cloud_declares_what_read_cloud_reads(tmp_path):
    d = _clouds_on_disk(tmp_path)
    for name in ("c.ply", "c.npy", "c.npz"):
        info = io.inspect_cloud(d / name)
        assert info.points == len(io.read_cloud(d / name)) == 50, name
        assert info.data_bytes >= 50 * 3 * 4, name
    assert io.inspect_cloud(d / "c.npz").data_bytes >= 50 * 3 * 8 + 50 * 8  # every member counts
    assert io.inspect_cloud(d / "c.xyz") is None  # text declares no count
    assert io.inspect_cloud(d / "c.npy", "npy").points == 50


@pytest.mark.parametrize("name, content", [
    ("empty.ply", b""),
    ("junk.ply", b"\x00\x01garbage"),
    ("huge.ply", ply_bytes(["format binary_little_endian 1.0", "element vertex 1000000000000",
                            "property float x", "property float y", "property float z"], b"\0" * 12)),
    ("noz.ply", ply_bytes(["format ascii 1.0", "element vertex 1", "property float x",
                           "property float y"], b"0 0\n")),
    ("bad.npy", b"\x93NUMPY\x01\x00garbage"),
    ("bad.npz", b"PK\x03\x04 not a zip"),
])
def test_inspect_cloud_refuses_a_bad_header_as_read_cloud_does(tmp_path, name, content):
    path = tmp_path / name
    path.write_bytes(content)
    with pytest.raises(CloudFormatError) as by_read:
        io.read_cloud(path)
    with pytest.raises(CloudFormatError) as by_inspect:
        io.inspect_cloud(path)
    assert str(by_inspect.value) == str(by_read.value)


def test_inspect_cloud_refuses_wrong_npy_layouts(tmp_path):
    np.save(tmp_path / "a.npy", np.zeros((10, 5)))
    np.save(tmp_path / "b.npy", np.zeros(10, dtype=[("x", "f8"), ("y", "f8")]))
    np.savez(tmp_path / "c.npz", points=np.zeros((10, 2)))
    for name, message in [("a.npy", "expected a numeric"), ("b.npy", "has no 'z' field"),
                          ("c.npz", "expected a numeric (N, 3) array")]:
        with pytest.raises(CloudFormatError, match=re.escape(message)):
            io.inspect_cloud(tmp_path / name)

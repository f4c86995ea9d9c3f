"""Tests of featdet.io: format detection, error messages, size limits and inspect_cloud
(the per-format readers and the PLY writer: test_io_ply, test_io_text, test_io_npy;
fuzzing: test_io_fuzz)."""

from __future__ import annotations

import re
import time
from pathlib import Path

import numpy as np
import pytest

from featdet import io
from featdet.cloud import PointCloud
from featdet.errors import CloudFormatError

from io_support import CUBE, N, V3, XYZ_PROPS, assert_valid_cloud, ply_bytes, vertex_ply, vertex_table, write_ply


# --------------------------------------------------------------------------- formats


def test_detect_format():
    assert io.detect_format("a/b.PLY") == "ply"
    assert io.detect_format("c.csv") == "csv"
    assert set(io.SUPPORTED_FORMATS) == {".ply", ".xyz", ".txt", ".csv", ".npy", ".npz", ".las", ".laz"}
    assert io.detect_format("scan.LAZ") == "laz"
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

# --------------------------------------------------------------------------- errors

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

    monkeypatch.setattr(np, "fromfile", forbidden)
    monkeypatch.setattr(io.ply, "_Lines", forbidden)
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

# --------------------------------------------------------------------------- real data and speed


@pytest.mark.skipif(not CUBE.exists(), reason=f"PCEDNet sample not found at {CUBE}")
def test_pcednet_cube_fractal():
    cloud = io.read_cloud(CUBE)
    assert len(cloud) == 7212
    assert cloud.normals is not None
    for name in ("red", "green", "blue", "alpha"):
        assert cloud.properties[name].dtype == np.uint8
    assert_valid_cloud(cloud)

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

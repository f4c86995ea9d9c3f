"""Tests of featdet.io.ply: reading every PLY variant, and writing clouds and results."""

from __future__ import annotations

import os

import numpy as np
import plyfile
import pytest

from featdet import io
from featdet.cloud import PointCloud
from featdet.errors import CloudFormatError

from io_support import N, PLY_FIELDS, assert_valid_cloud, make_detection, temp_files, vertex_ply, vertex_table, write_ply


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


@pytest.mark.parametrize("text, byte_order", [(True, "="), (False, "<"), (False, ">")],
                         ids=["ascii", "binary_le", "binary_be"])
def test_ply_of_xyz_doubles(tmp_path, text, byte_order):
    """x y z doubles alone (what featdet writes for bare coordinates): binary rows are read
    straight into the points, whose columns the properties are (the coordinates held once)."""
    rng = np.random.default_rng(3)
    table = np.zeros(7, dtype=[("x", "f8"), ("y", "f8"), ("z", "f8")])
    for axis in "xyz":
        table[axis] = rng.normal(size=7) * 1e3
    cloud = io.read_cloud(write_ply(tmp_path / "c.ply", table, text=text, byte_order=byte_order))
    assert_valid_cloud(cloud)
    np.testing.assert_array_equal(cloud.points, np.column_stack([table[a] for a in "xyz"]))
    assert cloud.points.dtype.isnative and cloud.points.flags.c_contiguous and cloud.points.flags.writeable
    for j, axis in enumerate("xyz"):
        value = cloud.properties[axis]
        assert value.dtype == np.float64 and value.dtype.isnative
        np.testing.assert_array_equal(value, table[axis])
        if not text:
            assert np.shares_memory(value, cloud.points)
    table["y"][2] = np.nan
    with pytest.raises(CloudFormatError, match="NaN"):
        io.read_cloud(write_ply(tmp_path / "bad.ply", table, text=text, byte_order=byte_order))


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


def test_write_result_ply_in_blocks_is_the_whole_table(tmp_path, monkeypatch):
    """The rows packed a block at a time (here 5 of N): the same file as in one block."""
    from featdet.io import ply

    cloud = io.read_cloud(write_ply(tmp_path / "in.ply", vertex_table()))
    det = make_detection(N)
    io.write_result_ply(tmp_path / "one.ply", cloud, det)
    monkeypatch.setattr(ply, "WRITE_ROWS", 5)
    io.write_result_ply(tmp_path / "blocks.ply", cloud, det)
    assert (tmp_path / "blocks.ply").read_bytes() == (tmp_path / "one.ply").read_bytes()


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


"""Tests of featdet.io.text: XYZ, TXT and CSV clouds."""

from __future__ import annotations

import time

import numpy as np
import pytest

from featdet import io

from io_support import assert_valid_cloud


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

@pytest.mark.slow
def test_million_line_text_is_fast(tmp_path):
    values = np.random.default_rng(0).normal(size=(1_000_000, 7))
    np.savetxt(tmp_path / "big.xyz", values, fmt="%.6f")
    start = time.perf_counter()
    cloud = io.read_cloud(tmp_path / "big.xyz")
    assert time.perf_counter() - start < 5.0
    assert len(cloud) == 1_000_000


"""Tests of featdet.io.npy: NPY and NPZ clouds."""

from __future__ import annotations

import numpy as np
import pytest

from featdet import io

from io_support import PLY_FIELDS, assert_valid_cloud, vertex_table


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


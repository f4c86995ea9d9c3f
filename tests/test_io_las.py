"""LAS/LAZ: reading (chunked), header checks, labelled results that keep every point,
dimension and header record; round trips through the library and the CLI."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

laspy = pytest.importorskip("laspy")

import featdet  # noqa: E402
from featdet import io  # noqa: E402
from featdet.errors import CloudFormatError  # noqa: E402
from featdet.io import las as las_io  # noqa: E402

sys.path.insert(0, str(Path(__file__).parent))
from las_support import WKT, wkt_of, write_scene  # noqa: E402

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def scene_laz(tmp_path_factory) -> Path:
    return write_scene(tmp_path_factory.mktemp("las") / "scene.laz")


@pytest.mark.parametrize("version, point_format, ext", [("1.4", 6, "laz"), ("1.4", 7, "las"), ("1.2", 3, "las"),
                                                        ("1.2", 1, "laz")])
def test_read_keeps_coordinates_and_every_dimension(tmp_path, version, point_format, ext):
    path = write_scene(tmp_path / f"s.{ext}", 3_000, version=version, point_format=point_format)
    ref = laspy.read(str(path))
    cloud = io.read_cloud(path)
    assert cloud.source_format == ext and len(cloud) == 3_000
    np.testing.assert_array_equal(cloud.points, np.c_[ref.x, ref.y, ref.z])
    for name in ref.point_format.dimension_names:
        if name in ("X", "Y", "Z"):
            continue
        key = name.replace(" ", "_")
        np.testing.assert_array_equal(cloud.properties[key], np.asarray(ref[name]), err_msg=name)
    info = io.inspect_cloud(path)
    assert info.points == 3_000


def test_chunked_read_equals_one_chunk(tmp_path, monkeypatch, scene_laz):
    whole = io.read_cloud(scene_laz)
    monkeypatch.setattr(las_io, "CHUNK_POINTS", 777)  # 26 chunks
    chunked = io.read_cloud(scene_laz)
    np.testing.assert_array_equal(whole.points, chunked.points)
    assert whole.properties.keys() == chunked.properties.keys()
    for k in whole.properties:
        np.testing.assert_array_equal(whole.properties[k], chunked.properties[k])


def _check_result(src: Path, out: Path, detection) -> None:
    a, b = laspy.read(str(src)), laspy.read(str(out))
    assert b.header.version == a.header.version
    assert b.header.point_format.id == a.header.point_format.id
    np.testing.assert_array_equal(b.header.scales, a.header.scales)
    np.testing.assert_array_equal(b.header.offsets, a.header.offsets)
    assert wkt_of(b.header) == wkt_of(a.header) == WKT
    assert len(b.points) == len(a.points)
    for name in a.point_format.dimension_names:  # raw values, in input order
        np.testing.assert_array_equal(np.asarray(b[name]), np.asarray(a[name]), err_msg=name)
    assert b.label.dtype == np.uint8 and b.saliency.dtype == np.float32
    np.testing.assert_array_equal(b.label, detection.labels)
    np.testing.assert_array_equal(b.saliency, detection.saliency)


@pytest.mark.parametrize("ext", ["las", "laz"])
def test_result_copies_the_source_and_adds_label_and_saliency(tmp_path, monkeypatch, ext):
    src = write_scene(tmp_path / f"in.{ext}", 8_000, point_format=6 if ext == "laz" else 3,
                      version="1.4" if ext == "laz" else "1.2")
    cloud = io.read_cloud(src)
    det = featdet.detect(cloud)
    assert det.feature.sum() > 100
    monkeypatch.setattr(las_io, "CHUNK_POINTS", 3_000)  # the copy streams in chunks
    out = tmp_path / f"out.{ext}"
    io.write_result(out, cloud, det, source=src)
    _check_result(src, out, det)
    # Read back: a featdet result can be detected again; its label/saliency are replaced.
    again = io.read_cloud(out)
    np.testing.assert_array_equal(again.properties["label"], det.labels)
    out2 = tmp_path / f"out2.{ext}"
    io.write_result(out2, again, det, source=out)
    b = laspy.read(str(out2))
    assert list(b.point_format.extra_dimension_names).count("label") == 1
    np.testing.assert_array_equal(b.label, det.labels)


def test_any_cloud_can_be_written_as_laz(tmp_path):
    from featdet.cloud import PointCloud
    from featdet.mesh import fandisk

    cloud = PointCloud.from_arrays(fandisk(5_000, seed=1).points)
    det = featdet.detect(cloud)
    out = tmp_path / "new.laz"
    io.write_result(out, cloud, det)
    b = laspy.read(str(out))
    np.testing.assert_allclose(np.c_[b.x, b.y, b.z], cloud.points, atol=float(b.header.scales.max()))
    np.testing.assert_array_equal(b.label, det.labels)


def test_truncated_las_is_refused_from_its_header(tmp_path):
    src = write_scene(tmp_path / "in.las", 4_000)
    data = src.read_bytes()
    cut = tmp_path / "cut.las"
    cut.write_bytes(data[: len(data) - 5_000])
    with pytest.raises(CloudFormatError, match="truncated LAS file: the header declares 4,000 points"):
        io.inspect_cloud(cut)
    with pytest.raises(CloudFormatError, match="truncated"):
        io.read_cloud(cut)


def test_truncated_laz_is_refused_from_its_chunk_table(tmp_path, scene_laz):
    data = scene_laz.read_bytes()
    cut = tmp_path / "cut.laz"
    cut.write_bytes(data[: len(data) // 2])
    with pytest.raises(CloudFormatError, match="truncated LAZ file: its chunk table"):
        io.inspect_cloud(cut)


def truncated_laz_without_chunk_table(src: Path, dest: Path) -> Path:
    """``src`` cut in half, its chunk-table offset -1 (as a streaming writer leaves it):
    the header cannot tell, the decompressor finds out."""
    data = bytearray(src.read_bytes())
    start = laspy.open(str(src)).header.offset_to_point_data
    data[start: start + 8] = np.int64(-1).tobytes()
    dest.write_bytes(bytes(data[: len(data) // 2]))
    return dest


def test_truncated_laz_body_fails_with_the_readers_message(tmp_path, scene_laz):
    bad = truncated_laz_without_chunk_table(scene_laz, tmp_path / "bad.laz")
    assert io.inspect_cloud(bad).points == 20_000  # the header alone looks fine
    with pytest.raises(CloudFormatError, match="cannot parse the LAZ file: .+"):
        io.read_cloud(bad)


def test_garbage_and_limits(tmp_path, scene_laz):
    junk = tmp_path / "junk.las"
    junk.write_bytes(b"LASF" + bytes(300))
    with pytest.raises(CloudFormatError, match="LAS"):
        io.read_cloud(junk)
    with pytest.raises(CloudFormatError, match="more than the limit of 1000"):
        io.read_cloud(scene_laz, max_points=1000)
    noext = tmp_path / "scan"
    noext.write_bytes(write_scene(tmp_path / "x.las", 500).read_bytes())
    assert io.detect_format(noext) == "las"


def _cli(*args: str) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    return subprocess.run([sys.executable, "-m", "featdet.cli", *args], capture_output=True, text=True,
                          env=env, timeout=600)


@pytest.mark.parametrize("ext", ["laz", "las"])
def test_cli_round_trip(tmp_path, scene_laz, ext):
    src = scene_laz if ext == "laz" else write_scene(tmp_path / "in.las", 20_000)
    out = tmp_path / f"out.{ext}"
    r = _cli("detect", str(src), "-o", str(out), "--json", "--no-progress")
    assert r.returncode == 0, r.stderr
    report = json.loads(r.stdout)
    det = featdet.detect(io.read_cloud(src))
    assert report["counts"]["feature"] == int(det.feature.sum()) > 0
    _check_result(src, out, det)


def test_cli_tiled_laz_equals_untiled(tmp_path, scene_laz):
    out = tmp_path / "tiled.laz"
    r = _cli("detect", str(scene_laz), "-o", str(out), "--tile-points", "5000", "--json", "--no-progress")
    assert r.returncode == 0, r.stderr
    assert "tiles" in json.loads(r.stdout)["timings"]
    det = featdet.detect(io.read_cloud(scene_laz))
    # crease_faces fits a face spanning tiles to each tile's part: a few labels near its lines
    # differ (docs/method.md, crease_faces in tiles); without it every label is the untiled one.
    assert np.mean(laspy.read(str(out)).label == det.labels) >= 0.998
    exact = tmp_path / "tiled_exact.laz"
    r = _cli("detect", str(scene_laz), "-o", str(exact), "--tile-points", "5000", "--crease-faces", "false",
             "--no-progress")
    assert r.returncode == 0, r.stderr
    det = featdet.detect(io.read_cloud(scene_laz), {"crease_faces": False})
    np.testing.assert_array_equal(laspy.read(str(exact)).label, det.labels)


def test_a_points_only_read_streams_the_coordinates_and_the_kept_dimensions(tmp_path):
    from featdet.io import read_cloud

    path = write_scene(tmp_path / "scene.laz", 3_000)
    full = read_cloud(path)
    slim = read_cloud(path, keep={"classification", "my value"})
    np.testing.assert_array_equal(slim.points, full.points)
    assert set(slim.properties) == {"x", "y", "z", "classification", "my_value"}
    np.testing.assert_array_equal(slim.properties["classification"], full.properties["classification"])
    np.testing.assert_array_equal(slim.properties["my_value"], full.properties["my_value"])
    assert set(read_cloud(path, keep=()).properties) == {"x", "y", "z"}

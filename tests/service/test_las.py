"""LAS/LAZ through the service (real server): upload checks, labelled LAZ results, tiles."""

from __future__ import annotations

import io
import sys
from pathlib import Path

import numpy as np
import pytest
from svc_helpers import assert_problem, submit, wait_for

laspy = pytest.importorskip("laspy")

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from las_support import WKT, wkt_of, write_scene  # noqa: E402
from test_io_las import truncated_laz_without_chunk_table  # noqa: E402


@pytest.fixture(scope="module")
def scene(tmp_path_factory) -> Path:
    return write_scene(tmp_path_factory.mktemp("svc-las") / "scene.laz", 20_000)


def _labels(client, job_id: str) -> np.ndarray:
    r = client.get(f"/jobs/{job_id}/results", params={"format": "npy"})
    assert r.status_code == 200, r.text
    return np.load(io.BytesIO(r.content))


def test_laz_upload_gives_a_labelled_laz(client, scene, tmp_path):
    r = submit(client, scene)
    assert r.status_code == 201, r.text
    info = wait_for(client, r.json()["jobID"], timeout=180)
    assert info["status"] == "successful", info
    job = info["jobID"]
    assert any(link["href"].endswith("format=laz") and link["type"] == "application/vnd.laszip"
               for link in info["links"])
    r = client.get(f"/jobs/{job}/results", params={"format": "laz"})
    assert r.status_code == 200 and r.headers["content-type"] == "application/vnd.laszip"
    assert r.headers["content-disposition"].endswith('.laz"')
    out = tmp_path / "result.laz"
    out.write_bytes(r.content)
    a, b = laspy.read(str(scene)), laspy.read(str(out))
    for name in a.point_format.dimension_names:
        np.testing.assert_array_equal(np.asarray(b[name]), np.asarray(a[name]), err_msg=name)
    np.testing.assert_array_equal(b.header.scales, a.header.scales)
    np.testing.assert_array_equal(b.header.offsets, a.header.offsets)
    assert wkt_of(b.header) == WKT
    labels = _labels(client, job)
    np.testing.assert_array_equal(b.label, labels)
    assert (labels == 1).sum() > 100
    # The PLY keeps the LAS dimensions as properties too; LAS is not offered for a LAZ input.
    body = assert_problem(client.get(f"/jobs/{job}/results", params={"format": "las"}), 404,
                          "format-not-available", "format")
    assert "LAZ" in body["detail"] or "laz" in body["detail"]


def test_tiled_job_labels_equal_untiled(client, scene):
    # Without crease_faces every tiled label is the untiled one; with it (the default) the tiles'
    # faces are fitted to each tile's part: the measured agreement (tests/test_tiling.py).
    off = {"crease_faces": False}
    params = ({}, {"tile_points": 5_000}, off, {"tile_points": 5_000, **off})
    jobs = [submit(client, scene, params=p).json()["jobID"] for p in params]
    for job in jobs:
        assert wait_for(client, job, timeout=180)["status"] == "successful"
    timings = client.get(f"/jobs/{jobs[1]}/results").json()["timings"]
    assert "tiles" in timings
    np.testing.assert_array_equal(_labels(client, jobs[2]), _labels(client, jobs[3]))
    assert (_labels(client, jobs[0]) == _labels(client, jobs[1])).mean() >= 0.99


def test_truncated_las_is_refused_before_queueing(client, tmp_path):
    data = write_scene(tmp_path / "in.las", 5_000).read_bytes()
    body = assert_problem(submit(client, filename="cut.las", content=data[:-3_000]), 422, "invalid-cloud", "file")
    assert "truncated LAS file" in body["detail"]


def test_tiling_with_a_sign_dependent_weight_is_refused(client, scene):
    body = assert_problem(submit(client, scene, params={"tile_points": 5_000, "weight": "bilateral"}), 422,
                          "invalid-parameter")
    assert "tile_points" in body["detail"]


def test_laz_body_truncated_fails_the_job_with_the_readers_message(client, scene, tmp_path):
    bad = truncated_laz_without_chunk_table(scene, tmp_path / "bad.laz")
    r = submit(client, bad)
    assert r.status_code == 201, r.text
    info = wait_for(client, r.json()["jobID"], timeout=120)
    assert info["status"] == "failed" and "cannot parse the LAZ file" in info["message"], info

"""featdet-reconstruct on a live server: described, executed, progress per round, both meshes, bad input."""

from __future__ import annotations

import base64

import numpy as np
import pytest
from svc_helpers import SAMPLE, submit, wait_for

pytest.importorskip("pymeshlab", reason="the reconstruct extra (PyMeshLab) is not installed")

from featdet import synthetic  # noqa: E402
from featdet.applications.reconstruct import ReconstructParams  # noqa: E402
from featdet.mesh import is_watertight, read_obj  # noqa: E402

FAST = {"depth": 6, "iterations": 3}
# The sample cube has 2904 points: too few for the default thinned sample to close the
# mesh at depth 6 (tests/test_reconstruct.py); all of them do.
ALL = {**FAST, "source": "all"}


def test_description_lists_the_options_and_both_meshes(client):
    d = client.get("/processes/featdet-reconstruct").json()
    assert set(ReconstructParams.model_fields) <= set(d["inputs"])
    assert d["inputs"]["source"]["schema"]["enum"] == ["features", "features+sample", "all"]
    assert {"mesh", "mesh_obj"} <= set(d["outputs"])


def test_job_writes_a_watertight_mesh_as_ply_and_obj(client, tmp_path):
    r = submit(client, params=ALL, process="featdet-reconstruct")
    assert r.status_code == 201, r.text
    job_id = r.json()["jobID"]
    info = wait_for(client, job_id, timeout=240)
    assert info["status"] == "successful", info
    doc = client.get(f"/jobs/{job_id}/results").json()
    assert doc["mesh"]["watertight"] and doc["mesh"]["iterations"] >= 1, doc["mesh"]
    assert doc["options"]["source"] == "all" and doc["process"] == "featdet-reconstruct"
    obj = tmp_path / "mesh.obj"
    obj.write_bytes(client.get(f"/jobs/{job_id}/results", params={"format": "obj"}).content)
    v, f = read_obj(obj)
    assert len(f) == doc["mesh"]["faces"] and is_watertight(f)
    ply = client.get(f"/jobs/{job_id}/results", params={"format": "ply"}).content
    assert ply.startswith(b"ply\nformat binary_little_endian 1.0\n") and f"element face {len(f)}".encode() in ply
    assert "Reconstruction finished" in info["message"]


def test_a_cloud_without_features_fails_with_the_reason(client, tmp_path):
    plane = tmp_path / "plane.npy"
    np.save(plane, synthetic.plane(3000, seed=0).points)
    r = submit(client, path=plane, params=FAST, process="featdet-reconstruct")
    assert r.status_code == 201, r.text
    info = wait_for(client, r.json()["jobID"], timeout=120)
    assert info["status"] == "failed" and "no feature points" in info["message"], info
    assert client.get("/ready").status_code == 200  # the worker survived


def test_bad_options_are_refused_before_queueing(client):
    r = submit(client, params={"depth": 40}, process="featdet-reconstruct")
    assert r.status_code == 422 and "depth" in r.text


def test_ogc_execute_returns_the_mesh_by_reference(client, tmp_path):
    cloud = {"value": base64.b64encode(SAMPLE.read_bytes()).decode("ascii"), "mediaType": "application/x-ply"}
    r = client.post("/processes/featdet-reconstruct/execution", timeout=240, json={
        "inputs": {"cloud": cloud, **ALL}, "outputs": {"mesh_obj": {"transmissionMode": "reference"}}})
    assert r.status_code == 200, r.text
    doc = r.json()
    assert set(doc) == {"mesh_obj"} and doc["mesh_obj"]["type"] == "model/obj"
    obj = tmp_path / "mesh.obj"
    obj.write_bytes(client.get(doc["mesh_obj"]["href"]).content)
    assert is_watertight(read_obj(obj)[1])

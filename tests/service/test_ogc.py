"""OGC API - Processes - Part 1: Core on a live server: OWSLib as the client, the three
processes on the sample cube, the OGC exception types, inputs by reference."""

from __future__ import annotations

import base64
import io
import time

import httpx
import numpy as np
import pytest
from svc_helpers import SAMPLE, SAMPLE_POINTS, SLOW, assert_problem, served, submit, wait_for

from featdet.params import DetectParams
from service.processes import PROCESSES

owslib_processes = pytest.importorskip("owslib.ogcapi.processes", reason="OWSLib is in the test extra")

OGC = "http://www.opengis.net/def/exceptions/ogcapi-processes-1/1.0/"
CLOUD = {"value": base64.b64encode(SAMPLE.read_bytes()).decode("ascii"), "mediaType": "application/x-ply",
         "encoding": "base64"}


@pytest.fixture(scope="module")
def ogc_server(tmp_path_factory):
    """A fresh `featdet serve` that may fetch inputs from its own loopback host."""
    yield from served(tmp_path_factory, "ogc", {"FEATDET_FETCH_ALLOW": "127.0.0.1"})


@pytest.fixture
def ogc(ogc_server):
    with httpx.Client(base_url=ogc_server.url, timeout=60) as c:
        yield c


def owslib_wait(api, job_id: str, timeout: float = 120.0) -> dict:
    deadline = time.monotonic() + timeout
    while (info := api._request(path=f"jobs/{job_id}"))["status"] in ("accepted", "running"):
        assert time.monotonic() < deadline, info
        time.sleep(0.2)
    return info


def test_owslib_lists_describes_executes_and_dismisses(ogc_server, ogc):
    api = owslib_processes.Processes(ogc_server.url)
    rels = {link["rel"] for link in api.links}
    assert {"self", "service-desc", "http://www.opengis.net/def/rel/ogc/1.0/conformance",
            "http://www.opengis.net/def/rel/ogc/1.0/processes",
            "http://www.opengis.net/def/rel/ogc/1.0/job-list"} <= rels
    assert any(c.endswith("/conf/core") for c in api.conformance()["conformsTo"])
    listed = {p["id"]: p for p in api.processes()}
    assert set(listed) == {"featdet-detect", "featdet-segment", "featdet-lines", "featdet-reconstruct"}
    for p in listed.values():
        assert "async-execute" in p["jobControlOptions"] and p["version"] and p["links"]
        assert set(p["outputTransmission"]) == {"value", "reference"}

    results = {}
    for pid, inputs in (("featdet-detect", {"truth": "label"}), ("featdet-segment", {}), ("featdet-lines", {})):
        described = api.process(pid)
        assert described["id"] == pid and "cloud" in described["inputs"] and described["outputs"]
        media = {s["contentMediaType"] for s in described["inputs"]["cloud"]["schema"]["oneOf"]}
        assert "application/x-ply" in media
        info = api.execute(pid, {"cloud": CLOUD, **inputs}, async_=True)
        assert info["status"] in ("accepted", "running") and info["processID"] == pid
        location = api.response_headers["Location"]
        assert location == f"/jobs/{info['jobID']}"
        assert owslib_wait(api, info["jobID"])["status"] == "successful"
        results[pid] = (info["jobID"], api._request(path=f"jobs/{info['jobID']}/results"))

    # Detection: the labels equal the multipart path's on the same file.
    job_id, doc = results["featdet-detect"]
    r = submit(ogc, params={"truth": "label"})
    multipart = ogc.get(f"/jobs/{wait_for(ogc, r.json()['jobID'])['jobID']}/results").json()
    assert doc["labels"] == multipart["labels"] and len(doc["labels"]) == SAMPLE_POINTS
    assert doc["summary"]["value"]["metrics"] == multipart["metrics"] and doc["summary"]["mediaType"] == "application/json"
    assert doc["cloud"]["href"].endswith(f"/jobs/{job_id}/results?format=ply")
    assert ogc.get(doc["cloud"]["href"]).content == ogc.get(f"/jobs/{r.json()['jobID']}/results?format=ply").content

    # Segmentation: the cube's 6 faces, each region on one face plane.
    job_id, doc = results["featdet-segment"]
    segments = np.array(doc["segments"])
    assert doc["summary"]["value"]["regions"] == 6 and sorted(set(segments.tolist())) == list(range(6))
    points = _sample_points()
    lo, hi = points.min(axis=0), points.max(axis=0)
    faces = set()
    for region in range(6):
        p = points[segments == region]
        on = [(axis, side) for axis in range(3) for side, v in ((0, lo[axis]), (1, hi[axis]))
              if np.mean(np.abs(p[:, axis] - v) < 0.05 * (hi[axis] - lo[axis])) > 0.9]
        assert len(on) == 1, (region, on)
        faces.add(on[0])
    assert len(faces) == 6
    npy = np.load(io.BytesIO(ogc.get(f"/jobs/{job_id}/results?format=npy").content))
    assert npy.tolist() == segments.tolist()

    # Feature lines: the 12 edges' total length within 50 %.
    job_id, doc = results["featdet-lines"]
    geometry = doc["lines"]["value"]
    assert geometry["type"] == "MultiLineString" and doc["lines"]["mediaType"] == "application/geo+json"
    total = sum(np.linalg.norm(np.diff(np.array(line), axis=0), axis=1).sum() for line in geometry["coordinates"])
    edges = 4 * float((hi - lo).sum())
    assert 0.5 * edges <= total <= 1.5 * edges, (total, edges)
    assert abs(total - doc["summary"]["value"]["total_length"]) < 1e-6 * edges
    obj = ogc.get(doc["obj"]["href"])
    assert obj.headers["content-type"].startswith("model/obj")
    assert sum(line.startswith("l ") for line in obj.text.splitlines()) == len(geometry["coordinates"])
    gj = ogc.get(f"/jobs/{job_id}/results?format=geojson").json()
    assert gj["type"] == "Feature" and gj["geometry"] == geometry

    # Dismiss: a finished job and its results are gone.
    for job_id, _ in results.values():
        info = api._request(method="DELETE", path=f"jobs/{job_id}")
        assert info["status"] == "dismissed"
        assert_problem(ogc.get(f"/jobs/{job_id}/results"), 404, "no-such-job")


def _sample_points() -> np.ndarray:
    import featdet

    return featdet.read_cloud(SAMPLE).points


def test_segmented_cloud_has_scalar_segment(ogc, tmp_path):
    import featdet

    r = submit(ogc, params={"min_size": 40}, process="featdet-segment")
    assert r.status_code == 201, r.text
    assert r.json()["processID"] == "featdet-segment"
    job = wait_for(ogc, r.json()["jobID"])
    assert job["status"] == "successful", job
    out = tmp_path / "seg.ply"
    out.write_bytes(ogc.get(f"/jobs/{job['jobID']}/results?format=ply").content)
    cloud = featdet.read_cloud(out)
    legacy = ogc.get(f"/jobs/{job['jobID']}/results").json()  # POST /jobs: featdet's document by default
    assert legacy["options"]["min_size"] == 40 and legacy["regions"] == 6
    assert cloud.properties["scalar_segment"].tolist() == legacy["segments"]
    outputs = ogc.get(f"/jobs/{job['jobID']}/results", params={"format": "outputs"}).json()
    assert outputs["segments"] == legacy["segments"] and "href" in outputs["cloud"]


def test_synchronous_execution_and_output_selection(ogc):
    # No Prefer header and a small cloud: executed synchronously, 200 and the outputs document.
    r = ogc.post("/processes/featdet-detect/execution", json={
        "inputs": {"cloud": CLOUD, "alpha": {"value": 0.1}, "alpha_mode": "fixed"},
        "outputs": {"labels": {"transmissionMode": "reference"}, "cloud": {"transmissionMode": "value"}}})
    assert r.status_code == 200, r.text
    doc = r.json()
    assert set(doc) == {"labels", "cloud"}
    assert doc["labels"]["type"] == "application/x-npy"
    labels = np.load(io.BytesIO(ogc.get(doc["labels"]["href"]).content))
    assert labels.shape == (SAMPLE_POINTS,)
    ply = base64.b64decode(doc["cloud"]["value"])
    assert doc["cloud"]["encoding"] == "base64" and ply.startswith(b"ply\n")
    job = ogc.get(r.headers["location"]).json()
    assert job["status"] == "successful"
    assert ogc.get(f"{r.headers['location']}/results?format=ply").content == ply
    featdet_doc = ogc.get(f"{r.headers['location']}/results", params={"format": "json"}).json()
    assert featdet_doc["labels"] == labels.tolist() and featdet_doc["parameters"]["alpha"] == 0.1


def test_process_description_inputs_equal_the_parameter_model(ogc):
    """Every DetectParams field (and each process's own parameters, and truth) is an input
    whose schema is the model's own field schema."""
    model = DetectParams.model_json_schema()
    assert "$defs" not in model  # plain field schemas: comparable one by one
    for pid, process in PROCESSES.items():
        desc = ogc.get(f"/processes/{pid}").json()
        own = process.options.model_json_schema()
        names = set(DetectParams.model_fields) | set(process.options.model_fields) | {"truth", "cloud"}
        assert set(desc["inputs"]) == names, pid
        for name, field in [*model["properties"].items(), *own.get("properties", {}).items()]:
            got = desc["inputs"][name]
            assert got["description"] == field["description"], name
            assert got["schema"] == {k: v for k, v in field.items() if k not in ("title", "description")}, name
            assert got["minOccurs"] == 0 and got["maxOccurs"] == 1


def test_every_ogc_exception_type(ogc):
    assert_problem(ogc.get("/processes/no-such"), 404, "no-such-process")
    assert_problem(ogc.post("/processes/no-such/execution", json={"inputs": {"cloud": CLOUD}}), 404,
                   "no-such-process")
    body = assert_problem(ogc.get("/jobs/no-such-job"), 404, "no-such-job")
    assert body["type"] == OGC + "no-such-job"
    assert_problem(ogc.get("/jobs/no-such-job/results"), 404, "no-such-job")
    assert_problem(ogc.delete("/jobs/no-such-job"), 404, "no-such-job")
    r = ogc.post("/processes/featdet-detect/execution", json={"inputs": {"cloud": CLOUD, **SLOW}},
                 headers={"Prefer": "respond-async"})
    assert r.status_code == 201 and r.headers["preference-applied"] == "respond-async"
    job_id = r.json()["jobID"]
    body = assert_problem(ogc.get(f"/jobs/{job_id}/results"), 404, "result-not-ready")
    assert body["type"] == OGC + "result-not-ready"
    info = ogc.delete(f"/jobs/{job_id}").json()
    assert info["status"] == "dismissed"
    assert_problem(ogc.get(f"/jobs/{job_id}/results"), 404, "job-dismissed")


@pytest.mark.parametrize("request_body, status, kind, field", [
    ({"inputs": {"cloud": CLOUD, "alpha": 7}}, 422, "invalid-parameter", "inputs.alpha"),
    ({"inputs": {"cloud": CLOUD, "colour": 1}}, 422, "invalid-parameter", "inputs.colour"),
    ({"inputs": {"cloud": CLOUD, "truth": ""}}, 422, "invalid-parameter", "inputs.truth"),
    ({"inputs": {"alpha": 0.1}}, 422, "invalid-parameter", "inputs.cloud"),
    ({"inputs": {"cloud": {**CLOUD, "value": "%%%"}}}, 422, "invalid-parameter", "inputs.cloud"),
    ({"inputs": {"cloud": {**CLOUD, "mediaType": "image/png"}}}, 415, "unsupported-format", "inputs.cloud"),
    ({"inputs": {"cloud": {**CLOUD, "value": base64.b64encode(b"not a cloud").decode()}}}, 422,
     "invalid-cloud", "file"),
    ({"inputs": {"cloud": CLOUD}, "outputs": {"nope": {}}}, 422, "invalid-parameter", "outputs.nope"),
    ({"inputs": {"cloud": CLOUD}, "response": "raw"}, 422, "invalid-request", "response"),
    ({"inputs": {"cloud": CLOUD}, "extra": 1}, 422, "invalid-request", "extra"),
    ([1, 2], 422, "invalid-request", "body"),
])
def test_bad_execute_requests_are_refused_before_queueing(ogc, request_body, status, kind, field):
    before = ogc.get("/jobs", params={"limit": 1}).json()["numberMatched"]
    assert_problem(ogc.post("/processes/featdet-detect/execution", json=request_body), status, kind, field)
    assert ogc.get("/jobs", params={"limit": 1}).json()["numberMatched"] == before
    assert_problem(ogc.post("/processes/featdet-detect/execution", content=b"{}",
                            headers={"content-type": "text/plain"}), 415, "invalid-upload")


def test_segment_parameters_are_validated(ogc):
    r = ogc.post("/processes/featdet-segment/execution", json={"inputs": {"cloud": CLOUD, "max_angle": 0}})
    detail = assert_problem(r, 422, "invalid-parameter", "inputs.max_angle")["detail"]
    assert detail == "The 'max_angle' parameter must be a number in (0, 90]. Got 0 instead."
    # A detection-only job has no segment parameters.
    assert_problem(submit(ogc, params={"min_size": 5}), 422, "invalid-parameter", "params.min_size")
    assert_problem(submit(ogc, process="featdet-nope"), 422, "invalid-parameter", "process")
    r = submit(ogc)
    job = wait_for(ogc, r.json()["jobID"])
    body = assert_problem(ogc.get(f"/jobs/{job['jobID']}/results", params={"format": "obj"}), 404, "not-found")
    assert "ply" in body["detail"]


def test_inputs_by_reference_only_from_allowed_hosts(ogc_server, ogc, client):
    href = {"href": f"{ogc_server.url}/samples/cube.ply"}
    # The shared server allows no host: references are refused (no SSRF).
    r = client.post("/processes/featdet-detect/execution", json={"inputs": {"cloud": href}})
    assert "FEATDET_FETCH_ALLOW" in assert_problem(r, 422, "reference-not-allowed", "inputs.cloud")["detail"]
    # This one allows 127.0.0.1 (any port), over http(s) only, and no other name for it.
    for bad in (f"http://localhost:{ogc_server.port}/samples/cube.ply", f"file:///etc/passwd",
                f"ftp://127.0.0.1:{ogc_server.port}/x.ply"):
        r = ogc.post("/processes/featdet-detect/execution", json={"inputs": {"cloud": {"href": bad}}})
        assert_problem(r, 422, "reference-not-allowed", "inputs.cloud")
    r = ogc.post("/processes/featdet-detect/execution", json={"inputs": {"cloud": {
        "href": f"{ogc_server.url}/samples/missing.ply"}}})
    assert "HTTP 404" in assert_problem(r, 422, "reference-failed", "inputs.cloud")["detail"]
    r = ogc.post("/processes/featdet-detect/execution", json={"inputs": {"cloud": href, "truth": "label"}},
                 headers={"Prefer": "respond-async"})
    assert r.status_code == 201, r.text
    assert wait_for(ogc, r.json()["jobID"])["status"] == "successful"
    doc = ogc.get(r.headers["location"] + "/results").json()
    assert len(doc["labels"]) == SAMPLE_POINTS and doc["summary"]["value"]["metrics"]["f1"] > 0.5


def test_landing_links_resolve(ogc):
    landing = ogc.get("/").json()
    for link in landing["links"]:
        r = ogc.get(link["href"])
        assert r.status_code == 200, link
        assert r.headers["content-type"].split(";")[0] in (link["type"].split(";")[0], "application/json"), link


def test_job_list_filters_by_process(ogc):
    r = submit(ogc, process="featdet-lines")
    job_id = r.json()["jobID"]
    page = ogc.get("/jobs", params={"processID": "featdet-lines", "type": "process", "limit": 1000}).json()
    assert job_id in {j["jobID"] for j in page["jobs"]}
    assert {j["processID"] for j in page["jobs"]} == {"featdet-lines"}
    assert "processID=featdet-lines" in page["links"][0]["href"]
    others = ogc.get("/jobs", params={"processID": "featdet-segment", "limit": 1000}).json()
    assert job_id not in {j["jobID"] for j in others["jobs"]}
    assert_problem(ogc.get("/jobs", params={"type": "nope"}), 422, "invalid-request", "query.type.0")
    wait_for(ogc, job_id)


def test_upload_without_extension_is_read_by_its_declared_media_type(ogc):
    """POST /jobs declares the file part's media types; a part named without a known
    extension is read by its Content-Type (the extension wins when there is one)."""
    body = SAMPLE.read_bytes()
    r = ogc.post("/jobs", files={"file": ("cloud", body, "application/x-ply")})
    assert r.status_code == 201, r.text
    assert wait_for(ogc, r.json()["jobID"])["status"] == "successful"
    assert_problem(ogc.post("/jobs", files={"file": ("cloud", body, "image/png")}), 415, "unsupported-format", "file")

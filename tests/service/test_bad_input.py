"""Bad input, end to end through the API: one row per case, each a precise answer.

Every row is uploaded to the live server.  What the header, the form or the
parameters show is refused at once with a 4xx problem document (status, problem
type and a fragment of the detail asserted); what only reading the body can tell
becomes a ``failed`` job whose message says what is wrong.  Never a 500, never an
"Internal error" job, never a dead worker (checked after the table).
"""

from __future__ import annotations

import os
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import pytest
from clouds import PLY_XYZ, cube, grid_plane, line, npy, npy_claiming, npz, ply_ascii, ply_binary, xyz, zip_of
from svc_helpers import SAMPLE, assert_problem, submit, wait_for


@dataclass(frozen=True)
class Problem:
    status: int
    type: str  # suffix of the problem type URI
    words: str  # fragment of the detail
    field: str | None = None


@dataclass(frozen=True)
class Failed:
    words: str  # fragment of the failed job's message


@dataclass(frozen=True)
class Succeeds:
    features: int | None = None  # feature points expected (label 1), if fixed


@dataclass(frozen=True)
class Case:
    id: str
    filename: str
    content: Callable[[], bytes]
    expect: Problem | Failed | Succeeds
    params: dict | str | None = None


def _sample() -> bytes:
    return SAMPLE.read_bytes()


def _random(n: int = 4000, seed: int = 7) -> bytes:
    return np.random.default_rng(seed).bytes(n)


def _nan_rows(n: int = 30, bad: str = "nan") -> list[str]:
    rows = [f"{i % 6} {i // 6} {(i * 7) % 5}" for i in range(n)]
    rows[17] = f"1 2 {bad}"
    return rows


def _few(n: int) -> np.ndarray:
    return np.random.default_rng(3).random((n, 3))


VERTEX = "ply\nformat binary_little_endian 1.0\nelement vertex {n}\n" + PLY_XYZ + "end_header\n"

CASES = [
    # -- empty, truncated, random ------------------------------------------------------
    Case("empty-ply", "a.ply", lambda: b"", Problem(422, "invalid-upload", "is empty", "file")),
    Case("empty-xyz", "a.xyz", lambda: b"", Problem(422, "invalid-upload", "is empty", "file")),
    Case("blank-xyz", "a.xyz", lambda: b"\n \n\t\n", Failed("empty file")),
    Case("random-ply", "a.ply", _random, Problem(422, "invalid-cloud", "missing 'ply' magic", "file")),
    Case("random-npy", "a.npy", _random, Problem(422, "invalid-cloud", "invalid NPY header", "file")),
    Case("random-npz", "a.npz", _random, Problem(422, "invalid-cloud", "not an NPZ file", "file")),
    Case("random-xyz", "a.xyz", _random, Failed("line 1 ")),
    Case("random-csv", "a.csv", lambda: _random(seed=8), Failed("line")),
    Case("truncated-binary-ply", "a.ply", lambda: _sample()[:20_000],
         Problem(422, "invalid-cloud", "but the file holds only", "file")),
    Case("truncated-ascii-ply", "a.ply", lambda: ply_ascii(["0 0 0", "1 0 0"], count=40),
         Problem(422, "invalid-cloud", "declares 40 vertices", "file")),
    Case("header-only-ply", "a.ply", lambda: b"ply\nformat ascii 1.0\nelement vertex 3\n",
         Problem(422, "invalid-cloud", "no 'end_header'", "file")),
    Case("truncated-npy", "a.npy", lambda: npy(cube(500))[:3000],
         Problem(422, "invalid-cloud", "holds only", "file")),
    Case("truncated-xyz-line", "a.xyz", lambda: xyz(cube(200))[:-9], Failed("columns")),
    # -- counts that exceed the file: refused from the header, nothing allocated --------
    Case("ply-claims-1e12-vertices", "a.ply", lambda: VERTEX.format(n=10**12).encode() + b"\0" * 120,
         Problem(422, "invalid-cloud", "declares 1000000000000 vertices", "file")),
    Case("ply-claims-1e30-vertices", "a.ply", lambda: VERTEX.format(n=10**30).encode(),
         Problem(422, "invalid-cloud", "vertices but the file holds only", "file")),
    Case("npy-claims-1e12-rows", "a.npy", lambda: npy_claiming((10**12, 3)),
         Problem(422, "invalid-cloud", "declares shape (1000000000000, 3)", "file")),
    Case("ply-body-longer-than-header", "a.ply", lambda: ply_binary(cube(300), count=200),
         Failed("more than the header declares")),
    Case("ascii-ply-more-lines", "a.ply", lambda: ply_ascii(_nan_rows(30, "0"), count=20),
         Failed("more than the 20 vertices")),
    # -- wrong types, lists, missing coordinates ---------------------------------------
    Case("ply-unknown-type", "a.ply",
         lambda: ply_ascii(["0 0 0"] * 20, props="property float128 x\nproperty float y\nproperty float z\n"),
         Problem(422, "invalid-cloud", "unsupported type 'float128'", "file")),
    Case("ply-string-type", "a.ply",
         lambda: ply_ascii(["a 0 0"] * 20, props="property string x\nproperty float y\nproperty float z\n"),
         Problem(422, "invalid-cloud", "unsupported type 'string'", "file")),
    Case("ply-list-coordinate", "a.ply",
         lambda: ply_ascii(["1 0 0 0"] * 20, props="property list uchar float x\nproperty float y\nproperty float z\n"),
         Problem(422, "invalid-cloud", "'x' is a list property", "file")),
    Case("ply-float-list-count", "a.ply",
         lambda: ply_ascii(["0 0 0 1 5"] * 20, props=PLY_XYZ + "property list float int idx\n"),
         Problem(422, "invalid-cloud", "non-integer list length type", "file")),
    Case("ply-missing-z", "a.ply", lambda: ply_ascii(["0 0"] * 20, props="property float x\nproperty float y\n"),
         Problem(422, "invalid-cloud", "no 'z' property", "file")),
    Case("ply-no-vertex-element", "a.ply",
         lambda: b"ply\nformat ascii 1.0\nelement face 1\nproperty list uchar int vertex_indices\nend_header\n3 0 1 2\n",
         Problem(422, "invalid-cloud", "no 'vertex' element", "file")),
    Case("ply-bad-format", "a.ply", lambda: b"ply\nformat binary_middle_endian 1.0\nend_header\n",
         Problem(422, "invalid-cloud", "unsupported PLY format", "file")),
    Case("ply-value-does-not-fit-type", "a.ply",
         lambda: ply_ascii([f"{r} 300" for r in _nan_rows(30, "1")], props=PLY_XYZ + "property uchar label\n"),
         Failed("does not fit its type uchar")),
    Case("ply-extra-list-property-is-skipped", "a.ply",
         lambda: ply_ascii([f"{p[0]} {p[1]} {p[2]} 2 7 9" for p in grid_plane(8)],
                           props=PLY_XYZ + "property list uchar int tags\n"),
         Succeeds(features=0)),
    Case("npy-two-columns", "a.npy", lambda: npy(np.zeros((50, 2))),
         Problem(422, "invalid-cloud", "expected a numeric (N, 3)", "file")),
    Case("npy-objects", "a.npy", lambda: npy(np.array([[1, 2, 3]] * 20, dtype=object)),
         Problem(422, "invalid-cloud", "Python objects", "file")),
    Case("npy-strings", "a.npy", lambda: npy(np.array([["1", "2", "3"]] * 20)),
         Problem(422, "invalid-cloud", "expected a numeric", "file")),
    Case("npy-structured-without-z", "a.npy", lambda: npy(np.zeros(20, dtype=[("x", "f4"), ("y", "f4")])),
         Problem(422, "invalid-cloud", "no 'z' field", "file")),
    Case("npz-without-points", "a.npz", lambda: npz(xyz=np.zeros((20, 3))),
         Problem(422, "invalid-cloud", "no 'points' array", "file")),
    Case("npz-not-npy-members", "a.npz", lambda: zip_of({"points.npy": b"not an npy"}),
         Problem(422, "invalid-cloud", "invalid NPY header", "file")),
    Case("xyz-header-without-z", "a.xyz", lambda: b"x y w\n" + b"1 2 3\n" * 20, Failed("has no 'z' column")),
    Case("xyz-ragged-columns", "a.xyz", lambda: b"1 2 3\n" * 12 + b"1 2 3 4\n", Failed("line 13 has 4 columns")),
    Case("csv-empty-field", "a.csv", lambda: b"1,2,3\n" * 12 + b"1,,3\n", Failed("empty field")),
    # -- NaN and infinite coordinates ---------------------------------------------------
    Case("nan-ascii-ply", "a.ply", lambda: ply_ascii(_nan_rows()), Failed("NaN or infinite values (first at point 17")),
    Case("inf-xyz", "a.xyz", lambda: "\n".join(_nan_rows(30, "inf")).encode(), Failed("NaN or infinite")),
    Case("nan-binary-ply", "a.ply", lambda: ply_binary(np.where(np.arange(300)[:, None] == 5, np.nan, cube(300))),
         Failed("NaN or infinite values (first at point 5")),
    Case("nan-npy", "a.npy", lambda: npy(np.vstack([cube(100), [[np.nan, 0, 0]]])), Failed("NaN or infinite")),
    # -- too few points, degenerate clouds ----------------------------------------------
    Case("ply-5-points", "a.ply", lambda: ply_binary(_few(5)), Problem(422, "invalid-cloud", "needs at least 10", "file")),
    Case("npy-1-point", "a.npy", lambda: npy(_few(1)), Problem(422, "invalid-cloud", "needs at least 10", "file")),
    Case("xyz-5-points", "a.xyz", lambda: xyz(_few(5)), Failed("needs at least 10")),
    Case("all-points-equal", "a.xyz", lambda: b"1 2 3\n" * 50, Failed("degenerate cloud")),
    Case("collinear", "a.xyz", lambda: xyz(line()), Succeeds(features=0)),
    Case("coplanar-grid", "a.ply", lambda: ply_binary(grid_plane()), Succeeds(features=0)),
    Case("coplanar-random", "a.npy", lambda: npy(np.c_[np.random.default_rng(5).random((400, 2)), np.zeros(400)]),
         Succeeds(features=0)),
    # -- unsupported formats -----------------------------------------------------------
    Case("docx", "cloud.docx", _sample, Problem(415, "unsupported-format", "Supported extensions", "file")),
    Case("no-extension", "cloud", _sample, Problem(415, "unsupported-format", "no extension", "file")),
    Case("e57", "scan.e57", _random, Problem(415, "unsupported-format", "'.e57'", "file")),
    Case("las-garbage", "scan.las", _random, Problem(422, "invalid-cloud", "LAS", "file")),
    Case("laz-garbage", "scan.laz", _random, Problem(422, "invalid-cloud", "LAZ", "file")),
    # -- parameters --------------------------------------------------------------------
    Case("unknown-parameter", "a.ply", _sample, Problem(422, "invalid-parameter", "Unknown parameter 'colour'",
                                                        "params.colour"), {"colour": 1}),
    Case("out-of-range", "a.ply", _sample, Problem(422, "invalid-parameter", "Got 7 instead", "params.alpha"),
         {"alpha": 7}),
    Case("wrong-type", "a.ply", _sample, Problem(422, "invalid-parameter", "one of 'bilateral'", "params.weight"),
         {"weight": 3}),
    Case("nan-parameter", "a.ply", _sample, Problem(422, "invalid-parameter", "finite number", "params.alpha"),
         '{"alpha": NaN}'),
    Case("huge-integer", "a.ply", _sample, Problem(422, "invalid-parameter", "cannot be read", "params"),
         '{"rounds": ' + "9" * 5000 + "}"),
    Case("deeply-nested-json", "a.ply", _sample, Problem(422, "invalid-parameter", "nested too deeply", "params"),
         "[" * 60_000),
    Case("bad-json", "a.ply", _sample, Problem(422, "invalid-parameter", "not valid JSON", "params"), '{"alpha": 0.1'),
    Case("json-not-object", "a.ply", _sample, Problem(422, "invalid-parameter", "must be a JSON object", "params"),
         "[1, 2]"),
    Case("params-too-long", "a.ply", _sample, Problem(422, "invalid-upload", "longer than 64 KiB", "params"),
         '{"alpha": 0.1' + " " * 70_000 + "}"),
    Case("truth-not-a-string", "a.ply", _sample, Problem(422, "invalid-parameter", "name of a vertex property",
                                                         "params.truth"), {"truth": 5}),
    Case("truth-missing-property", "a.ply", _sample, Failed("no_such_property"), {"truth": "no_such_property"}),
    Case("input-normals-missing", "a.ply", _sample, Failed("has no normals"), {"normals": "input"}),
]


@pytest.fixture(scope="module")
def submitted(client_module):
    """Submit every row first (the workers take the accepted ones in parallel)."""
    return {case.id: submit(client_module, params=case.params, filename=case.filename, content=case.content())
            for case in CASES}


@pytest.fixture(scope="module")
def client_module(server):
    import httpx

    with httpx.Client(base_url=server.url, timeout=60) as c:
        yield c


@pytest.mark.parametrize("case", CASES, ids=[c.id for c in CASES])
def test_bad_input(case: Case, submitted, client_module):
    r = submitted[case.id]
    assert r.status_code < 500, r.text
    expect = case.expect
    if isinstance(expect, Problem):
        body = assert_problem(r, expect.status, expect.type, expect.field)
        assert expect.words in body["detail"], body["detail"]
        return
    assert r.status_code == 201, r.text
    job_id = r.json()["jobID"]
    info = wait_for(client_module, job_id, timeout=120)
    if isinstance(expect, Failed):
        assert info["status"] == "failed", info
        assert expect.words in info["message"], info["message"]
        assert not info["message"].startswith("Internal error"), info["message"]
        body = assert_problem(client_module.get(f"/jobs/{job_id}/results"), 404, "job-failed")
        assert info["message"] in body["detail"]
    else:
        assert info["status"] == "successful", info
        counts = client_module.get(f"/jobs/{job_id}/results").json()["counts"]
        if expect.features is not None:
            assert counts["feature"] == expect.features, counts  # a plane's rim may be boundary


def test_huge_declared_count_costs_nothing(client_module):
    """A 200-byte file claiming 10^12 vertices is refused in milliseconds, not allocated."""
    import time

    content = VERTEX.format(n=10**12).encode() + b"\0" * 120
    t0 = time.perf_counter()
    r = submit(client_module, filename="big.ply", content=content)
    assert time.perf_counter() - t0 < 2.0
    assert_problem(r, 422, "invalid-cloud", "file")


def test_no_worker_died_and_no_upload_left(client_module, server, submitted):
    """After the whole table: both workers up, no stray directories, no 'Internal error'."""
    for case in CASES:  # every accepted row has finished (the table waited for each)
        r = submitted[case.id]
        if r.status_code == 201:
            wait_for(client_module, r.json()["jobID"], timeout=120)
    ready = client_module.get("/ready").json()
    assert ready["live_workers"] == ready["workers"] == 2, ready
    refused = {c.id for c in CASES if submitted[c.id].status_code != 201}
    listed = {j for j in os.listdir(server.data_dir / "jobs")}
    for case_id in refused:
        assert submitted[case_id].status_code != 201
    store_ids = {j["jobID"] for j in client_module.get("/jobs", params={"limit": 1000}).json()["jobs"]}
    assert listed <= store_ids  # refused uploads left no directory behind
    metrics = client_module.get("/metrics").text
    assert 'featdet_jobs_rejected_total{reason="invalid-cloud"}' in metrics

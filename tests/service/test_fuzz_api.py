"""Property-based fuzzing of the upload path: random and mutated clouds, random parameters.

Whatever is uploaded, the answer is a 201 or a 4xx problem document, never a 5xx;
every accepted job reaches a final state, none with an "Internal error", and the
workers survive.  (tests/test_io.py fuzzes the readers in-process; this goes
through multipart, the header checks, the queue and the worker.)  Bounded:
``FEATDET_FUZZ_EXAMPLES`` examples per test (default 60).
"""

from __future__ import annotations

import json
import os

from clouds import cube, npy, ply_ascii, ply_binary, xyz
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from svc_helpers import SAMPLE, wait_for

from service.problems import TYPES

EXAMPLES = int(os.environ.get("FEATDET_FUZZ_EXAMPLES", "60"))
SETTINGS = settings(max_examples=EXAMPLES, deadline=None, derandomize=False,
                    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])

ACCEPTED: dict[str, tuple[str, bytes, str | None]] = {}  # job -> (file name, content, params)


def _valid() -> dict[str, bytes]:
    pts = cube(300, seed=2)
    return {
        "ply": ply_binary(pts),
        "ply-ascii": ply_ascii([f"{x} {y} {z}" for x, y, z in pts]),
        "xyz": xyz(pts),
        "npy": npy(pts),
        "sample.ply": SAMPLE.read_bytes(),
    }


VALID = _valid()
EXT = {"ply": "ply", "ply-ascii": "ply", "xyz": "xyz", "npy": "npy", "sample.ply": "ply"}


@st.composite
def mutated(draw) -> tuple[str, bytes]:
    """A valid cloud, then truncated, bit-flipped, spliced or with its counts rewritten."""
    kind = draw(st.sampled_from(sorted(VALID)))
    data = bytearray(VALID[kind])
    for _ in range(draw(st.integers(0, 3))):
        op = draw(st.sampled_from(["truncate", "flip", "insert", "count", "delete"]))
        if not data:
            break
        at = draw(st.integers(0, len(data) - 1))
        if op == "truncate":
            data = data[:at]
        elif op == "flip":
            data[at] ^= 1 << draw(st.integers(0, 7))
        elif op == "insert":
            data[at:at] = draw(st.binary(min_size=1, max_size=16))
        elif op == "delete":
            del data[at:at + draw(st.integers(1, 64))]
        else:  # rewrite a declared count / shape
            text = bytes(data[:300])
            for old in (b"vertex 300", b"vertex 2904", b"(300, 3)"):
                if old in text:
                    new = draw(st.sampled_from([b"0", b"1", b"9", b"301", b"299", b"99999999999999", b"-3", b"x"]))
                    repl = old.rsplit(b" ", 1)[0] + b" " + new if old.startswith(b"vertex") else b"(" + new + b", 3)"
                    data[:300] = text.replace(old, repl, 1)
                    break
    return EXT[kind], bytes(data)


PARAM_VALUES = st.one_of(
    st.none(), st.booleans(), st.integers(-5, 300), st.floats(allow_nan=True, allow_infinity=True),
    st.text(max_size=8), st.sampled_from(["paper", "default", "absolute", "naive", "label", "color"]),
    st.lists(st.integers(0, 3), max_size=2),
)
PARAM_NAMES = st.sampled_from(["alpha", "gamma", "radius", "rounds", "weight", "preset", "truth", "k_normals",
                               "length_unit", "normals", "seed", "denoise", "mu_p", "colour", ""])


def _post(client, filename: str, content: bytes, params: str | None = None) -> None:
    data = {"params": params} if params is not None else None
    r = client.post("/jobs", files={"file": (filename, content)}, data=data)
    assert r.status_code < 500, r.text
    if r.status_code == 201:
        ACCEPTED[r.json()["jobID"]] = (filename, content, params)
        return
    assert r.headers["content-type"].startswith("application/problem+json"), r.headers
    body = r.json()
    assert body["type"] in TYPES and body["status"] == r.status_code and body["detail"], body


@SETTINGS
@given(case=mutated())
def test_mutated_clouds(client, case):
    ext, content = case
    _post(client, f"cloud.{ext}", content)


@SETTINGS
@given(content=st.binary(max_size=2048), ext=st.sampled_from(["ply", "xyz", "txt", "csv", "npy", "npz", "bin", ""]))
def test_random_bytes(client, content, ext):
    _post(client, f"cloud.{ext}" if ext else "cloud", content)


@SETTINGS
@given(params=st.one_of(
    st.dictionaries(PARAM_NAMES, PARAM_VALUES, max_size=4).map(json.dumps),
    st.text(max_size=64),
    st.binary(max_size=64).map(lambda b: b.decode("latin-1")),
))
def test_random_parameters(client, params):
    _post(client, "cloud.ply", VALID["ply"], params)


def test_every_fuzzed_job_finished_cleanly(client):
    """After the fuzzers: every accepted job is final, none an internal error, workers up."""
    assert ACCEPTED, "the fuzzers got no job accepted"
    outcomes = {"successful": 0, "failed": 0}
    for job_id, (filename, content, params) in ACCEPTED.items():
        info = wait_for(client, job_id, timeout=120)
        assert info["status"] in outcomes, info
        outcomes[info["status"]] += 1
        assert not info["message"].startswith("Internal error"), (info["message"], filename, params, content[:400])
        if info["status"] == "successful":
            labels = client.get(f"/jobs/{job_id}/results", params={"format": "npy"})
            assert labels.status_code == 200
    print(outcomes)
    ready = client.get("/ready").json()
    assert ready["live_workers"] == ready["workers"], ready

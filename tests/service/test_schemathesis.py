"""Schemathesis against the OpenAPI document a live server serves, stateless and stateful.

Every operation gets generated requests (valid and, for the negative checks, invalid
ones); every response must be a non-5xx answer that matches the document (status code
documented, content type, headers, body schema).  The server has API keys, so it
serves the document with the bearer scheme required (without keys the scheme is
optional: the committed document); ``test_keyed_document_differs_only_in_security``
holds the two equal otherwise, so fuzzing one covers the other.  The stateful phase
follows the document's OpenAPI links from a job's creation (POST /jobs, POST
/processes/{processID}/execution) to its status, results and dismissal.  Bounded to
fit CI: ``MAX_EXAMPLES`` per operation, ``STATEFUL_EXAMPLES`` scenarios.
"""

from __future__ import annotations

import base64
import json
import os

import httpx
import pytest
from hypothesis import HealthCheck, settings
from svc_helpers import REPO, SAMPLE, served

from service.processes import PROCESSES

schemathesis = pytest.importorskip("schemathesis")

KEY = "schemathesis-key-0123456789"
MAX_EXAMPLES = int(os.environ.get("FEATDET_SCHEMATHESIS_EXAMPLES", "30"))
STATEFUL_EXAMPLES = int(os.environ.get("FEATDET_SCHEMATHESIS_STATEFUL_EXAMPLES", "6"))
CLOUD = {"value": base64.b64encode(SAMPLE.read_bytes()).decode("ascii"), "mediaType": "application/x-ply"}
# Operations whose schema-valid requests the server may rightly refuse: the document cannot
# say that the bytes must be a readable cloud ("schema-valid request rejected" 415/422).
TAKES_A_CLOUD = {("POST", "/jobs"), ("POST", "/processes/{processID}/execution")}


@pytest.fixture(scope="module")
def st_server(tmp_path_factory):
    yield from served(tmp_path_factory, "schemathesis", {"FEATDET_API_KEYS": KEY, "FEATDET_MAX_UPLOAD_MB": "1",
                                                         "FEATDET_MAX_QUEUE": "64", "FEATDET_LOG_LEVEL": "info"})


def _with_key(loaded):
    @loaded.auth()
    class BearerKey:
        """The key, as schemathesis' auth provider: its negative cases (a missing
        Authorization header) are then left without it, and must be refused."""

        def get(self, case, context):
            return KEY

        def set(self, case, data, context):
            case.headers = case.headers or {}
            case.headers["Authorization"] = f"Bearer {data}"

    return loaded


def _keyed_document() -> dict:
    """The document a server with API keys serves (building the app has no side effects;
    test_keyed_document_differs_only_in_security checks the live server serves it)."""
    from service.app import create_app
    from service.settings import Settings

    return create_app(Settings(api_keys=(KEY,))).openapi()


schema = _with_key(schemathesis.openapi.from_dict(_keyed_document()))


@schema.parametrize()
@settings(max_examples=MAX_EXAMPLES, deadline=None, suppress_health_check=list(HealthCheck))
def test_api_conforms_to_its_document(case, st_server):
    excluded = []
    if (case.method.upper(), case.path) in TAKES_A_CLOUD:
        excluded.append(schemathesis.checks.positive_data_acceptance)
    case.call_and_validate(base_url=st_server.url, timeout=30, excluded_checks=excluded)


# The stateful scenarios, one set per way of creating a job (a scenario over the whole
# document may never reach the second), each followed along its links.
FLOWS = {
    "multipart": ["submitJob", "listJobs", "getJob", "getResults", "dismissJob"],
    "ogc": ["getProcesses", "describeProcess", "execute", "getJob", "getResults", "dismissJob"],
}


@pytest.mark.parametrize("flow", sorted(FLOWS))
def test_stateful_job_flows(st_server, flow):
    """Scenarios along the OpenAPI links: create a job (with the real sample, so that it
    exists), then its status, results and dismissal, each answer checked."""
    schema.config.update(base_url=st_server.url)

    class Jobs(schema.include(operation_id=FLOWS[flow]).as_state_machine()):
        def before_call(self, case):
            key = (case.method.upper(), case.path)
            if key in TAKES_A_CLOUD:
                case.query = {}
            if key == ("POST", "/jobs"):
                case.body = {"file": SAMPLE.read_bytes(), "process": (case.body or {}).get("process",
                                                                                             "featdet-detect")}
                if case.body["process"] not in PROCESSES:
                    case.body["process"] = "featdet-detect"
            elif key == ("POST", "/processes/{processID}/execution"):
                case.body = {"inputs": {"cloud": CLOUD}}
                if (case.path_parameters or {}).get("processID") not in PROCESSES:
                    case.path_parameters = {**(case.path_parameters or {}), "processID": "featdet-detect"}
                case.headers = {**(case.headers or {}), "Prefer": "respond-async"}

        def validate_response(self, response, case, additional_checks=None, **kwargs):
            # before_call replaced these bodies by valid ones: a generated negative case is not
            # negative any more, and a positive one may still name a bad process.
            excluded = [schemathesis.checks.positive_data_acceptance, schemathesis.checks.negative_data_rejection] \
                if (case.method.upper(), case.path) in TAKES_A_CLOUD else []
            case.validate_response(response, excluded_checks=excluded, transport_kwargs=kwargs or None)

    # derandomize: the same scenarios on every run (CI must not depend on luck to reach a path).
    Jobs.run(settings=settings(max_examples=STATEFUL_EXAMPLES, stateful_step_count=6, deadline=None,
                               derandomize=True, suppress_health_check=list(HealthCheck)))


def test_keyed_document_differs_only_in_security(st_server):
    served = httpx.get(st_server.url + "/openapi.json").json()
    assert served == _keyed_document()
    committed = json.loads((REPO / "openapi" / "openapi.json").read_text())
    for doc, security in ((served, [{"apiKey": []}]), (committed, [{}, {"apiKey": []}])):
        secured = [op.pop("security") for item in doc["paths"].values() for op in item.values() if "security" in op]
        assert secured and all(s == security for s in secured)
    assert served == committed


def test_the_generated_traffic_reached_the_api_and_got_no_5xx(st_server):
    """Runs after the generated tests: the server's access log (JSON lines) shows what
    they sent: authorised requests that got real answers, and not one 5xx."""
    import collections

    statuses: collections.Counter = collections.Counter()
    created: collections.Counter = collections.Counter()
    executed: collections.Counter = collections.Counter()
    ready = False
    for line in st_server.log().split("\n"):
        if not line.startswith("{"):
            continue
        rec = json.loads(line)
        if rec.get("logger") != "featdet.service.access":
            continue
        if not ready:  # the fixture's readiness probes: 503 until a worker is up
            ready = rec["path"] == "/ready" and rec["status"] == 200
            continue
        statuses[rec["status"]] += 1
        if "execution" in rec["path"]:
            executed[(rec["method"], rec["status"])] += 1
        if rec["status"] == 201:
            created[rec["path"].split("/")[1]] += 1
    print(dict(sorted(statuses.items())), dict(created), dict(executed))
    assert sum(statuses.values()) >= 10 * min(MAX_EXAMPLES, 10)
    assert not [s for s in statuses if s >= 500], statuses
    for status in (200, 201, 401, 404, 405, 415, 422):
        assert statuses[status], (status, statuses)
    assert created["jobs"] and created["processes"], created  # both ways of creating a job were followed

"""Schemathesis against the committed OpenAPI document, on a live server.

Every operation of openapi/openapi.json gets generated requests (valid and, for
the negative checks, invalid ones); every response must be a non-5xx answer that
matches the document (status code documented, content type, headers, body
schema).  The server has API keys, so the document's bearer scheme is exercised
too (schemathesis' ``ignored_auth`` check sends requests without the key and
expects them refused).  Bounded to fit CI: ``MAX_EXAMPLES`` per operation.
"""

from __future__ import annotations

import os

import pytest
from hypothesis import HealthCheck, settings
from svc_helpers import REPO, Server

schemathesis = pytest.importorskip("schemathesis")

KEY = "schemathesis-key-0123456789"
MAX_EXAMPLES = int(os.environ.get("FEATDET_SCHEMATHESIS_EXAMPLES", "30"))

schema = schemathesis.openapi.from_path(str(REPO / "openapi" / "openapi.json"))


@schema.auth()
class BearerKey:
    """The key, as schemathesis' auth provider: its negative cases (a missing
    Authorization header) are then left without it, and must be refused."""

    def get(self, case, context):
        return KEY

    def set(self, case, data, context):
        case.headers = case.headers or {}
        case.headers["Authorization"] = f"Bearer {data}"


@pytest.fixture(scope="module")
def st_server(tmp_path_factory):
    srv = Server(tmp_path_factory.mktemp("schemathesis") / "data",
                 env={"FEATDET_API_KEYS": KEY, "FEATDET_MAX_UPLOAD_MB": "1", "FEATDET_MAX_QUEUE": "64", "FEATDET_LOG_LEVEL": "info"})
    srv.start()
    yield srv
    srv.stop()


@schema.parametrize()
@settings(max_examples=MAX_EXAMPLES, deadline=None,
          suppress_health_check=list(HealthCheck))
def test_api_conforms_to_its_document(case, st_server):
    excluded = []
    if case.method.upper() == "POST" and case.path == "/jobs":
        # A schema-valid upload is not a valid cloud: the document cannot say that the
        # file must be a PLY/XYZ/... with a matching extension, so "schema-valid request
        # rejected" (415, 422) is expected there.  test_fuzz_api.py sends valid clouds.
        excluded.append(schemathesis.checks.positive_data_acceptance)
    case.call_and_validate(base_url=st_server.url, timeout=30, excluded_checks=excluded)


def test_the_generated_traffic_reached_the_api_and_got_no_5xx(st_server):
    """Runs after the generated tests: the server's access log (JSON lines) shows what
    they sent: authorised requests that got real answers, and not one 5xx."""
    import collections
    import json

    statuses: collections.Counter = collections.Counter()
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
    print(dict(sorted(statuses.items())))
    assert sum(statuses.values()) >= 10 * min(MAX_EXAMPLES, 10)
    assert not [s for s in statuses if s >= 500], statuses
    # Uploads from schemathesis have no file extension (415); test_fuzz_api.py sends clouds.
    for status in (200, 401, 404, 405, 415, 422):
        assert statuses[status], (status, statuses)

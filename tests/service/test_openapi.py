"""The committed OpenAPI document is the one the app serves, and it is complete."""

from __future__ import annotations

import json

from svc_helpers import REPO

from service.openapi_export import main as export_main
from service.openapi_export import render_openapi

COMMITTED = REPO / "openapi" / "openapi.json"
REGENERATE = "regenerate it with: python -m service.openapi_export"


def test_committed_document_equals_served(client):
    served = client.get("/openapi.json").json()
    assert COMMITTED.is_file(), f"{COMMITTED} is missing; {REGENERATE}"
    assert json.loads(COMMITTED.read_text()) == served, f"{COMMITTED} is out of date; {REGENERATE}"
    assert COMMITTED.read_text() == render_openapi(), REGENERATE


def test_export_check_mode(tmp_path, capsys):
    readme = REPO / "README.md"
    assert export_main(["--check", "-o", str(COMMITTED), "--readme", str(readme)]) == 0, REGENERATE
    stale, stale_readme = tmp_path / "openapi.json", tmp_path / "README.md"
    stale.write_text("{}")
    stale_readme.write_text("<!-- BEGIN parameters -->\nSTALE-TABLE\n<!-- END parameters -->\n"
                            "<!-- BEGIN configuration -->\n<!-- END configuration -->\n"
                            "<!-- BEGIN processes -->\n<!-- END processes -->\n")
    assert export_main(["--check", "-o", str(stale), "--readme", str(stale_readme)]) == 1
    assert export_main(["-o", str(stale), "--readme", str(stale_readme)]) == 0
    assert stale.read_text() == render_openapi()
    assert "| `alpha` |" in stale_readme.read_text() and "STALE-TABLE" not in stale_readme.read_text()
    assert export_main(["--check", "-o", str(stale), "--readme", str(stale_readme)]) == 0


def _doc() -> dict:
    return json.loads(render_openapi())


def test_every_operation_has_summary_and_problem_errors():
    for path, item in _doc()["paths"].items():
        for method, op in item.items():
            assert op.get("summary"), f"{method} {path} has no summary"
            assert op.get("description"), f"{method} {path} has no description"
            for code, response in op["responses"].items():
                if code[0] in "45":
                    assert list(response["content"]) == ["application/problem+json"], (method, path, code)


def test_every_field_has_description_and_example():
    doc = _doc()
    missing = []
    for name, schema in doc["components"]["schemas"].items():
        for prop, sub in schema.get("properties", {}).items():
            if not sub.get("description"):
                missing.append(f"{name}.{prop}: description")
            if "examples" not in sub and "example" not in sub and "$ref" not in sub and "allOf" not in sub \
                    and not any("$ref" in s for s in sub.get("anyOf", [])):
                missing.append(f"{name}.{prop}: example")
    for path, item in doc["paths"].items():
        for method, op in item.items():
            for param in op.get("parameters", []):
                if not param.get("description"):
                    missing.append(f"{method} {path} {param['name']}: description")
                if not (param.get("examples") or param.get("example") or param["schema"].get("examples")):
                    missing.append(f"{method} {path} {param['name']}: example")
            body = op.get("requestBody", {}).get("content", {})
            for media in body.values():
                assert media.get("example"), f"{method} {path} request body has no example"
                schema = media["schema"]
                if "$ref" in schema:
                    schema = doc["components"]["schemas"][schema["$ref"].rsplit("/", 1)[-1]]
                for prop, sub in schema["properties"].items():
                    if not sub.get("description"):
                        missing.append(f"{method} {path} body.{prop}: description")
    assert not missing, "\n".join(missing)


def test_upload_form_documents_the_parameters():
    doc = _doc()
    body = doc["paths"]["/jobs"]["post"]["requestBody"]["content"]["multipart/form-data"]
    assert body["schema"]["required"] == ["file"]
    assert body["schema"]["properties"]["file"]["format"] == "binary"
    params = doc["components"]["schemas"]["JobParameters"]
    assert params["additionalProperties"] is False
    assert {"alpha", "radius", "truth", "preset"} <= set(params["properties"])


"""Configuration from FEATDET_* variables and flags, and its documentation."""

from __future__ import annotations

from pathlib import Path

import pytest
from svc_helpers import REPO

from service.settings import Settings, SettingsError


def test_environment_and_flags():
    s = Settings.load({"FEATDET_WORKERS": "3", "FEATDET_MAX_UPLOAD_MB": "0.5",
                       "FEATDET_CORS_ORIGINS": "https://a.example, https://b.example",
                       "FEATDET_DATA_DIR": "/srv/featdet"}, workers=5)
    assert s.workers == 5  # flags win
    assert s.max_upload_bytes == 500_000
    assert s.cors_origins == ("https://a.example", "https://b.example")
    assert s.db_path == Path("/srv/featdet/jobs.sqlite3")
    assert Settings.load({}).data_dir == Path("featdet-data")


@pytest.mark.parametrize(("env", "words"), [
    ({"FEATDET_WORKERS": "lots"}, "FEATDET_WORKERS"),
    ({"FEATDET_MAX_QUEUE": "-1"}, "FEATDET_MAX_QUEUE"),
    ({"FEATDET_JOB_TIMEOUT": "0"}, "FEATDET_JOB_TIMEOUT"),
    ({"FEATDET_LOG_LEVEL": "loud"}, "FEATDET_LOG_LEVEL"),
])
def test_invalid_values_name_the_variable(env, words):
    with pytest.raises(SettingsError, match=words):
        Settings.load(env)


def test_flag_errors_name_the_flag():
    with pytest.raises(SettingsError, match="--port"):
        Settings.load({}, port=70000)


def test_readme_tables_are_up_to_date():
    from service import readme_tables

    readme = REPO / "README.md"
    assert readme_tables.update(readme, check=True), (
        "README's generated tables are out of date; run: python -m service.openapi_export")
    text = readme.read_text()
    for name, env in Settings.env_names().items():
        flag = Settings.model_fields[name].json_schema_extra["flag"]
        assert f"`{env}`" in text and (flag is None or f"`{flag}`" in text)


def test_cors_origins_turn_on_cors():
    import asyncio

    import httpx

    from service.app import create_app

    preflight = {"Origin": "https://ui.example", "Access-Control-Request-Method": "POST"}

    async def ask(settings: Settings) -> httpx.Response:
        # ASGITransport runs no lifespan: the CORS middleware answers before any route.
        transport = httpx.ASGITransport(app=create_app(settings))
        async with httpx.AsyncClient(transport=transport, base_url="http://test") as c:
            return await c.options("/jobs", headers=preflight)

    r = asyncio.run(ask(Settings(cors_origins=("https://ui.example",))))
    assert r.status_code == 200 and r.headers["access-control-allow-origin"] == "https://ui.example"
    assert "access-control-allow-origin" not in asyncio.run(ask(Settings())).headers


def test_the_dask_executor_needs_a_scheduler_address():
    with pytest.raises(SettingsError, match="FEATDET_DASK_SCHEDULER"):
        Settings.load({"FEATDET_EXECUTOR": "dask"})
    s = Settings.load({"FEATDET_EXECUTOR": "dask", "FEATDET_DASK_SCHEDULER": "tcp://10.0.0.5:8786"})
    assert (s.executor, s.dask_scheduler) == ("dask", "tcp://10.0.0.5:8786")
    assert Settings.load({}).executor == "local"
    with pytest.raises(SettingsError, match="FEATDET_EXECUTOR"):
        Settings.load({"FEATDET_EXECUTOR": "ray"})


def test_the_job_store_may_live_outside_the_data_dir(tmp_path):
    assert Settings.load({"FEATDET_DATA_DIR": str(tmp_path)}).db_path == tmp_path / "jobs.sqlite3"
    s = Settings.load({"FEATDET_DATA_DIR": str(tmp_path), "FEATDET_STORE_PATH": str(tmp_path / "l" / "j.db")})
    assert s.db_path == tmp_path / "l" / "j.db"

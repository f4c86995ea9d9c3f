"""README.md's parameter and configuration tables, generated from the models.

The tables sit between ``<!-- BEGIN name -->`` and ``<!-- END name -->`` markers;
``python -m service.openapi_export`` rewrites them along with openapi/openapi.json,
and a test fails when they are out of date.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

README = Path("README.md")  # relative to the repository root

# How defaults that are computed or empty read in the table.
_SETTING_DEFAULTS = {
    "data_dir": "`./featdet-data`",
    "workers": "number of CPUs",
    "cors_origins": "empty (CORS off)",
    "api_keys": "empty (no authentication)",
    "max_job_memory_mb": "`0` (what is available)",
    "memory_budget_mb": "`0` (the machine's free memory)",
    "store_path": "`<data dir>/jobs.sqlite3`",
    "dask_scheduler": "none",
}


def _cell(text: str) -> str:
    return text.replace("|", "\\|").replace("\n", " ")


def parameters_table() -> str:
    from featdet.params import DetectParams, allowed_values

    from .schemas import TRUTH_DESCRIPTION

    rows = ["| Name | Default | Allowed | Meaning |", "| --- | --- | --- | --- |"]
    for name, field in DetectParams.model_fields.items():
        rows.append(f"| `{name}` | `{json.dumps(field.default)}` | {_cell(allowed_values(name))} "
                    f"| {_cell(field.description or '')} |")
    rows.append(f"| `truth` | none | a vertex property name, or `\"color\"` | {_cell(TRUTH_DESCRIPTION)} |")
    return "\n".join(rows)


def settings_table() -> str:
    from .settings import Settings

    rows = ["| Variable | Flag | Default | Meaning |", "| --- | --- | --- | --- |"]
    for name, field in Settings.model_fields.items():
        extra = field.json_schema_extra or {}
        default = _SETTING_DEFAULTS.get(name, f"`{field.default}`")
        flag = f"`{extra['flag']}`" if extra.get("flag") else "—"
        rows.append(f"| `{extra['env']}` | {flag} | {default} | {_cell(field.description or '')} |")
    return "\n".join(rows)


def processes_table() -> str:
    """One row per entry of the process table: its own parameters and its outputs."""
    from .processes import PROCESSES

    rows = ["| Process | Its own parameters (besides the detection's and `truth`) | Outputs (`?format=`, media type) |",
            "| --- | --- | --- |"]
    for p in PROCESSES.values():
        own = "; ".join(f"`{name}` (default `{json.dumps(f.default)}`): {(f.description or '').rstrip('.')}"
                        for name, f in p.options.model_fields.items()) or "none"
        outs = "; ".join(f"`{o.id}` (`{o.format}`, `{o.media_type}`{', inline by default' if o.transmission == 'value' else ''})"
                         for o in p.outputs)
        rows.append(f"| `{p.id}`: {_cell(p.description)} | {_cell(own)} | {_cell(outs)} |")
    return "\n".join(rows)


TABLES = {"parameters": parameters_table, "configuration": settings_table, "processes": processes_table}


def render(text: str) -> str:
    """``text`` with every marked table regenerated."""
    for name, make in TABLES.items():
        pattern = re.compile(rf"(<!-- BEGIN {name} -->\n)(?:.*?\n)?(<!-- END {name} -->)", re.S)
        if not pattern.search(text):
            raise ValueError(f"README has no <!-- BEGIN {name} --> ... <!-- END {name} --> block")
        text = pattern.sub(lambda m: m.group(1) + make() + "\n" + m.group(2), text)
    return text


def update(path: Path = README, check: bool = False) -> bool:
    """Rewrite the tables (or, with ``check``, only compare); True if already up to date."""
    current = path.read_text(encoding="utf-8")
    new = render(current)
    if new != current and not check:
        path.write_text(new, encoding="utf-8")
    return new == current

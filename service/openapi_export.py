"""Write (or check) ``openapi/openapi.json``, the OpenAPI document the app serves, and
README.md's generated tables (parameters, configuration). Run from the repository root:

    python -m service.openapi_export            # regenerate both
    python -m service.openapi_export --check    # exit 1 if either is out of date
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

DEFAULT_PATH = Path("openapi") / "openapi.json"  # relative to the repository root


def render_openapi() -> str:
    """The document as committed: the app's /openapi.json, indented, keys in app order."""
    from .app import create_app
    from .settings import Settings

    # The document does not depend on the settings; defaults keep it reproducible.
    doc = create_app(Settings()).openapi()
    return json.dumps(doc, indent=2, ensure_ascii=False) + "\n"


def run_openapi(args: argparse.Namespace) -> int:
    from . import readme_tables

    text = render_openapi()
    path: Path = args.output
    readme: Path = args.readme
    if args.check:
        current = path.read_text(encoding="utf-8") if path.is_file() else ""
        stale = [str(path)] if current != text else []
        if readme.is_file() and not readme_tables.update(readme, check=True):
            stale.append(f"{readme} (generated tables)")
        if stale:
            print(f"out of date: {', '.join(stale)}; run: python -m service.openapi_export", file=sys.stderr)
            return 1
        print(f"{path} and {readme} are up to date.", file=sys.stderr)
        return 0
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text, encoding="utf-8")
    print(f"wrote {path}", file=sys.stderr)
    if readme.is_file():
        readme_tables.update(readme)
        print(f"updated the tables of {readme}", file=sys.stderr)
    return 0


def _add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("-o", "--output", type=Path, default=DEFAULT_PATH, help=f"Where to write (default {DEFAULT_PATH}).")
    p.add_argument("--readme", type=Path, default=Path("README.md"),
                   help="README whose generated tables to update (skipped if absent).")
    p.add_argument("--check", action="store_true", help="Do not write; exit 1 if anything differs.")


def add_openapi_subcommand(subparsers: Any) -> None:
    """Add ``openapi`` to an argparse subparsers object (for ``featdet openapi``)."""
    p = subparsers.add_parser("openapi", help="Write or check the service's OpenAPI document.")
    _add_arguments(p)
    p.set_defaults(func=run_openapi)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m service.openapi_export", description=__doc__.splitlines()[0])
    _add_arguments(p)
    return run_openapi(p.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())

"""The shape of the house: no import cycle inside a package, no overlong source file.

The import graph is built from the source files with :mod:`ast` (nothing is imported):
every ``import`` and ``from ... import`` of a module, at any depth (inside functions
too, since a lazy import is still a dependency), relative ones resolved against the
module's package. An edge goes from a module to each module of the same package it
names; ``from pkg import name`` counts as an import of ``pkg.name`` when that is a
module, else of ``pkg``.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

#: Packages that must have no import cycle among their modules.
PACKAGES = ["featdet"]

#: Folders whose .py files must stay short.
SOURCE_DIRS = ["featdet", "service", "tests", "bench"]

#: Longest source file without a stated reason.
MAX_LINES = 600

#: A file longer than MAX_LINES says why in a line starting with this, near its top.
LONG_FILE_MARKER = "# Long file:"


def module_files(package: str) -> dict[str, Path]:
    """Dotted module name -> source file, for every module of ``package``."""
    base = ROOT / package
    out = {}
    for path in sorted(base.rglob("*.py")):
        rel = path.relative_to(ROOT).with_suffix("")
        parts = list(rel.parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = path
    return out


def _resolve(module: str, is_package: bool, node: ast.ImportFrom) -> str:
    if node.level == 0:
        return node.module or ""
    base = module.split(".") if is_package else module.split(".")[:-1]
    if node.level > 1:
        base = base[: len(base) - (node.level - 1)]
    return ".".join(base + ([node.module] if node.module else []))


def import_graph(package: str) -> dict[str, set[str]]:
    """Module -> the modules of ``package`` it imports (anywhere in its source)."""
    files = module_files(package)
    graph: dict[str, set[str]] = {name: set() for name in files}
    for name, path in files.items():
        is_package = path.name == "__init__.py"
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"), str(path))):
            targets: list[str] = []
            if isinstance(node, ast.Import):
                targets = [alias.name for alias in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = _resolve(name, is_package, node)
                targets = [f"{base}.{a.name}" if f"{base}.{a.name}" in files else base for a in node.names]
            for target in targets:
                # "import a.b.c" depends on the longest of a.b.c, a.b, a that is a module
                while target and target not in files:
                    target = target.rpartition(".")[0]
                if target and target != name:
                    graph[name].add(target)
    return graph


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One import cycle as [m0, m1, ..., m0], or None."""
    state: dict[str, int] = {}  # 1: on the current path, 2: done
    path: list[str] = []

    def visit(node: str) -> list[str] | None:
        state[node] = 1
        path.append(node)
        for nxt in sorted(graph[node]):
            if state.get(nxt) == 1:
                return path[path.index(nxt):] + [nxt]
            if nxt not in state:
                found = visit(nxt)
                if found:
                    return found
        path.pop()
        state[node] = 2
        return None

    for start in sorted(graph):
        if start not in state:
            found = visit(start)
            if found:
                return found
    return None


def test_find_cycle_reports_the_cycle():
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": set()}) == ["a", "b", "c", "a"]
    assert find_cycle({"a": {"b"}, "b": set()}) is None


@pytest.mark.parametrize("package", PACKAGES)
def test_no_import_cycle(package):
    graph = import_graph(package)
    assert len(graph) > 1
    cycle = find_cycle(graph)
    assert cycle is None, f"import cycle in {package}: {' -> '.join(cycle)}"


def test_kernel_modules_import_nothing_they_serve():
    graph = import_graph("featdet")
    for name, deps in graph.items():
        if name.startswith("featdet.kernels"):
            outside = {d for d in deps if not d.startswith("featdet.kernels")}
            assert not outside, f"{name} imports {sorted(outside)}"


def _states_a_reason(path: Path) -> bool:
    head = path.read_text(encoding="utf-8").splitlines()[:40]
    return any(line.startswith(LONG_FILE_MARKER) for line in head)


def test_source_files_are_short_or_say_why():
    long = []
    for folder in SOURCE_DIRS:
        for path in sorted((ROOT / folder).rglob("*.py")):
            with path.open(encoding="utf-8") as f:
                n = sum(1 for _ in f)
            if n > MAX_LINES and not _states_a_reason(path):
                long.append(f"{path.relative_to(ROOT)} ({n} lines)")
    assert not long, (f"over {MAX_LINES} lines without a '{LONG_FILE_MARKER} ...' line at the top: "
                      + ", ".join(long))

"""The shape of the house: the packages' import graphs have no cycles (function-level
and TYPE_CHECKING imports count too: a module imports what it builds on, never what
builds on it), compiled kernels import nothing they serve, the library imports nothing of the
service that serves it (but the CLI's service subcommands), and no source file is over
MAX_LINES lines unless it says why at its top."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
PACKAGES = ["featdet", "service"]

#: Folders whose .py files must stay short.
SOURCE_DIRS = ["featdet", "service", "tests", "bench"]

#: Longest source file without a stated reason.
MAX_LINES = 600

#: A file longer than MAX_LINES says why in a line starting with this, near its top.
LONG_FILE_MARKER = "# Long file:"


def import_graph(package: str) -> dict[str, set[str]]:
    """Module -> the package's modules it imports anywhere in its source (by ``ast``)."""
    files = {}
    for path in sorted((REPO / package).rglob("*.py")):
        parts = path.relative_to(REPO).with_suffix("").parts
        files[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = path
    graph: dict[str, set[str]] = {}
    for name, path in files.items():
        base = name if path.name == "__init__.py" else name.rpartition(".")[0]
        targets = set()
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                targets.update(alias.name for alias in node.names)
            elif isinstance(node, ast.ImportFrom):
                if node.level:  # relative: up level - 1 packages from this module's own
                    up = base.split(".")[: len(base.split(".")) - node.level + 1]
                    module = ".".join(up + ([node.module] if node.module else []))
                else:
                    module = node.module or ""
                for alias in node.names:  # `from pkg import mod` is pkg.mod; else a name in pkg
                    sub = f"{module}.{alias.name}"
                    targets.add(sub if sub in files else module)
        graph[name] = {t for t in targets if t in files and t != name}
    return graph


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One import cycle as [a, b, ..., a], or None (depth-first search)."""
    done: set[str] = set()
    path: list[str] = []

    def visit(node: str) -> list[str] | None:
        if node in path:
            return path[path.index(node):] + [node]
        if node in done:
            return None
        path.append(node)
        for nxt in sorted(graph.get(node, ())):
            cycle = visit(nxt)
            if cycle:
                return cycle
        path.pop()
        done.add(node)
        return None

    for start in sorted(graph):
        cycle = visit(start)
        if cycle:
            return cycle
    return None


def test_find_cycle_finds_one_and_only_one():
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": set()}) is None
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]


@pytest.mark.parametrize("package", PACKAGES)
def test_no_import_cycle(package):
    graph = import_graph(package)
    assert len(graph) > 1, f"no modules found under {package}/"
    cycle = find_cycle(graph)
    assert cycle is None, f"import cycle in {package}: {' -> '.join(cycle)}"


def test_kernel_modules_import_nothing_they_serve():
    for name, deps in import_graph("featdet").items():
        if name.startswith("featdet.kernels"):
            outside = {d for d in deps if not d.startswith("featdet.kernels")}
            assert not outside, f"{name} imports {sorted(outside)}"


#: The library's modules that may import the service: the CLI, for its service subcommands.
SERVICE_IMPORTERS = {"featdet.cli"}


def absolute_imports(path: Path) -> set[str]:
    """The absolute module names a source file imports anywhere (relative imports are its own package's)."""
    names = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and not node.level and node.module:
            names.add(node.module)
    return names


def test_absolute_imports_reads_function_level_imports(tmp_path):
    src = tmp_path / "m.py"
    src.write_text("import os\nfrom . import x\n\ndef f():\n    from service.memory import estimate\n")
    assert absolute_imports(src) == {"os", "service.memory"}


def test_the_library_imports_no_service():
    # featdet is the core: service builds on it (service.memory reads featdet.tiling's halo factor and
    # slab cells), never the other way, or the library's results could depend on the service layer.
    importers = []
    for path in sorted((REPO / "featdet").rglob("*.py")):
        parts = path.relative_to(REPO).with_suffix("").parts
        name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
        if name in SERVICE_IMPORTERS:
            continue
        service = sorted(m for m in absolute_imports(path) if m == "service" or m.startswith("service."))
        if service:
            importers.append(f"{name} imports {service}")
    assert not importers, "; ".join(importers)
    assert any(m.startswith("service.") for m in absolute_imports(REPO / "featdet" / "cli.py"))


def _states_a_reason(path: Path) -> bool:
    head = path.read_text(encoding="utf-8").splitlines()[:40]
    return any(line.startswith(LONG_FILE_MARKER) for line in head)


def test_source_files_are_short_or_say_why():
    long = []
    for folder in SOURCE_DIRS:
        for path in sorted((REPO / folder).rglob("*.py")):
            with path.open(encoding="utf-8") as f:
                n = sum(1 for _ in f)
            if n > MAX_LINES and not _states_a_reason(path):
                long.append(f"{path.relative_to(REPO)} ({n} lines)")
    assert not long, (f"over {MAX_LINES} lines without a '{LONG_FILE_MARKER} ...' line at the top: "
                      + ", ".join(long))

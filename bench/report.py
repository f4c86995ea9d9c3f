"""What the benchmark scripts share: the commit they ran at, and how they write their
section of docs/benchmarks.md (each script owns one ``## `` section, the rest is kept)."""

from __future__ import annotations

import os
import subprocess
from pathlib import Path


def commit_label(root: Path) -> str:
    """The short commit of ``root``, with ``+local changes`` when tracked files differ."""
    try:
        rev = subprocess.run(["git", "-C", str(root), "rev-parse", "--short", "HEAD"],
                             capture_output=True, text=True, check=True).stdout.strip()
        dirty = subprocess.run(["git", "-C", str(root), "status", "--porcelain", "--untracked-files=no"],
                               capture_output=True, text=True, check=True).stdout.strip()
        return rev + ("+local changes" if dirty else "")
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def replace_section(path: Path, heading: str, section: str) -> None:
    """Put ``section`` (starting with the line ``heading``) in place of the section of
    ``path`` under ``heading``, up to the next ``## `` line, or at its end; atomically."""
    text = path.read_text(encoding="utf-8") if path.exists() else "# Benchmarks\n"
    lines = text.splitlines()
    start = next((i for i, line in enumerate(lines) if line.rstrip() == heading), None)
    if start is None:
        new = text.rstrip("\n") + "\n\n" + section
    else:
        end = next((i for i in range(start + 1, len(lines)) if lines[i].startswith("## ")), len(lines))
        before = "\n".join(lines[:start]).rstrip("\n")
        after = "\n".join(lines[end:])
        new = (before + "\n\n" if before else "") + section.rstrip("\n") + "\n" + \
            ("\n" + after + "\n" if after else "")
    tmp = path.with_suffix(".md.tmp")
    tmp.write_text(new, encoding="utf-8")
    os.replace(tmp, path)


def point_count(text):
    """``"200K"``, ``"1M"``, ``"1e6"`` or ``"50000"`` as a number of points."""
    text = text.strip().upper()
    scale = {"K": 1_000, "M": 1_000_000}.get(text[-1:], 1)
    return int(float(text[:-1] if scale > 1 else text) * scale)

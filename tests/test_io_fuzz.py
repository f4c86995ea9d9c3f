"""Fuzzing of featdet.io: no input crashes a reader or passes unchecked."""

from __future__ import annotations

from io import BytesIO
from pathlib import Path

import numpy as np
import plyfile
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from featdet import io
from featdet.errors import CloudFormatError

from io_support import assert_valid_cloud, vertex_table


# --------------------------------------------------------------------------- fuzzing


def _valid_plys() -> list[bytes]:
    """Small valid PLYs: ASCII, LE, BE; faces after the vertices; faces before them (plyfile path)."""
    vertex = plyfile.PlyElement.describe(vertex_table(5, seed=9), "vertex")
    face = np.empty(2, dtype=[("vertex_indices", "O")])
    face["vertex_indices"] = [np.array([0, 1, 2], np.int32), np.array([2, 3, 4, 0], np.int32)]
    face = plyfile.PlyElement.describe(face, "face")
    variants = [([vertex], True, "="), ([vertex], False, "<"), ([vertex], False, ">"),
                ([vertex, face], True, "="), ([vertex, face], False, "<"), ([face, vertex], False, ">")]
    out = []
    for elements, text, order in variants:
        buf = BytesIO()
        plyfile.PlyData(elements, text=text, byte_order=order).write(buf)
        out.append(buf.getvalue())
    return out


VALID_PLYS = _valid_plys()
# The file path from tmp_path is overwritten by every example, so sharing it is fine.
SETTINGS = settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])


def _check_read(path: Path) -> None:
    try:
        cloud = io.read_cloud(path)
    except CloudFormatError:
        return
    assert_valid_cloud(cloud)


@SETTINGS
@given(content=st.binary(max_size=600), ext=st.sampled_from(io.SUPPORTED_FORMATS))
def test_random_bytes_never_crash(tmp_path, content, ext):
    path = tmp_path / f"fuzz{ext}"
    path.write_bytes(content)
    _check_read(path)


@SETTINGS
@given(
    base=st.sampled_from(VALID_PLYS),
    edits=st.lists(
        st.tuples(st.sampled_from(["flip", "insert", "delete", "truncate"]),
                  st.floats(0, 1, exclude_max=True), st.integers(0, 255)),
        min_size=1, max_size=4,
    ),
)
def test_mutated_ply_never_crashes(tmp_path, base, edits):
    data = bytearray(base)
    for kind, where, byte in edits:
        if not data:
            break
        # Bias half of the edits into the header, where they matter most.
        end = data.find(b"end_header")
        span = end + 10 if end > 0 and byte % 2 else len(data)
        i = int(where * span) % len(data)
        if kind == "flip":
            data[i] = byte
        elif kind == "insert":
            data.insert(i, byte)
        elif kind == "delete":
            del data[i]
        else:
            del data[i:]
    path = tmp_path / "fuzz.ply"
    path.write_bytes(bytes(data))
    _check_read(path)


@SETTINGS
@given(base=st.sampled_from(VALID_PLYS), count=st.integers(0, 10**20))
def test_any_declared_count_never_crashes(tmp_path, base, count):
    path = tmp_path / "fuzz.ply"
    path.write_bytes(base.replace(b"element vertex 5", f"element vertex {count}".encode(), 1))
    _check_read(path)


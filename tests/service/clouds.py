"""Small clouds as file bytes, good and bad, for the service tests."""

from __future__ import annotations

import io
import zipfile

import numpy as np

PLY_XYZ = "property float x\nproperty float y\nproperty float z\n"


def ply_ascii(rows: list[str] | str, count: int | None = None, props: str = PLY_XYZ,
              extra_header: str = "") -> bytes:
    if isinstance(rows, str):
        rows = rows.splitlines()
    n = len(rows) if count is None else count
    head = f"ply\nformat ascii 1.0\n{extra_header}element vertex {n}\n{props}end_header\n"
    return (head + "".join(r + "\n" for r in rows)).encode()


def ply_binary(points: np.ndarray, count: int | None = None, extra: dict[str, np.ndarray] | None = None) -> bytes:
    n = len(points) if count is None else count
    fields = [("x", "<f4"), ("y", "<f4"), ("z", "<f4")]
    extra = extra or {}
    fields += [(name, v.dtype.newbyteorder("<").str) for name, v in extra.items()]
    table = np.empty(len(points), dtype=fields)
    table["x"], table["y"], table["z"] = np.asarray(points, dtype=np.float32).T
    for name, v in extra.items():
        table[name] = v
    names = {"f4": "float", "u1": "uchar", "i4": "int", "f8": "double"}
    props = "".join(f"property {names[np.dtype(t).str[1:]]} {name}\n" for name, t in fields)
    head = f"ply\nformat binary_little_endian 1.0\nelement vertex {n}\n{props}end_header\n".encode()
    return head + table.tobytes()


def xyz(points: np.ndarray) -> bytes:
    return "".join(f"{p[0]!r} {p[1]!r} {p[2]!r}\n" for p in np.asarray(points, dtype=float).tolist()).encode()


def npy(array: np.ndarray) -> bytes:
    buf = io.BytesIO()
    np.save(buf, array, allow_pickle=True)
    return buf.getvalue()


def npy_claiming(shape: tuple[int, ...], data: bytes = b"\0" * 96) -> bytes:
    """An NPY header declaring ``shape`` (float64), followed by only ``data``."""
    import numpy.lib.format as fmt

    buf = io.BytesIO()
    fmt.write_array_header_1_0(buf, {"descr": "<f8", "fortran_order": False, "shape": shape})
    return buf.getvalue() + data  # the writer puts the magic first


def npz(**arrays: np.ndarray) -> bytes:
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    return buf.getvalue()


def zip_of(files: dict[str, bytes]) -> bytes:
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as z:
        for name, data in files.items():
            z.writestr(name, data)
    return buf.getvalue()


def grid_plane(n: int = 20) -> np.ndarray:
    """n*n points on a regular grid in the plane z = 0 (a plane: no features)."""
    u, v = np.meshgrid(np.arange(n, dtype=float), np.arange(n, dtype=float))
    return np.c_[u.ravel(), v.ravel(), np.zeros(n * n)]


def line(n: int = 60) -> np.ndarray:
    return np.c_[np.linspace(0, 1, n), np.zeros(n), np.zeros(n)]


def cube(n: int, seed: int = 1) -> np.ndarray:
    from featdet import synthetic

    return synthetic.cube(n, seed=seed).points

"""Reader checks the service relies on: truncated, forged and hostile files."""

from __future__ import annotations

import numpy as np
import pytest

from featdet import io
from featdet.errors import CloudFormatError


@pytest.mark.parametrize("value", [9e307, -2e150, 1.0000001e100])
def test_huge_finite_coordinates_are_refused(tmp_path, value):
    # A flipped exponent bit: finite, but distances overflow and neighbour searches fail.
    pts = np.random.default_rng(0).random((50, 3))
    pts[7, 1] = value
    np.save(tmp_path / "c.npy", pts)
    with pytest.raises(CloudFormatError, match=r"too large to compute with .*point 7.*at most 1e\+100"):
        io.read_cloud(tmp_path / "c.npy")
    (tmp_path / "c.xyz").write_text("\n".join(" ".join(repr(float(v)) for v in p) for p in pts))
    with pytest.raises(CloudFormatError, match="line 8"):
        io.read_cloud(tmp_path / "c.xyz")


def test_large_but_sane_coordinates_are_read(tmp_path):
    pts = np.random.default_rng(0).random((50, 3)) * 1e7 + 6.4e6  # ECEF-like metres
    np.save(tmp_path / "c.npy", pts)
    assert np.array_equal(io.read_cloud(tmp_path / "c.npy").points, pts)

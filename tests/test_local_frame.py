"""featdet.stages.local_frame: detect runs on the cloud translated to an origin near its middle, so a
georeferenced cloud (coordinates ~1e6-5e6) is detected as the same cloud at the origin, and what detect
returns is in the input frame."""

from __future__ import annotations

import math

import numpy as np
import pytest

import featdet
from featdet import _backend, synthetic
from featdet.cloud import PointCloud
from featdet.stages import local_frame

BACKENDS = ["numpy"] + (["numba"] if _backend.HAVE_NUMBA else [])
OFFSETS = (1e6, 5e6)


def _on_grid(points: np.ndarray, step: float = 2.0**-24) -> np.ndarray:
    """``points`` rounded to multiples of ``step`` (6e-8: below any spacing here). Moved by 1e6 or 5e6
    (ulp 2^-30 at most) they stay exact, and so do the frame's origin (a coordinate of the cloud) and differences:
    the shifted cloud's local frame is then bit for bit the unshifted one's, and so is everything after."""
    return np.round(points / step) * step


def _noisy_cube(n: int) -> np.ndarray:
    """Noise of one spacing (service.memory_measure's cube): the normal filter declines, the clip runs."""
    p = synthetic.cube(n, seed=1).points
    return p + np.random.default_rng(0).normal(0.0, math.sqrt(6.0 / n), p.shape)


CLOUDS = {
    "clean": lambda: synthetic.cube(3000, seed=4).points,  # crease_faces and its smooth test
    "filtered": lambda: synthetic.two_planes(4000, seed=3, noise=0.003).points,  # the normal filter runs
    "clipped": lambda: _noisy_cube(3000),
}


def test_the_local_frame_is_the_rounded_median_and_loses_nothing():
    from featdet.mesh import fandisk

    near = _on_grid(fandisk(3000, seed=2).points)
    pts = near + 5e6
    cloud = PointCloud.from_arrays(pts)
    local, origin = local_frame(cloud)
    median = np.sort(pts, axis=0)[(len(pts) - 1) // 2]  # per-axis lower median
    lo, hi = np.percentile(pts, [1.0, 99.0], axis=0)
    q = 2.0 ** np.ceil(np.log2(np.max(hi - lo)))
    np.testing.assert_array_equal(origin, np.round(median / q) * q)
    np.testing.assert_array_equal(local.points + origin, pts)  # exact: every input digit kept
    assert np.abs(local.points).max() <= 2 * np.ptp(pts, axis=0).max()
    assert local.normals is cloud.normals and local.points is not pts
    # Moved by a multiple of q (5e6 = 625000 x 8, Fandisk's q) a cloud gets the same local cloud, bit for bit.
    assert q == 8.0
    np.testing.assert_array_equal(local_frame(PointCloud.from_arrays(near))[0].points, local.points)
    # Raw (not on a grid) far coordinates: the subtraction is still exact (both multiples of the ulp).
    raw = fandisk(3000, seed=2).points + 1e6
    got, at = local_frame(PointCloud.from_arrays(raw))
    np.testing.assert_array_equal(got.points + at, raw)
    # A cloud within q/2 of the origin is not moved (the detector without this stage, bit for bit), so the
    # frame is idempotent: a cloud already centred is itself (no copy).
    assert local_frame(local)[0] is local


@pytest.mark.parametrize("far", [1e30, -1e100])
def test_a_far_outlier_does_not_move_the_frame_off_the_cloud(far):
    # A bounding box's centre would be far / 2, where the rest of the cloud rounds to one point.
    pts = synthetic.cube(2000, seed=1).points + 1e6
    pts[7] = far
    local, origin = local_frame(PointCloud.from_arrays(pts))
    assert np.all(np.abs(origin - 1e6) <= 1.0)
    np.testing.assert_array_equal(np.delete(local.points, 7, axis=0) + origin, np.delete(pts, 7, axis=0))
    assert np.all(origin % 1.0 == 0.0)  # a multiple of q (here 1: the cube's unit spread)
    # A huge cloud's origin comes from a strided sample: still central, still a multiple of q.
    big = np.repeat(pts, 40, axis=0)[: 70_000]
    big_local, big_origin = local_frame(PointCloud.from_arrays(big))
    assert np.all(np.abs(big_origin - 1e6) <= 1.0) and np.all(big_origin % 1.0 == 0.0)


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("kind", sorted(CLOUDS))
def test_labels_do_not_depend_on_where_the_cloud_lies(monkeypatch, backend, kind):
    """The same cloud at the origin and moved by 1e6 and 5e6 along every axis: the same labels, saliency,
    boundary scores and normals, on both backends (before the local frame the compiled face kernels left
    ~26 % of their rows to the NumPy reference at 1e6, and the plane fits read coordinates 1e6 times larger)."""
    monkeypatch.setattr(_backend, "BACKEND", backend)
    pts = _on_grid(CLOUDS[kind]())
    base = featdet.detect(pts)
    assert base.feature.any()
    for offset in OFFSETS:
        moved = featdet.detect(pts + offset)
        np.testing.assert_array_equal(moved.labels, base.labels, err_msg=f"{kind}, offset {offset:g}")
        np.testing.assert_array_equal(moved.saliency, base.saliency)
        np.testing.assert_array_equal(moved.boundary_score, base.boundary_score)
        np.testing.assert_array_equal(moved.normals, base.normals)
        assert moved.diagnostics == base.diagnostics
        assert "origin" in moved.timings


@pytest.mark.parametrize("backend", BACKENDS)
def test_a_tiled_run_is_detected_in_its_local_frame(monkeypatch, backend):
    """featdet.tiling.detect_tiled translates the whole cloud once: its tiles and its own selection stages
    read local coordinates, and a moved cloud's tiled run equals the unmoved one's."""
    from featdet.tiling import detect_tiled

    monkeypatch.setattr(_backend, "BACKEND", backend)
    pts = _on_grid(synthetic.cube(3000, seed=4).points)
    params = {"tile_points": 1000}
    base = featdet.detect(pts, params, map_tiles=map)
    assert base.timings["tiles"] > 0 and "origin" in base.timings
    seen = []
    import featdet.tiling.run as tiled_run

    real = tiled_run.run_tile
    monkeypatch.setattr(tiled_run, "run_tile", lambda task: seen.append(task.points) or real(task))
    for offset in OFFSETS:
        moved = featdet.detect(pts + offset, params, map_tiles=map)
        np.testing.assert_array_equal(moved.labels, base.labels)
        np.testing.assert_array_equal(moved.saliency, base.saliency)
    direct = detect_tiled(pts + 5e6, featdet.parse_params(params), map_tiles=map)
    np.testing.assert_array_equal(direct.labels, base.labels)
    assert seen and max(np.abs(p).max() for p in seen) <= np.ptp(pts, axis=0).max()  # the tiles' points: local


def test_what_detect_returns_is_in_the_input_frame():
    """Nothing a Detection holds is a position (labels, scores, normals, lengths: the same for a moved
    cloud); what the applications build from it reads the input cloud, so lies in the input frame: the
    feature lines of the cloud moved by 5e6 are the unmoved cloud's, moved by 5e6."""
    from featdet.applications import extract_feature_lines

    pts = _on_grid(synthetic.cube(3000, seed=4).points)
    base = featdet.detect(pts)
    moved = featdet.detect(pts + 5e6)
    assert moved.params == base.params  # the resolved lengths (spacing, radii) are the same
    lines = extract_feature_lines(pts, base.feature, base.params.spacing)
    far = extract_feature_lines(pts + 5e6, moved.feature, moved.params.spacing)
    assert len(lines.polylines) > 0 and len(far.polylines) == len(lines.polylines)
    np.testing.assert_allclose(far.nodes, lines.nodes + 5e6, rtol=0, atol=1e-6)
    assert np.abs(far.nodes - 5e6).max() <= 1.0 + 1e-6  # the cube's frame, not the local one

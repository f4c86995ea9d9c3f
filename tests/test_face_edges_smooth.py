"""face_edges_smooth: on a filtered cloud, the face projection's faces veto the features whose row
they hold with no sharp pair (docs/method.md, thirteenth pass)."""

import numpy as np

import featdet
import noise_support
from featdet import synthetic
from featdet.levers.facelines import smooth_face_rows
from featdet.params import PRESETS


def test_smooth_face_rows_needs_the_whole_row_on_faces_and_no_line():
    face = np.array([0, 0, 1, 1, -1])
    rows = np.array([[0, 1, 2], [1, 0, 3], [2, 3, 4], [3, 2, 1], [4, 3, 2]])
    distance = np.array([np.inf, 0.4, np.inf, np.inf, np.inf])
    got = smooth_face_rows(distance, face, rows)
    # 0: two faces, no line; 1: a line; 2 and 4: a point of no face in the row; 3: on faces, no line.
    np.testing.assert_array_equal(got, [True, False, False, True, False])
    # Chunked as one block.
    from featdet.levers import facelines

    old = facelines.SMOOTH_CHUNK
    try:
        facelines.SMOOTH_CHUNK = 2
        np.testing.assert_array_equal(smooth_face_rows(distance, face, rows), got)
    finally:
        facelines.SMOOTH_CHUNK = old


def test_off_by_default_and_in_the_paper_preset():
    assert PRESETS["default"]["face_edges_smooth"] is False
    assert PRESETS["paper"]["face_edges_smooth"] is False
    assert featdet.parse_params({"face_edges_smooth": True, "tile_points": 100_000}).face_edges_smooth


def test_the_veto_only_removes_and_keeps_a_noisy_cubes_edges(noisy_cube, shared_runs):
    c, noisy = noisy_cube
    off = shared_runs.detect(noise_support.NOISY_CUBE, noisy)
    on = featdet.detect(noisy, {"face_edges_smooth": True})
    assert on.diagnostics["denoising"] == "normal_filter"
    a, b = off.feature, on.feature
    assert not np.any(b & ~a)  # a veto: nothing added
    assert np.any(a & ~b)  # and it removes some (measured: 5 of 893)
    truth = c.feature
    # The cube's edges have a face-pair line in their rows: the veto keeps them.
    assert np.count_nonzero(b & truth) >= 0.99 * np.count_nonzero(a & truth)
    # What it removed lies away from the edges (rows on one face, or faces meeting at < 30°).
    assert np.count_nonzero(a & ~b & truth) <= np.count_nonzero(a & ~b & ~truth)


def test_the_veto_is_inert_on_a_clean_cloud(shared_runs):
    c = synthetic.cube(6000, seed=1)
    np.testing.assert_array_equal(featdet.detect(c.points, {"face_edges_smooth": True}).labels,
                                  shared_runs.detect(noise_support.CLEAN_CUBE, c.points).labels)


def test_tiled_veto_reads_each_tiles_faces(shared_runs):
    # The filter tiles return their core points' smooth rows (from their own faces), as their
    # face-pair distances: the labels agree with the untiled run's as the face projection's do.
    pts = synthetic.two_planes(8_000, seed=3, noise=0.003).points
    untiled = featdet.detect(pts, {"face_edges_smooth": True})
    assert untiled.diagnostics["denoising"] == "normal_filter"
    tiled = featdet.detect(pts, {"face_edges_smooth": True, "tile_points": 2_000}, map_tiles=map)
    tiled_off = shared_runs.detect(noise_support.TWO_PLANES, pts, {"tile_points": 2_000})
    assert np.mean(tiled.labels == untiled.labels) >= 0.999
    assert not np.any(tiled.feature & ~tiled_off.feature)
    assert np.any(tiled_off.feature & ~tiled.feature)  # the tiles' rows veto (measured: 2 points)


def test_core_face_lines_of_some_points_are_the_whole_clouds_at_them(noisy_cube):
    # stages.core_face_lines, which face_lines and the filter and slab tiles read: the answers of the
    # points asked (``core``, in its order: a tile's core by cloud id) are the whole cloud's at them,
    # and every point asked counts the short pairs of the whole cloud.
    from featdet.levers.denoise import gated_normal_filter
    from featdet.levers.faces import face_projected
    from featdet.neighbors import knn
    from featdet.params import parse_params
    from featdet.stages import core_face_lines, spacing_and_noise

    _, noisy = noisy_cube
    params = parse_params({})
    noise = spacing_and_noise(noisy, params)[0].noise
    rows = knn(noisy, params.k_normals + 1)
    work, _, normals = gated_normal_filter(noisy, rows)
    _, info = face_projected(noisy, work, normals, rows, noise, params.denoise * noise)
    fits = (info["face"], rows, info["centroids"], info["frames"], info["coefs"])
    distance, counts, smooth = core_face_lines(noisy, *fits, smooth=True)
    assert np.isfinite(distance).any() and smooth.any() and counts.short > 0
    core = np.random.default_rng(0).permutation(noisy.shape[0])[: noisy.shape[0] // 3]
    part, _, part_smooth = core_face_lines(noisy, *fits, core=core, smooth=True)
    np.testing.assert_array_equal(part, distance[core])
    np.testing.assert_array_equal(part_smooth, smooth[core])
    assert core_face_lines(noisy, *fits, core=core)[2] is None
    every = core_face_lines(noisy, *fits, core=np.arange(noisy.shape[0]))[1]
    assert (every.short, every.rows, every.points) == (counts.short, counts.rows, counts.points)
    np.testing.assert_array_equal(every.scales, counts.scales)

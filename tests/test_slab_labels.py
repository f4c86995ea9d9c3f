"""``slab_labels``: a slab-moved cloud's labels read against its walls (docs/method.md, sixteenth pass)."""

from __future__ import annotations

import numpy as np
import pytest

import featdet
from featdet.errors import ParameterError
from featdet.levers.slabedges import (LINE_MIN_POINTS, line_band, line_band_reference, wall_ids, wall_interior,
                                      wall_interior_reference)
from featdet.metrics import score
from featdet.params import parse_params


def test_option_and_presets():
    assert parse_params({}).slab_labels == "wall_band"
    assert parse_params({"preset": "paper"}).slab_labels == "off"
    assert parse_params({"slab_labels": "band"}).slab_labels == "band"
    with pytest.raises(ParameterError):
        parse_params({"slab_labels": "yes"})


def test_wall_ids_pair_a_slabs_sides():
    # Surfaces 0 and 2 are one slab's sides, 1 has no partner; -1 is no surface.
    face = np.array([0, 2, 1, -1, 2, 3])
    partner = np.array([2, -1, 0, 4, 3])
    np.testing.assert_array_equal(wall_ids(face, partner), [0, 0, -1, -1, 0, 3])


def _two_faces(n=30, gap=1.0):
    """Two parallel noise-free grid faces ``gap`` apart (spacing 1), as a slab's moved sides."""
    x, y = np.meshgrid(np.arange(n, dtype=float), np.arange(n, dtype=float))
    face = np.c_[x.ravel(), y.ravel(), np.zeros(n * n)]
    return np.r_[face, face + [0.0, 0.0, gap]]


def test_wall_interior_drops_only_balls_on_one_wall_away_from_rims():
    p = _two_faces()
    m = p.shape[0] // 2
    wall = np.zeros(p.shape[0], dtype=np.int64)
    rim = np.zeros(p.shape[0], dtype=bool)
    rim[(p[:, 0] == 0)] = True  # the wall's rim at x = 0
    wall[(p[:, 0] >= 25)] = 5  # another wall from x = 25 on
    wall[(p[:, 1] == 15) & (p[:, 0] == 10)] = -1  # one point of no surface
    feature = np.ones(p.shape[0], dtype=bool)
    out = wall_interior(p, feature, wall, rim, 2.0)
    x, y = p[:, 0], p[:, 1]
    # A ball (radius 2) reaching the rim, the other wall or the point of no surface keeps its feature.
    assert not out[x <= 2].any()
    assert not out[(x >= 23) & (x <= 26)].any()
    assert not out[(np.hypot(x - 10, y - 15) <= 2)].any()
    # Inside, every feature of the first wall is dropped (on both sides); a feature elsewhere is not one.
    inner = (x >= 3) & (x <= 22) & (np.hypot(x - 10, y - 15) > 2.3)
    assert out[inner].all() and out[:m][inner[:m]].all() and out[m:][inner[m:]].all()
    # Only features are dropped.
    none = wall_interior(p, np.zeros(p.shape[0], dtype=bool), wall, rim, 2.0)
    assert not none.any()


def test_line_band_widens_a_line_to_its_width_and_leaves_a_blob():
    rng = np.random.default_rng(0)
    x, y = np.meshgrid(np.arange(60, dtype=float), np.arange(40, dtype=float))
    p = np.c_[x.ravel() + rng.normal(0, 0.05, x.size), y.ravel() + rng.normal(0, 0.05, x.size), np.zeros(x.size)]
    d = np.abs(p[:, 1] - 20)
    # The line y = 20: 70 % of its row labelled, and a few labels one row off it (the band's scatter).
    feature = ((d < 0.5) & (rng.random(x.size) < 0.7)) | ((d > 0.5) & (d < 1.5) & (rng.random(x.size) < 0.15))
    band = line_band(p, feature, 4.0, 1.2)
    assert band[feature].all()
    inside = (d <= 1.1) & (p[:, 0] > 4) & (p[:, 0] < 55)
    assert band[inside].mean() > 0.75 > 0.4 > feature[inside].mean()  # the rows beside the line now labelled
    # The off-line labels were projected onto the line, not widened (away from its ends, whose windows are one-sided).
    assert not band[(d > 1.2 + 0.2) & (p[:, 0] > 4) & (p[:, 0] < 55)].any()
    # A compact blob is no line: its labels stay where they are, widened by the width only.
    blob = np.hypot(p[:, 0] - 10, p[:, 1] - 5) <= 1.0
    out = line_band(p, blob, 4.0, 0.5)
    assert not out[np.hypot(p[:, 0] - 10, p[:, 1] - 5) > 1.6].any()


def _noisy_plate_and_truth(n: int = 60, gap: float = 1.5, seed: int = 7):
    """A plate ``gap`` spacings thick: two faces of n x n points on a jittered grid (spacing 1, as a mesh's
    sampling), isotropic noise of half a spacing; its truth the points whose clean position lies within
    one spacing of the plate's outline (the faces' edges along its rim; ``tm_1002_tray_bottom``'s kind)."""
    rng = np.random.default_rng(seed)
    x, y = np.meshgrid(np.arange(n, dtype=float), np.arange(n, dtype=float))
    f = np.c_[x.ravel(), y.ravel()] + rng.uniform(-0.3, 0.3, (n * n, 2))
    clean = np.r_[np.c_[f, np.zeros(n * n)], np.c_[f, np.full(n * n, gap)]]
    noisy = clean + rng.normal(0.0, 0.5, clean.shape)
    return noisy, np.minimum(clean[:, :2], (n - 1) - clean[:, :2]).min(axis=1) <= 1.0


def test_the_noisy_plates_outline_scores_higher():
    # Off, the balls that hold both moved faces label the plate's inside (0.20 of the points for a 0.095
    # truth: F1 0.344); read against the wall, 0.15 (F1 0.484, measured). The band alone does not gain here.
    noisy, truth = _noisy_plate_and_truth()
    off = featdet.detect(noisy, {"slab_labels": "off"})
    on = featdet.detect(noisy)
    assert off.diagnostics["denoising"] == on.diagnostics["denoising"] == "slabs"
    f_off, f_on = score(off.labels != 0, truth)["f1"], score(on.labels != 0, truth)["f1"]
    assert f_on > f_off + 0.1
    assert np.count_nonzero(on.labels) < np.count_nonzero(off.labels)


def test_inert_off_the_slab_path_and_tiled():
    from tests.noise_support import noisy_cube

    c, noisy = noisy_cube(0.3, 6000)
    for cloud in (c.points, noisy):  # noise-free; noisy, filtered or clipped
        a = featdet.detect(cloud)
        b = featdet.detect(cloud, {"slab_labels": "off"})
        assert a.diagnostics["denoising"] != "slabs"
        np.testing.assert_array_equal(a.labels, b.labels)
    # Tiled runs read each slab tile's walls (a wall spanning tiles is one wall a tile part): the plate's
    # outline gains there too.
    plate, truth = _noisy_plate_and_truth()
    a = featdet.detect(plate, {"tile_points": 4000}, map_tiles=map)
    b = featdet.detect(plate, {"tile_points": 4000, "slab_labels": "off"}, map_tiles=map)
    assert a.diagnostics["denoising"] == "slabs"
    assert score(a.labels != 0, truth)["f1"] > score(b.labels != 0, truth)["f1"] + 0.05


def _random_cases():
    """Random clouds for the fast kernels against their references: features none, all, a few (balls of
    fewer than LINE_MIN_POINTS labels), exactly collinear, duplicate points."""
    rng = np.random.default_rng(3)
    p = rng.uniform(0, 10, (1500, 3))
    line = np.c_[np.linspace(0, 10, 300), np.full(300, 5.0), np.full(300, 5.0)]  # exactly collinear
    dup = np.repeat(rng.uniform(0, 10, (40, 3)), 8, axis=0)  # duplicate points
    q = np.r_[p, line, dup]
    n = q.shape[0]
    yield q, np.zeros(n, dtype=bool)
    yield q, np.ones(n, dtype=bool)
    yield q, rng.random(n) < 0.3
    few = np.zeros(n, dtype=bool)
    few[rng.choice(n, LINE_MIN_POINTS, replace=False)] = True  # fewer than LINE_MIN_POINTS in most balls
    yield q, few
    only = np.zeros(n, dtype=bool)
    only[1500:1800] = True  # the collinear labels alone
    yield q, only
    dups = np.zeros(n, dtype=bool)
    dups[1800:] = True  # the duplicates alone: every ball's points coincide
    yield q, dups


def _fast_equals_reference():
    rng = np.random.default_rng(4)
    for q, feature in _random_cases():
        n = q.shape[0]
        wall = rng.integers(-1, 3, n)
        wall[rng.random(n) < 0.7] = 1  # mostly one wall: many balls on it
        rim = rng.random(n) < 0.01
        for radius in (0.5, 1.5):
            np.testing.assert_array_equal(wall_interior(q, feature, wall, rim, radius),
                                          wall_interior_reference(q, feature, wall, rim, radius))
        from scipy.spatial import cKDTree

        tree = cKDTree(q)
        np.testing.assert_array_equal(wall_interior(q, feature, wall, rim, 1.5, tree),
                                      wall_interior_reference(q, feature, wall, rim, 1.5))
        for reach, width in ((1.0, 0.3), (3.0, 0.8)):
            np.testing.assert_array_equal(line_band(q, feature, reach, width),
                                          line_band_reference(q, feature, reach, width))


@pytest.mark.parametrize("backend", ["numpy", "numba"])
def test_fast_kernels_on_each_backend(backend, monkeypatch):
    if backend == "numba" and not featdet._backend.HAVE_NUMBA:
        pytest.skip("numba is not installed")
    monkeypatch.setattr(featdet._backend, "BACKEND", backend)
    _fast_equals_reference()


def test_inert_with_face_edges_off_and_repeatable():
    # The walls ride on the slabs' face-pair lines: with face_edges='off' there are none, the stage is inert.
    plate, _ = _noisy_plate_and_truth()
    a = featdet.detect(plate, {"face_edges": "off"})
    b = featdet.detect(plate, {"face_edges": "off", "slab_labels": "off"})
    assert a.diagnostics["denoising"] == "slabs"
    np.testing.assert_array_equal(a.labels, b.labels)
    # Two runs of the defaults give the same labels.
    np.testing.assert_array_equal(featdet.detect(plate).labels, featdet.detect(plate).labels)


def test_tiled_wall_ids_are_unique_across_tiles():
    from featdet.stages import spacing_and_noise
    from featdet.tiling.geometry import kd_cells
    from featdet.tiling.slabs import tiled_slabs

    plate, _ = _noisy_plate_and_truth()
    params = parse_params({})
    stats = spacing_and_noise(plate, params)[0]
    cells = kd_cells(plate, 1500)
    work, info = tiled_slabs(plate, params, cells, map, stats.spacing, stats.noise)
    assert work is not None and len(cells) > 2
    wall = info["lines"].walls.wall
    tiles = [set(np.unique(wall[ids][wall[ids] >= 0]).tolist()) for ids, _, _ in cells]
    # The plate's one wall is a wall a tile part: an id in each tile, none in two.
    assert all(tiles) and sum(len(t) for t in tiles) == len(set().union(*tiles)) >= len(cells)
    # Nor with face_edges='off': no lines, no walls.
    assert "lines" not in tiled_slabs(plate, parse_params({"face_edges": "off"}), cells, map, stats.spacing,
                                      stats.noise)[1]

"""``declined_walls='slabs'``: a thin wall's two faces denoised as the two surfaces of one region
(featdet/levers/slabs.py, ``slab_projected``), on the clouds the normal filter declines."""

from __future__ import annotations

import numpy as np
import pytest

import featdet
import noise_support
from featdet.errors import ParameterError
from featdet.levers import slabs
from featdet.neighbors import knn
from featdet.params import PRESETS, parse_params


def _otsu_share_reference(values: np.ndarray) -> tuple[float, float]:
    """Every cut between consecutive sorted values, the between-group variance by its definition."""
    s = np.sort(values)
    best, cut = -1.0, 0.0
    for i in range(1, s.size):
        a, b = s[:i], s[i:]
        between = a.size * b.size / s.size**2 * (a.mean() - b.mean()) ** 2
        if between > best:
            best, cut = between, 0.5 * (s[i - 1] + s[i])
    return best / s.var(), cut


def test_otsu_share_agrees_with_the_reference():
    rng = np.random.default_rng(0)
    for n in (2, 3, 10, 57):
        v = rng.normal(size=n)
        share, cut = slabs.otsu_share(v)
        ref_share, ref_cut = _otsu_share_reference(v)
        assert share == pytest.approx(ref_share, rel=1e-9) and cut == pytest.approx(ref_cut)
    assert slabs.otsu_share(np.ones(5))[0] == 0.0
    # One Gaussian face explains ~2/π of its variance; two faces 4σ apart far more.
    one = slabs.otsu_share(rng.normal(size=20_000))[0]
    two = slabs.otsu_share(np.r_[rng.normal(-2, 1, 10_000), rng.normal(2, 1, 10_000)])[0]
    assert abs(one - 2 / np.pi) < 0.01 and two > 0.75 > slabs.SLAB_SHARE > one


def _wall(gap: float, sigma: float, n: int = 4000, seed: int = 7):
    """Two parallel sheets z = 0 and z = gap·h of n points each on the unit square (spacing
    h = 1/sqrt(n)), with isotropic Gaussian noise sigma·h (the cadset's kind): the noisy points,
    the clean ones, the inner mask and h."""
    rng = np.random.default_rng(seed)
    h = 1.0 / np.sqrt(n)
    xy = rng.random((2 * n, 2))
    clean = np.c_[xy, np.repeat([0.0, gap * h], n)]
    inner = ((xy > 0.1) & (xy < 0.9)).all(axis=1)
    return clean + rng.normal(0.0, sigma * h, clean.shape), clean, inner, h


def _to_faces(q: np.ndarray, gap: float) -> np.ndarray:
    """Distance (a length) of each point to the nearer of the two sheets z = 0 and z = gap."""
    return np.minimum(np.abs(q[:, 2]), np.abs(q[:, 2] - gap))


def test_a_noisy_thin_wall_keeps_its_two_faces_apart():
    # A wall 2 spacings thick at noise 0.5 spacings (4σ): the normal filter's gate declines it
    # (its 17-NN normals straddle both faces: σ_r 0.69); the 65-NN normals are the wall's, and
    # the growth's height limit (4σ) exceeds the thickness, so one region holds both faces and
    # Otsu's split of its heights reads two surslabs. Every point then lies on one of them
    # (measured: RMS distance to the nearer true face 0.48 -> 0.17 spacings).
    # (The outline points keep their input, outline_points: here the square's border, and 12 % of
    # the inside, whose uniformly random sampling leaves rows as one-sided; measured with them
    # 0.48 -> 0.22 spacings. The surfaces' own denoising is what this test reads: outline off.)
    noisy, clean, inner, h = _wall(2.0, 0.5)
    rows = knn(noisy, 17)
    moved, info = slabs.slab_projected(noisy, rows, 0.5 * h, 4 * 0.5 * h, outline=False)
    assert info["wall_share"] > 0.95 and info["slabs"] >= 2
    before = np.sqrt(np.mean(_to_faces(noisy[inner], 2 * h) ** 2)) / h
    after = np.sqrt(np.mean(_to_faces(moved[inner], 2 * h) ** 2)) / h
    assert after < 0.45 * before
    # The faces stay 2 spacings apart (not merged onto the mid-plane as the filter would).
    top = moved[inner, 2] > h
    assert abs(np.median(moved[inner][top, 2]) - 2 * h) < 0.1 * h and abs(np.median(moved[inner][~top, 2])) < 0.1 * h
    assert 0.4 < top.mean() < 0.6
    # Only along the normal: the tangential positions of the points on the two sides are the input's.
    # (The second pass's planes are fitted to the few points of no side, here noise tails, whose
    # planes tilt: measured, one plane of 25 points, moved at most 0.12 h sideways.)
    sides = info["face"] >= 0
    sides[sides] = info["face"][sides] < info["faces"] - info["strips"]
    assert sides.mean() > 0.95
    np.testing.assert_allclose(moved[sides, :2], noisy[sides, :2], atol=1e-2 * h)
    # The noise is read off the surfaces (σ_f: within 30 % of σ).
    assert 0.7 * 0.5 * h < info["noise"] < 1.3 * 0.5 * h


def test_a_wall_thicker_than_the_growths_reach_is_two_regions():
    # 3 spacings apart, beyond the growth's 4σ = 2 spacings: each face is its own region and
    # one surface (measured: RMS error 0.50 -> 0.35 spacings; what is left are the noise's tails,
    # the points beyond 2σ_f of every surface of their row, which keep their input position).
    noisy, clean, inner, h = _wall(3.0, 0.5)
    moved, info = slabs.slab_projected(noisy, knn(noisy, 17), 0.5 * h, 4 * 0.5 * h)
    assert info["slabs"] == 0 and info["faces"] >= 2
    err = lambda q: np.sqrt(np.mean((q[inner, 2] - clean[inner, 2]) ** 2)) / h
    assert err(moved) < 0.8 * err(noisy)


def test_one_noisy_face_is_no_slab():
    # A single noisy sheet: Otsu's split of one Gaussian explains ~0.64 < 0.70, so it stays one
    # surface, and its points move onto it.
    rng = np.random.default_rng(2)
    n = 6000
    h = 1.0 / np.sqrt(n)
    clean = np.c_[rng.random((n, 2)), np.zeros(n)]
    noisy = clean + rng.normal(0.0, 0.5 * h, clean.shape)
    moved, info = slabs.slab_projected(noisy, knn(noisy, 17), 0.5 * h, 2 * h, outline=False)
    assert info["wall_share"] == 0.0 and info["share"] > 0.95
    assert np.sqrt(np.mean(moved[:, 2] ** 2)) < 0.3 * np.sqrt(np.mean(noisy[:, 2] ** 2))
    # With the outline points kept at their input (the default), still well denoised (measured 0.34).
    moved, info = slabs.slab_projected(noisy, knn(noisy, 17), 0.5 * h, 2 * h)
    assert np.sqrt(np.mean(moved[:, 2] ** 2)) < 0.4 * np.sqrt(np.mean(noisy[:, 2] ** 2))


def test_declined_walls_option():
    assert PRESETS["default"]["declined_walls"] == "slabs" and PRESETS["paper"]["declined_walls"] == "off"
    assert parse_params({}).declined_walls == "slabs"
    assert parse_params({"preset": "paper"}).declined_walls == "off"
    assert parse_params({"declined_walls": "off"}).declined_walls == "off"
    with pytest.raises(ParameterError):
        parse_params({"declined_walls": "yes"})
    # Tiled runs compute the slabs in tiles (featdet/tiling/slabs.py).
    assert parse_params({"declined_walls": "slabs", "tile_points": 100_000}).declined_walls == "slabs"


def test_declined_walls_acts_only_where_the_filter_declines(shared_runs):
    from featdet import synthetic
    # A noise-free cloud is never denoised: identical labels.
    c = synthetic.cube(4000, seed=1)
    a = shared_runs.detect(noise_support.CUBE_4K, c.points)
    b = featdet.detect(c.points, {"declined_walls": "off"})
    np.testing.assert_array_equal(a.labels, b.labels)
    # The noisy wall: the filter declines, and with the option (the default) the detection runs on the slabs.
    noisy, *_ = _wall(2.0, 0.5)
    off = featdet.detect(noisy, {"declined_walls": "off"})
    on = featdet.detect(noisy)
    assert off.diagnostics["denoising"] == "clip"
    assert on.diagnostics["denoising"] == "slabs"
    assert on.params.noise_abs == 0.0  # the moved cloud reads no noise: the clean path decides
    assert not np.array_equal(on.normals, off.normals)  # the detection read other positions


def _ordered(points):
    """The points in the spatial order the detection (and each tile) works in, and that order."""
    from featdet.cloud import PointCloud
    from featdet.stages import spatially_ordered

    q, perm, *_ = spatially_ordered(PointCloud.from_arrays(points, None), None)
    return q, perm


def test_one_slab_tile_is_the_untiled_projection():
    # featdet.tiling.slabs with one cell: its pass 1 gathers every surface point's residual (σ_f:
    # their median), its pass 2 keeps, joins and moves with that σ_f: slab_projected's points.
    from featdet.stages import cloud_stats
    from featdet.tiling import kd_cells
    from featdet.tiling.slabs import tiled_slabs

    noisy, *_ , h = _wall(2.0, 0.5)
    params = parse_params({"declined_walls": "slabs"})
    stats = cloud_stats(noisy, params)
    q, perm = _ordered(noisy)
    ref, info = slabs.slab_projected(q, knn(q, params.k_normals + 1), stats.noise, params.denoise * stats.noise)
    want = np.empty_like(ref)
    want[perm] = ref
    got, tinfo = tiled_slabs(noisy, params, kd_cells(noisy, 10 * noisy.shape[0]), map, stats.spacing, stats.noise)
    assert tinfo["noise"] == pytest.approx(info["noise"], rel=1e-12)
    assert tinfo["wall_share"] == info["wall_share"] > slabs.SLAB_WALL_SHARE
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-9 * h)


def test_slab_tiles_on_a_noisy_wall():
    # Tiles of 2,000 core points (4 of them on the 8,000-point wall, some rerun with a wider
    # halo): a region spanning tiles is fitted per tile part, so the positions differ from the
    # untiled ones, but the wall is denoised as well (measured: RMS distance to the nearer true
    # face 0.48 -> 0.24 spacings untiled, 0.19 tiled; σ_f 0.0069 and 0.0076; wall share 0.87, 0.95).
    from featdet.stages import cloud_stats
    from featdet.tiling import kd_cells
    from featdet.tiling.slabs import run_slab_tile, tiled_slabs, SlabTask

    noisy, clean, inner, h = _wall(2.0, 0.5)
    params = parse_params({"declined_walls": "slabs", "tile_points": 2_000})
    stats = cloud_stats(noisy, params)
    ref, info = slabs.slab_projected(noisy, knn(noisy, params.k_normals + 1), stats.noise,
                                     params.denoise * stats.noise)
    cells = kd_cells(noisy, 2_000)
    assert len(cells) == 4
    got, tinfo = tiled_slabs(noisy, params, cells, map, stats.spacing, stats.noise)
    assert tinfo["reruns"] >= 1  # the first halos were certified too narrow for some tiles
    assert abs(tinfo["noise"] / info["noise"] - 1) < 0.15
    assert tinfo["wall_share"] > 0.8 and info["wall_share"] > 0.8
    rms = lambda q: np.sqrt(np.mean(_to_faces(q[inner], 2 * h) ** 2)) / h
    assert rms(got) < 0.5 * rms(noisy) and rms(got) < 1.1 * rms(ref)
    # A tile whose halo cannot hold its core rows' 65 nearest asks for a wider one.
    ids, lo, hi = cells[0]
    core = np.zeros(noisy.shape[0], dtype=bool)
    core[ids] = True
    task = SlabTask(0, noisy[core], np.ones(ids.size, dtype=bool), lo, hi, 0.0, params,
                    params.denoise * stats.noise)
    assert run_slab_tile(task).needed_halo > 0


def test_tiled_detection_runs_the_slabs(runs):
    # A tiled run of the declined wall: the slabs ran in its tiles and the tiles detect on the
    # moved cloud, which reads no noise (the clean path), as the untiled run.
    noisy, *_ = _wall(2.0, 0.5)
    untiled = runs.detect("wall 2.0 0.5", noisy, {"declined_walls": "slabs"})
    tiled = runs.detect("wall 2.0 0.5", noisy, {"declined_walls": "slabs", "tile_points": 4_000})
    off = runs.detect("wall 2.0 0.5", noisy, {"declined_walls": "off", "tile_points": 4_000})
    assert "slabs" in tiled.timings and "slabs" not in off.timings
    assert untiled.diagnostics["denoising"] == tiled.diagnostics["denoising"] == "slabs"
    assert off.diagnostics["denoising"] == "clip"
    assert tiled.params.noise_abs == untiled.params.noise_abs == 0.0
    # Not the same positions (each tile's part of the wall's region fitted on its own), so not the
    # same labels: this wall has no crease, and what either run labels is the noise left on its
    # faces (measured: 18.6 % of the points untiled, 12.5 % tiled). The tiled moved cloud must be
    # no noisier than the untiled one; the real parts' F1 against their truth is test_tiling's.
    assert np.count_nonzero(tiled.labels) <= np.count_nonzero(untiled.labels) * 1.1
    assert np.count_nonzero(tiled.labels) < 0.25 * tiled.labels.size


def test_tiled_slabs_run_in_the_librarys_cells():
    # A slab tile costs more a point than a detection tile (featdet.tiling.slabs.SLAB_TILE_COST_RATIO,
    # service.memory's figures), so the slabs run in the kd cells of featdet.tiling.slabs.slab_cell_points
    # (here 4 of 2,000 core points where the detection has 2 of 4,000), which the memory model reads.
    from service import memory
    from featdet.tiling import kd_cells
    from featdet.tiling.slabs import SlabTask, slab_cell_points
    from featdet.tiling.tile import TileTask

    noisy, *_ = _wall(2.0, 0.5)
    n, tile = noisy.shape[0], 4_000
    cell = slab_cell_points(tile, n)
    tasks = []

    def recording(fn, items):
        for task in items:
            tasks.append(task)
            yield fn(task)

    det = featdet.detect(noisy, {"declined_walls": "slabs", "tile_points": tile}, map_tiles=recording)
    assert det.diagnostics["denoising"] == "slabs"
    slab_tasks = [t for t in tasks if isinstance(t, SlabTask)]
    tile_tasks = [t for t in tasks if isinstance(t, TileTask)]
    want = kd_cells(noisy, cell)
    assert cell < tile and len(want) == 4 == 2 * len(kd_cells(noisy, tile)) == 2 * len(tile_tasks)
    # Two passes over the cells (and their reruns): each task's core is one of the cells'.
    cores = {t.index: int(np.count_nonzero(t.core)) for t in slab_tasks}
    assert len(slab_tasks) >= 2 * len(want) and sorted(cores) == list(range(len(want)))
    assert all(cores[i] == ids.size <= cell for i, (ids, _, _) in enumerate(want))
    # Each slab task (its core and halo, reruns' wider halos too) reserves within the job's one tile.
    params = {"declined_walls": "slabs", "tile_points": tile}
    assert max(map(memory.tile_task_bytes, slab_tasks)) <= memory.estimate(n, params, tiles_apart=True).tile


def test_the_slab_cells_are_the_same_on_both_backends(monkeypatch):
    # The slab cells are the library's rule, not the backend's memory figures: the same on numba and
    # NumPy (the NumPy backend's per_point would allow the detection's cells), so the tiled labels
    # do not depend on the backend through them. The rule, then a tiled run's slab tasks on each
    # backend (up to its first detection tile).
    from featdet import _backend
    from featdet.tiling.slabs import SlabTask, slab_cell_points
    from featdet.tiling.tile import TileTask

    sizes = [(t, n) for t in (1000, 4000, 10_000, 2_000_000) for n in (t + 1, int(1.2 * t), 3 * t // 2, 30 * t)]
    noisy, *_ = _wall(2.0, 0.5)

    class Stop(Exception):
        pass

    def slab_cores(backend):
        monkeypatch.setattr(_backend, "BACKEND", backend)
        cores = {}

        def recording(fn, items):
            for task in items:
                if isinstance(task, TileTask):
                    raise Stop
                if isinstance(task, SlabTask) and task.sigma_f is None:
                    cores[task.index] = task.points[task.core]
                yield fn(task)

        with pytest.raises(Stop):
            featdet.detect(noisy, {"declined_walls": "slabs", "tile_points": 4_000}, map_tiles=recording)
        return [slab_cell_points(t, n) for t, n in sizes], cores

    numba_cells, numba_cores = slab_cores("numba")
    numpy_cells, numpy_cores = slab_cores("numpy")
    assert numba_cells == numpy_cells
    # A cloud of at least a detection tile (1.5 x tile_points): tile_points / 1.375 (~0.72 x) rounded
    # down; smaller clouds, smaller cells (their one detection tile holds all the points), to two
    # significant digits: 1001 / 2.0625 = 485 -> 480, 1200 / 2.0625 = 581 -> 580, 1500 / 2.0625 = 727
    # -> 720; 2,000,001 / 2.0625 = 969,697 -> 960,000, 2,400,000 / 2.0625 = 1,163,636 -> 1,100,000,
    # 3,000,000 / 2.0625 = 1,454,545 -> 1,400,000.
    assert numba_cells[:4] == [480, 580, 720, 720]
    assert numba_cells[-4:] == [960_000, 1_100_000, 1_400_000, 1_400_000]
    assert len(numba_cores) == 4 and sorted(numba_cores) == sorted(numpy_cores)
    assert all(np.array_equal(numba_cores[i], numpy_cores[i]) for i in numba_cores)


def test_tiled_moved_cloud_that_reads_noisy_falls_back_to_the_clip(monkeypatch, runs):
    # featdet.tiling.run._filtered: the slabs moved the wall, but the moved cloud's tiled statistics
    # still read noise > 0 (forced here: the wall's own read 0), so the run clips, as the untiled
    # one (stages.declined_slabs): the labels of declined_walls='off'.
    import dataclasses

    from featdet.tiling import stats as tiling_stats

    real = tiling_stats.tiled_cloud_stats
    moved_reads = []

    def noisy_moved(*args, **kwargs):
        s = real(*args, **kwargs)
        if kwargs.get("order_of") is None:  # the input's statistics: as they are
            return s
        moved_reads.append(s.noise)
        return dataclasses.replace(s, noise=max(s.noise, 0.25 * s.spacing))

    noisy, *_ = _wall(2.0, 0.5)
    # declined_cut='otsu': the clip's own cut (with 'faces' the fallback's cut reads the slabs' null, which
    # 'off' has none of: tests/test_declined_cut.py).
    off = runs.detect("wall 2.0 0.5", noisy,
                      {"declined_walls": "off", "tile_points": 4_000, "declined_cut": "otsu"})
    monkeypatch.setattr(tiling_stats, "tiled_cloud_stats", noisy_moved)
    on = featdet.detect(noisy, {"declined_walls": "slabs", "tile_points": 4_000, "declined_cut": "otsu"},
                        map_tiles=map)
    assert moved_reads == [0.0]  # the moved cloud's statistics were read, once (and really read 0)
    assert "slabs" in on.timings  # the slabs ran and moved the cloud
    assert on.diagnostics["denoising"] == off.diagnostics["denoising"] == "clip"
    assert on.params.noise_abs == off.params.noise_abs > 0  # the input's noise, not the moved cloud's
    np.testing.assert_array_equal(on.labels, off.labels)


def test_tiled_one_noisy_face_is_no_slab(monkeypatch):
    # One noisy plane, tiled, with the filter tiles' gate declining (forced: the filter accepts a
    # plane): tiled_slabs' wall-share gate (below SLAB_WALL_SHARE: no slab sides on one face)
    # returns None, so the tiles clip, with the labels of declined_walls='off'.
    from featdet.tiling import filter as tiling_filter
    from featdet.tiling import slabs as tiling_slabs

    real_filter, real_slabs = tiling_filter.tiled_normal_filter, tiling_slabs.tiled_slabs

    def declined(*args, **kwargs):
        _, info, _ = real_filter(*args, **kwargs)
        return None, info, None

    shares = []

    def spied(*args, **kwargs):
        work, info = real_slabs(*args, **kwargs)
        shares.append((work is None, info["wall_share"]))
        return work, info

    monkeypatch.setattr(tiling_filter, "tiled_normal_filter", declined)
    monkeypatch.setattr(tiling_slabs, "tiled_slabs", spied)
    rng = np.random.default_rng(2)
    n = 8000
    h = 1.0 / np.sqrt(n)
    noisy = np.c_[rng.random((n, 2)), np.zeros(n)] + rng.normal(0.0, 0.5 * h, (n, 3))
    cut = {"declined_cut": "otsu"}  # the clip's own cut (see the test above)
    on = featdet.detect(noisy, {"declined_walls": "slabs", "tile_points": 4_000, **cut}, map_tiles=map)
    assert len(shares) == 1 and shares[0][0] and shares[0][1] < slabs.SLAB_WALL_SHARE
    off = featdet.detect(noisy, {"declined_walls": "off", "tile_points": 4_000, **cut}, map_tiles=map)
    assert len(shares) == 1  # off: no slab tiles
    assert on.diagnostics["denoising"] == off.diagnostics["denoising"] == "clip"
    np.testing.assert_array_equal(on.labels, off.labels)


def test_strip_surfaces_fit_planes_to_the_points_of_no_surface():
    # The second pass (thirteenth pass): the points no first-pass surface took, regrown among
    # themselves; a flat strip of ≥ 17 of them is a plane when it leaves at most √2 σ_f, a blob
    # spread wider than the noise is none. Nothing is changed for the points already on a surface.
    rng = np.random.default_rng(3)
    sigma = 0.05
    strip = np.c_[rng.random(60) * 3.0, rng.random(60) * 0.6, rng.normal(0.0, sigma, 60)]  # a narrow flat strip
    blob = rng.normal(0.0, 0.6, (60, 3)) + [10.0, 0.0, 0.0]  # far away, no surface
    on = np.c_[rng.random(30) * 3.0, rng.random(30) + 20.0, np.zeros(30)]  # a first-pass surface's points
    points = np.r_[strip, blob, on]
    face = np.r_[np.full(120, -1), np.zeros(30, dtype=np.int64)]
    cen, frm, coef = np.array([[1.5, 20.5, 0.0]]), np.eye(3)[None], np.zeros((1, 6))
    partner = np.array([-1])
    rows = knn(points, 17)
    f, c2, fr2, co2, p2 = slabs.strip_surfaces(points, rows, face, cen, frm, coef, partner, sigma, 4 * sigma)
    assert c2.shape[0] >= 2 and np.array_equal(c2[0], cen[0]) and np.all(p2[1:] == -1)
    assert np.all(co2[1:] == 0.0)  # planes
    assert np.array_equal(f[120:], face[120:])  # the surface's points keep theirs
    new = f[:60]
    assert np.mean(new >= 1) > 0.8  # the strip is a plane, its normal the strip's
    main = np.bincount(new[new >= 1]).argmax()
    assert abs(fr2[main, 2, 2]) > 0.99
    assert np.all(f[60:120] == -1)  # the blob: no plane leaves √2 σ_f
    # No noise read: nothing fitted.
    assert slabs.strip_surfaces(points, rows, face, cen, frm, coef, partner, 0.0, 4 * sigma)[1].shape[0] == 1


def test_slabs_give_face_lines(runs):
    # declined_slabs returns the slab surfaces' face-pair lines as a filtered cloud's faces give
    # them (face_edges): the in-plane noise is then read, in tiles too; with
    # face_edges='off' none. Also the projection's info holds the surfaces the lines read.
    noisy, *_ = _wall(2.0, 0.5)
    on = runs.detect("wall 2.0 0.5", noisy)
    off = featdet.detect(noisy, {"face_edges": "off"})
    tiled = runs.detect("wall 2.0 0.5", noisy, {"tile_points": 4_000})
    assert on.diagnostics["denoising"] == off.diagnostics["denoising"] == tiled.diagnostics["denoising"] == "slabs"
    assert on.diagnostics["tangential_noise_spacings"] > 0.2  # isotropic noise 0.5 h: σ_t read of the same order
    assert tiled.diagnostics["tangential_noise_spacings"] == pytest.approx(on.diagnostics["tangential_noise_spacings"],
                                                                           rel=0.15)
    assert off.diagnostics["tangential_noise_spacings"] is None
    rows = knn(noisy, 17)
    moved, info = slabs.slab_projected(noisy, rows, 0.5 / np.sqrt(4000), 2.0 / np.sqrt(4000))
    assert info["face"].shape == (noisy.shape[0],) and info["centroids"].shape[0] == info["faces"]
    _, info_off = slabs.slab_projected(noisy, rows, 0.5 / np.sqrt(4000), 2.0 / np.sqrt(4000), strips=False)
    assert info_off["strips"] == 0 and info_off["faces"] == info["faces"] - info["strips"]


def test_outline_points_are_a_sheets_outline():
    # outline_points: the wide row's centroid, against the row's, lies
    # 4/(3π)·(r_wide − r_row) beyond the outline of a sheet and ~0 inside. On a 60 × 60 grid
    # sheet (exact, and jittered by 0.3 spacings): most points of its outline row are outline
    # points, none 3 spacings in or more (measured: 0.62 / 0.60 of the outline row, 0 inside).
    rng = np.random.default_rng(0)
    g = np.stack(np.meshgrid(np.arange(60.0), np.arange(60.0)), -1).reshape(-1, 2)
    depth = np.minimum(g.min(axis=1), 59 - g.max(axis=1))
    for jitter in (0.0, 0.3):
        p = np.c_[g + rng.normal(0.0, jitter, g.shape), rng.normal(0.0, jitter, len(g))]
        rows, wide = knn(p, 17), knn(p, 65)
        cen, nrm = slabs.wide_planes(p, wide)
        out = slabs.outline_points(p, rows, wide, cen, nrm)
        assert out[depth == 0].mean() > 0.5 and not out[depth >= 3].any()
        # Rows no narrower than the wide ones: nothing to compare, no outline.
        assert not slabs.outline_points(p, wide, rows, cen, nrm).any()
    # Coincident points (each grid point 70 times: both rows at one position, offset 0, r_wide = r_row)
    # are no outline points.
    dup = np.repeat(np.c_[g[:100], np.zeros(100)], 70, axis=0)
    rows, wide = knn(dup, 17), knn(dup, 65)
    cen, nrm = slabs.wide_planes(dup, wide)
    assert not slabs.outline_points(dup, rows, wide, cen, nrm).any()
    # In the projection: the outline points keep their input; without the option they move.
    noisy, *_ = _wall(2.0, 0.5)
    r17 = knn(noisy, 17)
    h = 1.0 / np.sqrt(4000)
    moved, info = slabs.slab_projected(noisy, r17, 0.5 * h, 2.0 * h)
    moved_all, info_all = slabs.slab_projected(noisy, r17, 0.5 * h, 2.0 * h, outline=False)
    kept = np.all(moved == noisy, axis=1)
    assert 0.0 < info["outline"] < 0.2 and info_all["outline"] == 0.0
    assert kept.mean() >= info["outline"] and info["wall_share"] == info_all["wall_share"]
    # The wall's outline (3 spacings) against its inside, whose uniformly random sampling leaves some
    # rows as one-sided (measured: 0.40 against 0.12 kept; the cadset's even samples: 2–10 % kept in all).
    on_edge = ~((noisy[:, :2] > 0.05) & (noisy[:, :2] < 0.95)).all(axis=1)
    assert kept[on_edge].mean() > 3 * kept[~on_edge].mean()


def test_face_edges_smooth_never_runs_on_the_slabs(runs):
    # face_edges_smooth is an option of the filtered cloud's faces: a slab wall's two antiparallel
    # faces hold no face pair, so its rows would read as smooth and its features be dropped. The
    # slab path (untiled and tiled) computes no smooth rows: the option leaves the labels alone.
    from featdet import stages

    noisy, *_ = _wall(2.0, 0.5)
    params = parse_params({"face_edges_smooth": True})
    declined = stages.declined_slabs(noisy, knn(noisy, params.k_normals + 1), params,
                                     stages.spacing_and_noise(noisy, params)[0])
    assert declined[0] is not None and declined[1] is not None and declined[1].smooth is None
    off = runs.detect("wall 2.0 0.5", noisy)
    on = featdet.detect(noisy, {"face_edges_smooth": True})
    assert off.diagnostics["denoising"] == on.diagnostics["denoising"] == "slabs"
    assert np.count_nonzero(off.feature) > 0
    np.testing.assert_array_equal(on.labels, off.labels)
    tiled_off = runs.detect("wall 2.0 0.5", noisy, {"tile_points": 4_000})
    tiled_on = featdet.detect(noisy, {"face_edges_smooth": True, "tile_points": 4_000}, map_tiles=map)
    assert tiled_on.diagnostics["denoising"] == "slabs"
    np.testing.assert_array_equal(tiled_on.labels, tiled_off.labels)

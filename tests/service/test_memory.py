"""The memory estimate: its model, the memory it compares against, and a real measurement."""

from __future__ import annotations

import json
import math
import subprocess
import sys

import pytest
from svc_helpers import REPO

from featdet.params import PRESETS, parse_params
from featdet.saliency import WIDE_SINGLE_ENTRIES
from service import memory

RADIUS = PRESETS["default"]["radius"]


def test_neighbours_follow_the_radius():
    # radius_noise (on by default) may double the radius on a noisy cloud: K for 2 r.
    assert memory.expected_neighbours({"radius_noise": 0}) == pytest.approx(math.pi * RADIUS ** 2)
    assert memory.expected_neighbours({"radius": 6, "radius_noise": 0}) == pytest.approx(math.pi * 36)
    assert memory.expected_neighbours({"radius": 6}) == pytest.approx(math.pi * 144)
    # An absolute radius is unknown without the cloud: the default, unless the worker counted it.
    assert memory.expected_neighbours({"length_unit": "absolute", "radius": 0.3, "radius_noise": 0}) == \
        pytest.approx(math.pi * RADIUS ** 2)
    assert memory.expected_neighbours({"length_unit": "absolute", "radius": 0.3, "radius_noise": 0},
                                      radius_spacings=10) == pytest.approx(math.pi * 100)


def test_estimate_grows_with_points_neighbours_and_data():
    cost = memory.Cost(fixed=100, per_point=10, per_neighbour=1)
    assert memory.estimate_bytes(0, 0, cost=cost) == int(memory.SAFETY * 100)
    assert memory.estimate_bytes(1000, 5, cost=cost) == int(memory.SAFETY * (100 + 1000 * 15))
    assert memory.estimate_bytes(1000, 5, 7, cost=cost) == int(memory.SAFETY * (100 + 1000 * 15)) + 14


def test_available_memory_is_the_smallest_bound(monkeypatch, tmp_path):
    meminfo = tmp_path / "meminfo"
    meminfo.write_text("MemTotal:       24000000 kB\nMemAvailable:    2000000 kB\n")
    real = memory._meminfo_available
    monkeypatch.setattr(memory, "_meminfo_available", lambda: real(str(meminfo)))
    monkeypatch.setattr(memory, "_cgroup_headroom", lambda: None)
    assert memory.available_bytes(0) == (2_048_000_000, "available on the machine (MemAvailable)")
    assert memory.available_bytes(500) == (500_000_000, "allowed per job (FEATDET_MAX_JOB_MEMORY_MB)")
    monkeypatch.setattr(memory, "_cgroup_headroom", lambda: 300_000_000)
    assert memory.available_bytes(500)[1] == "left under the container's memory limit"
    monkeypatch.setattr(memory, "_cgroup_headroom", lambda: None)
    assert memory.available_bytes(500, 200) == (
        200_000_000, "in the memory budget for all running jobs (FEATDET_MEMORY_BUDGET_MB)")


def test_cgroup_headroom(tmp_path):
    (tmp_path / "memory.max").write_text("1000000000\n")
    (tmp_path / "memory.current").write_text("400000000\n")
    assert memory._cgroup_headroom(str(tmp_path)) == 600_000_000
    (tmp_path / "memory.max").write_text("max\n")
    assert memory._cgroup_headroom(str(tmp_path)) is None
    assert memory._cgroup_headroom(str(tmp_path / "absent")) is None
    assert memory._meminfo_available(str(tmp_path / "absent")) is None


def test_check_refuses_with_a_message(monkeypatch):
    monkeypatch.setattr(memory, "available_bytes", lambda *caps: (100 * memory.MB, "allowed per job (X)"))
    with pytest.raises(memory.MemoryLimitError) as info:
        memory.check(10_000_000, {}, 100)
    assert "10,000,000 points" in str(info.value) and "only 100 MB are allowed per job (X)" in str(info.value)
    monkeypatch.setattr(memory, "available_bytes", lambda *caps: (None, "unknown"))
    assert memory.check(10**9, {}).fits  # nothing known: nothing refused


@pytest.mark.parametrize("config", ["default", "noisy"])
def test_estimate_bounds_a_measured_peak(tmp_path, config):
    """The worker pipeline's real peak RSS (getrusage, in a fresh process) on 30 000 points
    stays under the estimate, for the backend in use, on a clean cube and on a noisy one
    (noise of one spacing: the noise-grown radius and the wide second scale)."""
    from featdet import _backend

    out = tmp_path / "m.json"
    subprocess.run([sys.executable, "-m", "service.memory_measure", "_one", "30000", config, _backend.BACKEND, str(out)],
                   cwd=REPO, check=True, timeout=300)
    row = json.loads(out.read_text())
    estimate = memory.estimate_bytes(30_000, memory.expected_neighbours({}), cost=memory.COSTS[row["backend"]],
                                     wide=memory.has_wide_scale({}))
    assert 0 < row["cost"] < estimate, row


def test_noise_widens_the_estimate_within_the_detectors_bounds():
    k_paper = memory.expected_neighbours({"preset": "paper"})
    assert k_paper == pytest.approx(math.pi * 36)  # no radius_noise: the radius as given
    assert memory.expected_neighbours({}) == pytest.approx(math.pi * (2 * RADIUS) ** 2)  # 2 x the radius
    assert memory.has_wide_scale({}) and not memory.has_wide_scale({"preset": "paper"})
    cost = memory.COSTS["numpy"]
    clean = memory.estimate_bytes(10**6, 50, cost=cost)
    # NumPy stores the wide balls: at most the larger of a one-pass build and a chunked one.
    extra = memory.estimate_bytes(10**6, 50, cost=cost, wide=True) - clean
    assert extra == pytest.approx(memory.SAFETY * max(WIDE_SINGLE_ENTRIES * cost.per_neighbour, cost.wide_chunk),
                                  rel=1e-6)
    small = memory.estimate_bytes(2000, 50, cost=cost, wide=True) - memory.estimate_bytes(2000, 50, cost=cost)
    assert small == pytest.approx(memory.SAFETY * 2000 * 50 * 16 * cost.per_neighbour, rel=1e-6)
    # Numba sums each wide ball in a grid scan: nothing stored beyond the per-point cost.
    fused = memory.COSTS["numba"]
    assert memory.estimate_bytes(10**6, 50, cost=fused, wide=True) == memory.estimate_bytes(10**6, 50, cost=fused)


def test_a_tiled_job_needs_one_tile_plus_the_whole_clouds_arrays():
    n, tile = 20_000_000, 2_000_000
    params = {"tile_points": tile}
    untiled = memory.estimate(n, {}).need
    k = memory.expected_neighbours({})
    one_tile = memory.tile_bytes(int(memory.TILE_HALO_FACTOR * tile), k, memory.has_wide_scale({}), True)
    # A tile grows crease_faces' faces (a noise-free cloud) after its balls: its 32-NN rows and the
    # growth's arrays, the larger phase counted.
    points = int(memory.TILE_HALO_FACTOR * tile)
    assert one_tile == max(memory.estimate_bytes(points, k, wide=True),
                           memory.estimate_bytes(points, 0, extra_per_point=memory.TILE_FACES_PER_POINT))
    # declined_walls='slabs' (the default): a declined cloud's slab tiles run too, in cells sized so
    # that they never need more than a detection tile: the estimate is the same with them or without.
    off = memory.estimate(n, {**params, "declined_walls": "off"})
    assert off.tile == one_tile
    assert memory.slab_tile_bytes(int(memory.TILE_HALO_FACTOR * memory.slab_cell_points(tile, n))) <= one_tile
    # Its own arrays: the largest phase (the defaults: slab_labels on the whole cloud after the tiles,
    # larger than the tiles' results arriving with crease_faces' codes).
    held = n * max(memory.TILED_TILES_PER_POINT + memory.TILED_FACE_CODES_PER_POINT,
                   memory.TILED_RESULTS_PER_POINT + memory.TILED_SLAB_LABELS_PER_POINT)
    arrays = int(memory.TILED_SAFETY * (memory.TILED_FIXED + held))
    assert arrays == memory.tiled_job_bytes(n, slab_labels=True) > memory.tiled_job_bytes(n)
    # In the job's process (the local executor): its arrays and one tile at a time.
    est = memory.estimate(n, params)
    assert est.need == arrays + one_tile and est.tile == one_tile
    # Without the slabs, no slab_labels phase: the tiles' results arriving.
    assert off.need == memory.tiled_job_bytes(n) + one_tile
    assert est.need < untiled
    # On a cluster, the tiles reserve their own memory: the job is its arrays only.
    apart = memory.estimate(n, params, tiles_apart=True)
    assert apart.need == arrays and apart.tile == one_tile
    # A file read whole counts twice its data; a LAS/LAZ is streamed into the points array.
    data = 10**9
    assert memory.estimate(n, params, data_bytes=data).need == arrays + one_tile + 2 * data
    assert memory.estimate(n, params, data_bytes=data, input_format="laz").need == arrays + one_tile
    assert memory.estimate(n, params, data_bytes=data, input_format=".LAS").need == arrays + one_tile
    # A cloud below tile_points is not tiled: the same estimate as without.
    assert memory.estimate(tile, params).need == memory.estimate(tile, {}).need
    assert memory.estimate(tile, params).tile == 0


#: Peaks of the tiled job's own process over its idle footprint (``VmHWM`` less the RSS after
#: ``service.worker.warm_up``), MB, measured with ``bench/memprofile.py SCENE --tile-points T
#: --workers 2 --warm`` (the tiles on a local pool) on bench/scene.py's clean Fandisk LAZ scenes,
#: 2026-12-25 (docs/benchmarks.md, *The tiled job's memory model with crease_faces and
#: face_edges*, and *crease_faces in the tiles*: the defaults from 2M on re-measured on branch
#: tilefaces, the faces grown in the tiles; the 200K, 1M and ``crease_faces: false`` entries the
#: older code's, whose job held more): (N, T, params, MB).
TILED_MEASURED = [
    (200_000, 100_000, {}, 158),
    (1_000_000, 500_000, {}, 405),  # 573 before rowsmem (the faces in the job)
    (2_000_000, 1_000_000, {}, 388),  # 740 on rowsmem, 1,062 before (the faces in the job)
    (4_000_000, 1_000_000, {}, 585),  # 954 on rowsmem, 1,276 before
    (4_000_000, 2_000_000, {}, 658),  # 1,406 on rowsmem (1,445 re-measured on main f57f50d)
    (4_000_000, 2_000_000, {"crease_faces": False}, 588),
    (20_000_000, 2_000_000, {}, 1762),  # issue 15's scene: 4,208 on rowsmem, above its 2.5 GB workers
    (20_000_000, 2_000_000, {"crease_faces": False}, 1771),
    # Noisy (bench/scene.py --noise 0.003: 0.3 % of Fandisk's diagonal, 0.61 spacings at 4M), branch
    # noisymem 2026-12-25: the filter tiles and then the slabs' wall gate declined, the tiles clip
    # (diagnostics 'denoising': 'clip'); the job holds the base-scale delta0, not a filtered copy.
    (4_000_000, 2_000_000, {}, 635),
]
#: Every peak above was measured before the run translated the cloud to its local frame
#: (featdet.stages.local_frame): a tiled run now also holds that copy of the coordinates, 24 B a
#: point (float64 x 3, in TILED_RESULTS_PER_POINT), added to each peak (counted, not re-measured).
LOCAL_FRAME_COPY = 24
#: How far above a measured peak the estimate may be: the constant part is sized for a noisy
#: cloud's ridge test and TILED_TILES_PER_POINT for its filtered copy (with scale_filtered also its
#: base-scale delta0, 8 bytes a point more), neither held on a clean cloud; they weigh most on
#: small clouds (not bounded below 2M points) and, since the faces grow in the tiles, on every
#: clean scene (1.34-1.71x from 2M points, scale_filtered's delta0 counted).
TILED_MARGIN = 1.75


@pytest.mark.parametrize("n,tile,params,measured_mb", TILED_MEASURED)
def test_the_tiled_estimate_bounds_the_measured_peaks(n, tile, params, measured_mb):
    # The job's own process (tiles_apart: a cluster's, the tiles elsewhere), its LAZ streamed. The peaks
    # were measured before slab_labels: its phase (counted from its arrays, not measured:
    # test_the_slab_labels_phase) is left out.
    need = memory.estimate(n, {"tile_points": tile, "slab_labels": "off", **params}, data_bytes=n * 60,
                           input_format="laz", tiles_apart=True).need
    peak = measured_mb * memory.MB + LOCAL_FRAME_COPY * n
    assert need >= 1.1 * peak
    if n >= 2_000_000:
        assert need <= TILED_MARGIN * peak


def test_the_slab_labels_phase():
    # Counted where the slabs may move the cloud and the walls ride on the face lines (face_edges on).
    n, tile = 20_000_000, 2_000_000
    base = {"tile_points": tile, "slab_labels": "off"}
    off = memory.estimate(n, base, tiles_apart=True).need
    on = memory.estimate(n, {"tile_points": tile}, tiles_apart=True).need
    assert on == memory.tiled_job_bytes(n, slab_labels=True) == int(memory.TILED_SAFETY * (
        memory.TILED_FIXED + n * (memory.TILED_RESULTS_PER_POINT + memory.TILED_SLAB_LABELS_PER_POINT))) > off
    for other in ({"face_edges": "off"}, {"declined_walls": "off"}, {"denoise_mode": "clip"}, {"denoise": 0.0}):
        assert memory.estimate(n, {"tile_points": tile, **other}, tiles_apart=True).need == off
    # The walls (int64 ids, bool rims) held beside the moved copy, its face-pair distances and base delta0
    # while the tiles' results arrive: the tiles' phase's largest term.
    assert memory.TILED_TILES_PER_POINT == (memory.TILED_RESULTS_PER_POINT + 4
                                            + (memory.TILE_HALO_FACTOR - 1) * (4 + 12) + 24 + 8 + 8 + 9)
    import numpy as np

    from featdet.levers.slabedges import wall_ids

    assert wall_ids(np.zeros(4, int), np.zeros(1, int)).itemsize + np.zeros(1, bool).itemsize == 9


def test_the_tiled_estimate_follows_crease_faces():
    n, tile = 20_000_000, 2_000_000
    on = memory.estimate(n, {"tile_points": tile, "slab_labels": "off"}, tiles_apart=True).need
    off = memory.estimate(n, {"tile_points": tile, "crease_faces": False, "slab_labels": "off"},
                          tiles_apart=True).need
    # Without the faces only the tiles' phase is left; with them the tiles grow the faces and the job
    # holds their codes (a byte a point), no rows of the whole cloud, no box queries.
    assert off == memory.tiled_job_bytes(n, crease_faces=False) == int(
        memory.TILED_SAFETY * (memory.TILED_FIXED + n * memory.TILED_TILES_PER_POINT))
    assert off < on == memory.tiled_job_bytes(n) == int(
        memory.TILED_SAFETY * (memory.TILED_FIXED + n * (memory.TILED_TILES_PER_POINT + 1)))
    # The job's own process no longer depends on the tile's size; a tile does, and grows the faces.
    assert memory.estimate(n, {"tile_points": 500_000, "slab_labels": "off"}, tiles_apart=True).need == on
    # A clean cloud's balls (tile_task_bytes' K): the faces' phase is the larger; the balls of a
    # noise-grown radius (the estimate's K before the noise is known) may be larger still.
    clean = math.pi * parse_params({}).radius ** 2
    assert memory.tile_bytes(2_000_000, clean, faces=True) > memory.tile_bytes(2_000_000, clean)
    k = memory.expected_neighbours({})
    assert memory.tile_bytes(2_000_000, k, faces=True) == max(
        memory.tile_bytes(2_000_000, k), memory.estimate_bytes(2_000_000, 0, extra_per_point=memory.TILE_FACES_PER_POINT))
    local = {on: memory.estimate(n, {"tile_points": tile, "crease_faces": on}).tile for on in (True, False)}
    assert local[True] >= local[False]
    # crease_faces runs only with a crease band: crease_band 0 holds no face arrays either.
    assert memory.estimate(n, {"tile_points": tile, "crease_band": 0, "slab_labels": "off"},
                           tiles_apart=True).need == off


def test_the_tiled_terms_are_the_arrays_the_run_holds():
    import numpy as np

    import featdet
    from featdet import synthetic
    from featdet.levers import face_creases
    from featdet.neighbors import knn

    pts = synthetic.cube(3000, seed=1).points
    det = featdet.detect(pts, {"tile_points": 1000}, map_tiles=map)
    n = pts.shape[0]
    # The results the run holds from the tiles to the writers: the coordinates and (through the run)
    # their local frame's copy, the normals, delta0 (float64 until the end, the saliency after), the
    # boundary's scores and flags and two feature masks (the selection's and the crease test's).
    from featdet.cloud import PointCloud
    from featdet.stages import local_frame

    local = local_frame(PointCloud.from_arrays(pts + 1.0))[0].points  # a new (N, 3) float64 array
    per_point = (pts.astype(np.float64).nbytes + local.nbytes + det.normals.nbytes
                 + n * np.dtype(np.float64).itemsize
                 + det.boundary_score.nbytes + det.boundary.nbytes + 2 * det.feature.nbytes) / n
    assert memory.TILED_RESULTS_PER_POINT == per_point
    # crease_faces: the tiles' codes (the job's one array of the faces, a byte a point) and a tile's
    # 32-NN rows of the k-NN's id type (TILE_FACES_PER_POINT counts them).
    from featdet import stages

    seen = []
    real = stages.face_line_features
    stages.face_line_features = lambda *a, **k: seen.append(k["code"]) or real(*a, **k)
    try:
        featdet.detect(pts, {"tile_points": 1000}, map_tiles=map)
    finally:
        stages.face_line_features = real
    assert seen[0].nbytes / n == memory.TILED_FACE_CODES_PER_POINT
    near = knn(pts, face_creases.FACE_K)
    assert near.shape == (n, memory.FACE_K) and memory.FACE_K == face_creases.FACE_K
    assert memory.TILE_FACES_PER_POINT >= near.nbytes / n + 5 * 8
    # The phases: the largest is held (here the tiles' results arriving, at 20M points in 2M-point tiles).
    n, tile = 20_000_000, 2_000_000
    phases = [n * (memory.TILED_TILES_PER_POINT + memory.TILED_FACE_CODES_PER_POINT),
              n * (memory.TILED_RESULTS_PER_POINT + memory.TILED_CREASE_PER_POINT)]
    assert memory.tiled_job_bytes(n) == int(memory.TILED_SAFETY * (memory.TILED_FIXED + max(phases)))
    assert phases[0] > phases[1]


def test_a_tile_task_reserves_its_own_points_estimate(monkeypatch):
    from featdet.params import parse_params
    from featdet.tiling.stats import StatsTask

    import numpy as np

    from featdet.stages import CloudStats
    from featdet.tiling import TileTask

    params = parse_params({"tile_points": 1000})
    pts = np.zeros((1234, 3))
    core = np.ones(1234, bool)
    # A statistics tile builds no ball: its points' cost only.
    task = StatsTask(0, pts, core, np.zeros(3), np.ones(3), 0.1, params)
    assert memory.tile_task_bytes(task) == memory.tile_bytes(1234, 0.0)
    # A detection tile: K of its balls as the cloud's noise grows them (clean: the radius).
    k = memory.expected_neighbours({"tile_points": 1000})
    clean = TileTask(0, pts, None, core, np.zeros(3), np.ones(3), 0.1, params, CloudStats(spacing=0.01, noise=0.0))
    # ...and on a noise-free cloud the tile grows crease_faces' faces (the default).
    plain = memory.tile_bytes(1234, math.pi * params.radius ** 2, False, True)
    assert memory.tile_task_bytes(clean) == plain
    no_faces = TileTask(0, pts, None, core, np.zeros(3), np.ones(3), 0.1, parse_params({"tile_points": 1000,
                        "crease_faces": False}), CloudStats(spacing=0.01, noise=0.0))
    assert memory.tile_task_bytes(no_faces) == memory.tile_bytes(1234, math.pi * params.radius ** 2) < plain
    noisy = TileTask(0, pts, None, core, np.zeros(3), np.ones(3), 0.1, params, CloudStats(spacing=0.01, noise=0.01))
    assert plain < memory.tile_task_bytes(noisy) <= memory.tile_bytes(1234, k, True)
    # K of the stored balls, the radius grown by radius_noise (here to its 2x bound: the estimate's
    # K), not of the scale_noise reach: the wide balls are tile_bytes' `wide` term, counted once.
    assert memory.tile_neighbours(params, noisy.stats) == pytest.approx(k)
    assert memory.tile_task_bytes(noisy) == memory.tile_bytes(1234, memory.tile_neighbours(params, noisy.stats), True)
    # A cloud the normal filter made clean (σ̂ 0, filtered_from the input's σ̂): with scale_filtered
    # (the default) its tiles build the wide balls too, so they are reserved; without, not.
    # The wide term is the NumPy backend's (the numba one stores no wide ball): a tile of 3M points
    # (2M-point tiles) about 1.9 GB more.
    from featdet import _backend as featdet_backend

    monkeypatch.setattr(featdet_backend, "BACKEND", "numpy")
    filtered = CloudStats(spacing=0.01, noise=0.0, filtered_from=0.004)
    k_filtered = memory.tile_neighbours(params, filtered)
    big = np.zeros((3_000_000, 3), np.float32)
    big_core = np.ones(3_000_000, bool)
    with_wide = TileTask(0, big, None, big_core, np.zeros(3), np.ones(3), 0.1, params, filtered)
    one_scale = TileTask(0, big, None, big_core, np.zeros(3), np.ones(3), 0.1,
                         parse_params({"tile_points": 1000, "scale_filtered": False}), filtered)
    assert memory.tile_task_bytes(with_wide) == memory.tile_bytes(3_000_000, k_filtered, True, False)
    assert memory.tile_task_bytes(one_scale) == memory.tile_bytes(3_000_000, k_filtered, False, False)
    assert memory.tile_task_bytes(with_wide) > memory.tile_task_bytes(one_scale) + 10**9
    monkeypatch.undo()
    mild = CloudStats(spacing=0.01, noise=0.001)  # r = (1.6 + 1.8 * 0.1) spacings, below the bound
    assert memory.tile_neighbours(params, mild) == pytest.approx(
        math.pi * min(params.radius + params.radius_noise * 0.1, 2 * params.radius) ** 2)
    # A slab tile: its 65-NN rows and fits, at least SLAB_TILE_PER_POINT a point.
    from featdet.tiling.slabs import SlabTask

    slab = SlabTask(0, pts, core, np.zeros(3), np.ones(3), 0.1, params, 0.01)
    assert memory.tile_task_bytes(slab) == memory.slab_tile_bytes(1234)
    # The documented measurement (bench/slabmem.py at 1M points, docs/benchmarks.md: 457.6 B a point
    # in pass 1, 507.8 B in pass 2, main 18572c5), the larger rounded up as COSTS' figures.
    assert 508 <= memory.SLAB_TILE_PER_POINT <= 2 * 508
    assert memory.tile_task_bytes(object()) is None
    assert memory.tile_task_bytes((1, 2)) is None
    # DetectParams and the client's dict give the same neighbours.
    assert memory.expected_neighbours(params) == k


@pytest.mark.parametrize("backend", ["numba", "numpy"])
def test_slab_cells_never_reserve_more_than_a_detection_tile(monkeypatch, backend):
    # The library's rule (featdet.tiling.slabs.slab_cell_points, the memory model's): a slab tile of
    # TILE_HALO_FACTOR x its cell's points reserves at most what a detection tile of the job reserves
    # without its balls (K = 0: the least, whatever the params), on either backend; the cell is the
    # numba bound (the least per_point of COSTS) rounded down to two significant digits, not smaller.
    from featdet import _backend as featdet_backend
    from featdet.tiling import geometry, slabs

    monkeypatch.setattr(featdet_backend, "BACKEND", backend)
    assert memory.slab_cell_points is slabs.slab_cell_points and memory.TILE_HALO_FACTOR is geometry.TILE_HALO_FACTOR
    least = min(cost.per_point for cost in memory.COSTS.values())
    assert least == memory.COSTS["numba"].per_point < memory.SLAB_TILE_PER_POINT
    assert slabs.SLAB_TILE_COST_RATIO == memory.SLAB_TILE_PER_POINT / least  # at least, and no more
    halo = memory.TILE_HALO_FACTOR
    for tile in (1000, 1125, 2000, 4000, 9999, 10_000, 16_000, 100_000, 999_999, 2_000_000, 2_000_001):
        for n in (tile + 1, int(1.2 * tile), int(halo * tile), 30 * tile):
            cell = memory.slab_cell_points(tile, n)
            detection = min(n, int(halo * tile))
            assert 1 <= cell <= tile
            assert memory.slab_tile_bytes(min(n, int(halo * cell))) <= memory.estimate_bytes(detection, 0)
            bound = min(detection * least / (memory.SLAB_TILE_PER_POINT * halo), tile)
            assert cell > 0.9 * bound - 1 and cell <= bound
    # A slab tile costs more a point than a numba detection tile's: smaller cells, on both backends.
    assert memory.slab_cell_points(10_000, 10**6) == 7_200  # 15,000 / 2.0625 = 7,272 -> 7,200
    # So a tiled job's estimate (its one tile, and its need with the local executor's tile) is the
    # same with the slabs (the default) as without, for any params and size (slab_labels' phase after
    # the tiles left out: test_the_slab_labels_phase).
    for tile in (10_000, 1_000_000, 2_000_000):
        for extra in ({}, {"radius": 1.0, "radius_noise": 0}, {"crease_faces": False}, {"scale_noise": 0},
                      {"radius": 4.0}):
            for n in (int(1.2 * tile), 20 * tile):
                for apart in (False, True):
                    on = memory.estimate(n, {**extra, "tile_points": tile, "slab_labels": "off"},
                                         tiles_apart=apart)
                    off = memory.estimate(n, {**extra, "tile_points": tile, "declined_walls": "off"},
                                          tiles_apart=apart)
                    assert (on.need, on.tile) == (off.need, off.tile) and on.tile > 0


def test_the_job_need_of_a_stored_tiled_laz(tmp_path):
    pytest.importorskip("laspy")
    import numpy as np

    from featdet.cloud import PointCloud
    from featdet.io import inspect_cloud
    from featdet.io.las import write_cloud_las

    laz = tmp_path / "scene.laz"
    write_cloud_las(laz, PointCloud.from_arrays(np.random.default_rng(0).random((3000, 3)), None))
    declared = inspect_cloud(laz, "laz")
    assert declared.points == 3000 and declared.data_bytes > 0
    params = {"tile_points": 1000}
    assert memory.job_need(laz, "laz", params) == memory.estimate(3000, params, input_format="laz").need
    assert memory.job_need(laz, "laz", params, tiles_apart=True) == \
        memory.estimate(3000, params, input_format="laz", tiles_apart=True).need < memory.job_need(laz, "laz", params)
    # Untiled: the model of the whole cloud, with the data read.
    assert memory.job_need(laz, "laz", {}) == memory.estimate_bytes(3000, memory.expected_neighbours({}),
                                                                    declared.data_bytes, wide=True)


def test_a_process_step_adds_its_bytes_per_point_to_the_estimate():
    from service.processes import PROCESSES, extra_per_point

    assert extra_per_point("featdet-detect", {}) == 0
    seg, lines = extra_per_point("featdet-segment", {}), extra_per_point("featdet-lines", {})
    assert seg > 0 and lines > 0
    assert extra_per_point("featdet-segment", {"neighbours": 32}) > seg  # more links, more bytes
    n, k = 1_000_000, 10.0
    base = memory.estimate_bytes(n, k)
    assert memory.estimate_bytes(n, k, extra_per_point=seg) - base == pytest.approx(memory.SAFETY * n * seg, rel=1e-6)
    assert set(PROCESSES) >= {"featdet-detect", "featdet-segment", "featdet-lines"}


def test_a_refusal_names_what_lowers_the_estimate(monkeypatch):
    monkeypatch.setattr(memory, "available_bytes", lambda *caps: (100 * memory.MB, "allowed per job (X)"))
    with pytest.raises(memory.MemoryLimitError) as untiled:
        memory.check(10_000_000, {}, 100)
    assert "set tile_points" in str(untiled.value)
    # Tiled: the job's own process holds O(N) arrays whatever crease_faces (its faces grow in the
    # tiles), so the advice is a smaller cloud or tile (which lowers the local executor's tile).
    for on in (True, False):
        with pytest.raises(memory.MemoryLimitError) as tiled:
            memory.check(10_000_000, {"tile_points": 1_000_000, "crease_faces": on}, 100)
        assert "a smaller tile_points" in str(tiled.value) and "crease_faces" not in str(tiled.value)
    assert memory.estimate(10_000_000, {"tile_points": 500_000}).need < \
        memory.estimate(10_000_000, {"tile_points": 1_000_000}).need  # the advice lowers the estimate
    # The advice states the whole cloud's bytes a point of the job's largest phase (with slab_labels its stage).
    per_point = lambda p: int(memory.remedy(p, 10_000_000).split("holds about ")[1].split(" ")[0])
    assert per_point({"tile_points": 1_000_000}) == \
        memory.TILED_RESULTS_PER_POINT + memory.TILED_SLAB_LABELS_PER_POINT
    assert per_point({"tile_points": 1_000_000, "slab_labels": "off"}) == \
        memory.TILED_TILES_PER_POINT + memory.TILED_FACE_CODES_PER_POINT
    # A cloud below its tile_points is not tiled: the untiled advice.
    assert "set tile_points" in memory.remedy({"tile_points": 1_000_000}, 500_000)

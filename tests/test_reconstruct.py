"""Surface reconstruction from the detected features (iPSR on PyMeshLab's screened Poisson).

Small clouds and low octree depths keep each test to seconds; the quality on Fandisk is
measured by bench/reconstruct.py.
"""

import json

import numpy as np
import pytest

pytest.importorskip("pymeshlab", reason="the reconstruct extra (PyMeshLab) is not installed")

import featdet  # noqa: E402
from featdet import synthetic  # noqa: E402
from featdet.applications.reconstruct import (MIN_POINTS, ReconstructionError, mesh_format,  # noqa: E402
                                              parse_reconstruct_params, read_mesh_ply, reconstruct,
                                              select_points, top_decile_change, write_mesh)
from featdet.cli import main  # noqa: E402
from featdet.errors import FeatdetError, ParameterError  # noqa: E402
from featdet.mesh import is_watertight, read_obj  # noqa: E402

FAST = {"depth": 6, "iterations": 4}


@pytest.fixture(scope="module")
def cube():
    c = synthetic.cube(4000, seed=0)
    return c, featdet.detect(c.points)


def cube_distance(v):
    """Distance of points inside or near the unit cube centred at 0 to its surface."""
    return np.abs(0.5 - np.abs(v)).min(axis=1)


def test_cube_from_features_and_sample_is_watertight_and_on_the_surface(cube):
    c, d = cube
    r = reconstruct(c.points, d.labels != 0, d.normals, d.params.spacing, {**FAST, "sample_step": 1.5})
    assert r.watertight and is_watertight(r.faces)
    assert len(r.points) < len(c.points)  # a thinned sample, not every point
    assert set(np.flatnonzero(d.labels != 0)) <= set(r.points.tolist())  # every feature point is used
    dist = cube_distance(r.vertices)
    assert dist.mean() < 0.01 * np.sqrt(3)  # 1 % of the bounding-box diagonal
    assert r.iterations == len(r.changes) >= 1 and r.stop in ("settled", "stalled", "cap")
    assert r.changes[-1] < r.changes[0]  # the normals settle from the first round on


def test_progress_is_reported_per_round_and_ends_at_one(cube):
    c, d = cube
    seen = []
    r = reconstruct(c.points, d.labels != 0, d.normals, d.params.spacing, {**FAST, "source": "all"},
                    progress=lambda stage, f: seen.append((stage, f)))
    assert len(seen) == r.iterations + 1
    assert [f for _, f in seen] == sorted(f for _, f in seen) and seen[-1] == ("final surface", 1.0)


def test_random_initial_normals_are_corrected_round_by_round(cube):
    # Hou et al.'s start: far slower than the detector's normals (on this cube 18 rounds
    # still leave a hole), so only the trend is checked here.
    c, d = cube
    r = reconstruct(c.points, d.labels != 0, d.normals, d.params.spacing,
                    {"source": "all", "depth": 6, "iterations": 4, "init": "random"})
    assert r.changes[0] > 90  # random normals: half of them are flipped
    assert r.changes[-1] < 0.5 * r.changes[0]


def test_zero_iterations_is_plain_screened_poisson(cube):
    c, d = cube
    r = reconstruct(c.points, d.labels != 0, d.normals, d.params.spacing,
                    {"source": "all", "depth": 6, "iterations": 0})
    assert r.iterations == 0 and r.changes == [] and r.stop == "none" and r.watertight
    np.testing.assert_allclose(r.normals, d.normals / np.linalg.norm(d.normals, axis=1, keepdims=True))


def test_sample_keeps_one_point_per_cube_of_sample_step(cube):
    c, d = cube
    feature = d.labels != 0
    coarse = select_points(c.points, feature, d.params.spacing, parse_reconstruct_params(sample_step=4))
    fine = select_points(c.points, feature, d.params.spacing, parse_reconstruct_params(sample_step=2))
    only = select_points(c.points, feature, d.params.spacing, parse_reconstruct_params(source="features"))
    assert len(only) == feature.sum() < len(coarse) < len(fine) < len(c.points)
    again = select_points(c.points, feature, d.params.spacing, parse_reconstruct_params(sample_step=4))
    np.testing.assert_array_equal(coarse, again)  # seeded


# -- bad input ---------------------------------------------------------------------


def test_no_feature_points_is_a_clear_error(cube):
    c, d = cube
    for source in ("features", "features+sample"):
        with pytest.raises(ReconstructionError, match="no feature points.*source='all'"):
            reconstruct(c.points, np.zeros(len(c.points), bool), d.normals, d.params.spacing, {"source": source})


def test_too_few_feature_points_is_a_clear_error(cube):
    c, d = cube
    few = np.zeros(len(c.points), bool)
    few[:MIN_POINTS - 1] = True
    with pytest.raises(ReconstructionError, match=f"Too few feature points.*{MIN_POINTS - 1}, at least {MIN_POINTS}"):
        reconstruct(c.points, few, d.normals, d.params.spacing, {"source": "features"})


def test_points_on_a_line_or_one_spot_are_refused_not_meshed():
    t = np.linspace(0.0, 1.0, 200)
    line = np.stack([t, 2 * t, 3 * t], axis=1)
    up = np.tile([0.0, 0.0, 1.0], (200, 1))
    with pytest.raises(ReconstructionError, match="on a line or at one spot"):
        reconstruct(line, np.zeros(200, bool), up, 0.01, {"source": "all", **FAST})
    with pytest.raises(ReconstructionError, match="on a line or at one spot"):
        reconstruct(np.zeros((200, 3)), np.zeros(200, bool), up, 0.01, {"source": "all", **FAST})


def test_parameters_are_validated_with_the_one_template():
    assert parse_reconstruct_params().source == "features+sample"
    cases = {
        "depth": (20, "The 'depth' parameter must be an integer in [4, 12]. Got 20 instead."),
        "sample_step": (0, "The 'sample_step' parameter must be a number in (0, 50]. Got 0 instead."),
        "source": ("mesh", "The 'source' parameter must be one of 'features', 'features+sample', 'all'. "
                   "Got 'mesh' instead."),
        "iterations": (True, "The 'iterations' parameter must be an integer in [0, 100]. Got True instead."),
        "tolerance": (float("nan"), "The 'tolerance' parameter must be a finite number. Got nan instead."),
    }
    for name, (value, message) in cases.items():
        with pytest.raises(ParameterError) as exc:
            parse_reconstruct_params({name: value})
        assert str(exc.value) == message and exc.value.parameter == name
    with pytest.raises(ParameterError, match="Unknown parameter 'octree'. Allowed parameters: source, "):
        parse_reconstruct_params(octree=9)


def test_top_decile_change_is_the_mean_of_the_largest_tenth():
    old = np.tile([0.0, 0.0, 1.0], (20, 1))
    new = old.copy()
    new[0] = [0.0, 1.0, 0.0]  # 90 degrees
    new[1] = [0.0, np.sin(np.radians(30)), np.cos(np.radians(30))]  # 30 degrees
    assert top_decile_change(old, new) == pytest.approx(60.0)  # the 2 largest of 20


# -- files and the command line ------------------------------------------------------


def test_mesh_files_round_trip(tmp_path):
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], float)
    f = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])
    assert is_watertight(f) and not is_watertight(f[:3]) and not is_watertight(np.zeros((0, 3), int))
    write_mesh(tmp_path / "t.ply", v, f)
    write_mesh(tmp_path / "t.obj", v, f)
    for back in (read_mesh_ply(tmp_path / "t.ply"), read_obj(tmp_path / "t.obj")):
        np.testing.assert_allclose(back[0], v)
        np.testing.assert_array_equal(back[1], f)
    with pytest.raises(FeatdetError, match=r"must end in \.ply or \.obj"):
        mesh_format(tmp_path / "t.stl")


def test_cli_round_trip_writes_a_watertight_mesh(tmp_path, capsys):
    c = synthetic.cube(4000, seed=0)
    cloud = tmp_path / "cube.npy"
    np.save(cloud, c.points)
    out = tmp_path / "mesh.obj"  # the PLY writer is the service test's (and the round trip's above)
    code = main(["reconstruct", str(cloud), "-o", str(out), "--from", "all", "--depth", "6",
                 "--iterations", "2", "--json"])
    assert code == 0
    report = json.loads(capsys.readouterr().out)
    v, f = read_obj(out)
    assert report["mesh"]["faces"] == len(f) and report["mesh"]["watertight"] and is_watertight(f)
    assert report["parameters"]["source"] == "all" and report["parameters"]["depth"] == 6
    assert cube_distance(v).mean() < 0.01 * np.sqrt(3)


def test_cli_errors(tmp_path, capsys):
    cloud = tmp_path / "cube.npy"
    np.save(cloud, synthetic.cube(2000, seed=0).points)
    assert main(["reconstruct", str(cloud), "-o", str(tmp_path / "m.stl")]) == 1
    assert "must end in .ply or .obj" in capsys.readouterr().err
    assert main(["reconstruct", str(cloud), "-o", str(tmp_path / "m.ply"), "--depth", "3"]) == 2
    assert "The 'depth' parameter must be an integer in [4, 12]. Got 3 instead." in capsys.readouterr().err
    assert not (tmp_path / "m.ply").exists()

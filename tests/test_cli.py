"""The featdet command line, run as a real subprocess and in-process."""

import json
import subprocess
import sys

import numpy as np
import pytest
from plyfile import PlyData

from featdet import synthetic
from featdet.cli import main
from featdet.io import read_cloud, write_cloud_ply


@pytest.fixture(scope="module")
def cube_ply(tmp_path_factory):
    c = synthetic.cube(4000, seed=0)
    path = tmp_path_factory.mktemp("cli") / "cube.ply"
    write_cloud_ply(path, c.to_cloud())
    return path


def test_detect_round_trips_a_ply(cube_ply, tmp_path, capsys):
    out = tmp_path / "out.ply"
    assert main(["detect", str(cube_ply), "-o", str(out), "--truth", "label", "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["counts"]["points"] == 4000
    assert report["parameters"]["radius_abs"] > 0 and report["parameters"]["spacing"] > 0
    diag = report["diagnostics"]
    assert diag["labelled_share"] == report["counts"]["feature_or_boundary"] / 4000
    assert diag["noise_spacings"] == 0.0 and diag["warnings"] == []  # a clean cube
    assert {"read", "neighbours", "boundary", "write", "total"} <= set(report["timings"])
    assert 0 <= report["metrics"]["f1"] <= 1 and report["metrics"]["tp"] > 0
    v = PlyData.read(str(out))["vertex"]
    names = [p.name for p in v.properties]
    for name in ("x", "y", "z", "nx", "ny", "nz", "label", "scalar_label", "scalar_saliency", "scalar_boundary", "red", "green", "blue"):
        assert name in names, name
    assert v["scalar_label"].dtype == np.uint8
    back = read_cloud(out)
    assert np.allclose(back.points, read_cloud(cube_ply).points)
    assert int((v["scalar_label"] != 0).sum()) == report["counts"]["feature_or_boundary"]


def test_bad_parameter_exits_2_with_the_message(cube_ply, capsys):
    assert main(["detect", str(cube_ply), "--alpha", "7"]) == 2
    err = capsys.readouterr().err
    assert "The 'alpha' parameter must be a number in (0, 1). Got 7.0 instead." in err


def test_unreadable_input_exits_1(tmp_path, capsys):
    bad = tmp_path / "bad.ply"
    bad.write_bytes(b"not a cloud")
    assert main(["detect", str(bad)]) == 1
    assert "missing 'ply' magic" in capsys.readouterr().err
    assert main(["detect", str(tmp_path / "absent.ply")]) == 1


def test_params_json_and_preset(cube_ply, capsys):
    assert main(["detect", str(cube_ply), "--params", '{"preset": "paper", "radius": 5}', "--json"]) == 0
    p = json.loads(capsys.readouterr().out)["parameters"]
    assert p["preset"] == "paper" and p["radius"] == 5
    assert main(["detect", str(cube_ply), "--params", "{oops"]) == 2


def test_help_documents_every_parameter():
    out = subprocess.run(
        [sys.executable, "-m", "featdet.cli", "detect", "--help"], capture_output=True, text=True, check=True
    ).stdout
    for flag in ("--alpha", "--gamma", "--radius", "--mu-n", "--mu-p", "--boundary-threshold", "--normals", "--truth", "--json", "--preset"):
        assert flag in out, flag


def test_segment_and_lines(cube_ply, tmp_path, capsys):
    seg = tmp_path / "seg.ply"
    assert main(["segment", str(cube_ply), "-o", str(seg)]) == 0
    regions = PlyData.read(str(seg))["vertex"]["scalar_segment"]
    assert regions.max() + 1 >= 6
    obj = tmp_path / "lines.obj"
    assert main(["lines", str(cube_ply), "-o", str(obj)]) == 0
    assert "\nl " in obj.read_text()

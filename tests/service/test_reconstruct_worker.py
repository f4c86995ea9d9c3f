"""The worker running featdet-reconstruct: a real cloud file in, real mesh files out (the
live server's side is tests/service/test_reconstruct_process.py)."""

from __future__ import annotations

import json

import numpy as np
import pytest

pytest.importorskip("pymeshlab", reason="the reconstruct extra (PyMeshLab) is not installed")

from featdet import synthetic  # noqa: E402
from featdet.applications.reconstruct import parse_reconstruct_params, read_mesh_ply  # noqa: E402
from featdet.errors import FeatdetError, ParameterError  # noqa: E402
from featdet.mesh import is_watertight, read_obj  # noqa: E402
from service import memory, reconstruct  # noqa: E402
from service.processes import extra_per_point  # noqa: E402
from service.worker import failure_message, run_pipeline  # noqa: E402

PROCESS = "featdet-reconstruct"

FAST = {"depth": 6, "iterations": 3}


def test_pipeline_writes_both_meshes_and_reports_every_round(tmp_path):
    cloud = tmp_path / "input.npy"
    np.save(cloud, synthetic.cube(4000, seed=0).points)
    seen: list[tuple[float, str]] = []
    message = run_pipeline(cloud, tmp_path / "results", {}, None, lambda p, m: seen.append((p, m)), job_id="j1",
                           process_id=PROCESS, options={**FAST, "source": "all"})
    out = tmp_path / "results"
    assert sorted(p.name for p in out.iterdir()) == ["labels.npy", "mesh.obj", "mesh.ply", "result.json"]
    doc = json.loads((out / "result.json").read_text())
    v1, f1 = read_mesh_ply(out / "mesh.ply")
    v2, f2 = read_obj(out / "mesh.obj")
    assert doc["mesh"]["faces"] == len(f1) == len(f2) and is_watertight(f1) and doc["mesh"]["watertight"]
    np.testing.assert_allclose(v1, v2, atol=1e-6)
    assert doc["options"]["source"] == "all" and doc["process"] == PROCESS and doc["jobID"] == "j1"
    assert message.startswith("Reconstruction finished:") and "watertight" in message
    progress = [p for p, _ in seen]
    assert progress == sorted(progress) and 0 < progress[0] and progress[-1] <= 100
    rounds = [m for _, m in seen if m.startswith("Reconstructing the surface (round")]
    assert len(rounds) == doc["mesh"]["iterations"] >= 1
    assert [p.name for p in tmp_path.iterdir()] == sorted(["input.npy", "results"])  # no scratch left


def test_a_cloud_without_features_fails_with_the_reason_not_a_crash(tmp_path):
    cloud = tmp_path / "input.npy"
    np.save(cloud, synthetic.plane(3000, seed=0).points)
    with pytest.raises(FeatdetError) as exc:
        run_pipeline(cloud, tmp_path / "results", {}, None, lambda p, m: None, process_id=PROCESS, options=FAST)
    assert "no feature points" in failure_message(exc.value)
    assert not (tmp_path / "results").exists()


def test_bad_options_are_parameter_errors(tmp_path):
    cloud = tmp_path / "input.npy"
    np.save(cloud, synthetic.cube(500, seed=0).points)
    with pytest.raises(ParameterError, match="depth"):
        run_pipeline(cloud, tmp_path / "results", {}, None, lambda p, m: None, process_id=PROCESS,
                     options={"depth": 40})


def test_memory_estimate_grows_with_points_depth_and_the_share_used():
    default = parse_reconstruct_params()
    allp = parse_reconstruct_params(source="all")
    deep = parse_reconstruct_params(depth=10)
    assert reconstruct.bytes_per_point(default) < reconstruct.bytes_per_point(allp)
    assert reconstruct.bytes_per_point(default) < reconstruct.bytes_per_point(deep)
    assert reconstruct.reconstruct_bytes(10_000, default) < reconstruct.reconstruct_bytes(100_000, default)
    # Above every measurement (module docstring): 100 000 points at depth 8 took 378 MB.
    assert reconstruct.reconstruct_bytes(100_000, allp) > 378 * memory.MB
    # The process table hands the step's bytes to the memory estimate.
    assert extra_per_point(PROCESS, {}) == reconstruct.bytes_per_point(default)
    assert extra_per_point(PROCESS, {"source": "all", "depth": 11}) > extra_per_point(PROCESS, {})
    with pytest.raises(memory.MemoryLimitError):
        memory.check(1_000_000, {}, max_job_memory_mb=1000, extra_per_point=extra_per_point(PROCESS, {}))
    memory.check(1_000_000, {}, max_job_memory_mb=1000)  # the detection alone fits

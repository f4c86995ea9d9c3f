"""The command line's process-wide thread settings (featdet._process)."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from featdet import _process, synthetic
from featdet.io import write_cloud_ply

ROOT = Path(__file__).resolve().parents[1]

# A fresh interpreter: run the CLI's main() as the process entry point, then report
# the settings it left and what the libraries actually use.
PROBE = """
import json, os, sys
from featdet import cli
code = cli.main(sys.argv[1:])
import numba
print(json.dumps({"code": code,
                  "layer": numba.threading_layer(),
                  "env": {k: os.environ.get(k) for k in ("OPENBLAS_NUM_THREADS", "NUMBA_THREADING_LAYER")}}))
"""


@pytest.fixture(scope="module")
def cube_ply(tmp_path_factory):
    path = tmp_path_factory.mktemp("process") / "cube.ply"
    write_cloud_ply(path, synthetic.cube(3000, seed=0).to_cloud())
    return path


def _probe(args, **env):
    full = {k: v for k, v in os.environ.items() if k not in _process.CLI_ENV}
    full.update(env, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    out = subprocess.run([sys.executable, "-c", PROBE, *args], env=full, capture_output=True, text=True,
                         timeout=900, check=True).stdout
    return json.loads(out.strip().splitlines()[-1])


def test_importing_the_cli_loads_no_numpy():
    out = subprocess.run([sys.executable, "-c", "import sys, featdet.cli; print('numpy' in sys.modules)"],
                         env=dict(os.environ, PYTHONPATH=str(ROOT)), capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


def test_detect_process_gets_one_blas_thread_and_the_workqueue(cube_ply, tmp_path):
    pytest.importorskip("numba")
    report = _probe(["detect", str(cube_ply), "-o", str(tmp_path / "out.ply"), "--no-progress"])
    assert report["code"] == 0
    assert report["env"] == _process.CLI_ENV
    assert report["layer"] == "workqueue"


def test_the_users_settings_win(cube_ply, tmp_path):
    pytest.importorskip("numba")
    report = _probe(["detect", str(cube_ply), "-o", str(tmp_path / "out.ply"), "--no-progress"],
                    NUMBA_THREADING_LAYER="omp", OPENBLAS_NUM_THREADS="2")
    assert report["env"] == {"OPENBLAS_NUM_THREADS": "2", "NUMBA_THREADING_LAYER": "omp"}
    assert report["layer"] == "omp"


def test_only_local_commands_and_only_before_numpy():
    env: dict[str, str] = {}
    assert "numpy" in sys.modules  # this test process: too late, nothing is set
    assert _process.apply_cli_defaults("detect", env) == {} and env == {}
    assert _process.command_of(["detect", "a.ply"]) == "detect"
    assert _process.command_of(["--help"]) is None and _process.command_of([]) is None
    assert "serve" not in _process.LOCAL_COMMANDS and "submit" not in _process.LOCAL_COMMANDS


def test_settings_apply_in_a_fresh_process():
    code = ("import json, featdet._process as p; env = {'OPENBLAS_NUM_THREADS': '4'}; "
            "print(json.dumps([p.apply_cli_defaults('detect', env), env, p.apply_cli_defaults('serve', {})]))")
    out = subprocess.run([sys.executable, "-c", code], env=dict(os.environ, PYTHONPATH=str(ROOT)),
                         capture_output=True, text=True, check=True).stdout
    applied, env, serve = json.loads(out)
    assert applied == {"NUMBA_THREADING_LAYER": "workqueue"}  # the user's BLAS setting is kept
    assert env == {"OPENBLAS_NUM_THREADS": "4", "NUMBA_THREADING_LAYER": "workqueue"}
    assert serve == {}


def test_a_detect_process_imports_neither_the_applications_nor_the_service(cube_ply, tmp_path):
    code = ("import sys, featdet.cli as c; c.main(sys.argv[1:]); "
            "print(sorted(m for m in sys.modules if m.startswith(('service', 'featdet.applications'))))")
    out = subprocess.run([sys.executable, "-c", code, "detect", str(cube_ply), "-o", str(tmp_path / "o.ply"),
                          "--no-progress"], env=dict(os.environ, PYTHONPATH=str(ROOT)), capture_output=True,
                         text=True, timeout=900, check=True).stdout
    assert out.strip().splitlines()[-1] == "[]"


def test_the_full_parser_keeps_every_command():
    from featdet.cli import build_parser

    sub = next(a for a in build_parser()._actions if a.dest == "command")
    assert {"detect", "segment", "lines", "reconstruct"} <= set(sub.choices)
    only = next(a for a in build_parser("detect")._actions if a.dest == "command")
    assert set(only.choices) == {"detect"}

"""``featdet submit``: what another service's CI calls."""

from __future__ import annotations

import json

from svc_helpers import SAMPLE, SAMPLE_POINTS

import featdet
from featdet.cli import main as featdet_main
from service.cli import submit_main


def test_submit_wait_and_download(server, tmp_path, capsys):
    out = tmp_path / "out.ply"
    code = submit_main([str(SAMPLE), "--server", server.url, "--params", '{"truth": "label"}', "-o", str(out)])
    captured = capsys.readouterr()
    assert code == 0, captured.err
    summary = json.loads(captured.out)
    assert summary["counts"]["points"] == SAMPLE_POINTS and summary["metrics"] is not None
    assert summary["output"] == str(out)
    assert "100% successful" in captured.err  # the progress bar (plain lines off a terminal)
    cloud = featdet.read_cloud(out)
    assert len(cloud) == SAMPLE_POINTS


def test_submit_without_wait_prints_status(server, capsys):
    assert submit_main([str(SAMPLE), "--server", server.url]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["status"] in ("accepted", "running") and info["jobID"]


def test_submit_through_the_featdet_command(server, capsys):
    assert featdet_main(["submit", str(SAMPLE), "--server", server.url, "--wait", "--quiet"]) == 0
    captured = capsys.readouterr()
    assert json.loads(captured.out)["metrics"] is None and captured.err == ""


def test_submit_reports_problems(server, tmp_path, capsys):
    assert submit_main([str(SAMPLE), "--server", server.url, "--params", '{"alpha": 7}']) == 1
    err = capsys.readouterr().err
    assert "HTTP 422" in err and "params.alpha" in err and "Got 7 instead" in err

    bad = tmp_path / "bad.ply"
    bad.write_bytes(b"not a cloud")  # refused at upload: the header is checked before queueing
    assert submit_main([str(bad), "--server", server.url, "--wait", "--quiet"]) == 1
    assert "HTTP 422" in (err := capsys.readouterr().err) and "missing 'ply' magic" in err
    bad = tmp_path / "bad.xyz"
    bad.write_bytes(b"1 2 3\n" * 20 + b"4 5 nope\n")  # only the worker can tell
    assert submit_main([str(bad), "--server", server.url, "--wait", "--quiet"]) == 1
    assert "failed" in (err := capsys.readouterr().err) and "nope" in err

    assert submit_main([str(SAMPLE), "--server", server.url, "--params", "{oops"]) == 2
    assert "not valid JSON" in capsys.readouterr().err
    assert submit_main([str(tmp_path / "missing.ply"), "--server", server.url]) == 2
    assert submit_main([str(SAMPLE), "--server", "http://127.0.0.1:9"]) == 1
    assert "cannot talk to" in capsys.readouterr().err


def test_submit_any_process(server, tmp_path, capsys):
    out = tmp_path / "lines.obj"
    code = submit_main([str(SAMPLE), "--server", server.url, "--process", "featdet-lines", "--quiet", "-o", str(out)])
    captured = capsys.readouterr()
    assert code == 0, captured.err
    summary = json.loads(captured.out)
    assert summary["process"] == "featdet-lines" and summary["polylines"] >= 1 and "lines" not in summary
    text = out.read_text()
    assert sum(line.startswith("l ") for line in text.splitlines()) == summary["polylines"]
    assert submit_main([str(SAMPLE), "--server", server.url, "--process", "featdet-nope"]) == 1
    assert "Unknown process 'featdet-nope'" in capsys.readouterr().err

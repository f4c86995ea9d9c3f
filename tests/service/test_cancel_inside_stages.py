"""A job's cooperative cancel is checked inside long stages: between the tiles of a tiled
job (statistics and detection), not only at the ends of stages (real files, in process)."""

from __future__ import annotations

from pathlib import Path

import pytest
from clouds import ply_binary

from featdet.mesh import fandisk
from service.worker import JobCancelled, JobSpec, TaskContext, run_task


def _spec(tmp_path: Path, params: dict) -> JobSpec:
    src = tmp_path / "in.ply"
    src.write_bytes(ply_binary(fandisk(40_000, seed=4).points))
    return JobSpec("job-1", "detect", str(src), str(tmp_path / "results"), "ply", params)


@pytest.mark.parametrize("stage", ["statistics", "tiles"])
def test_a_tiled_job_is_cancelled_between_its_tiles(tmp_path, stage):
    reports: list[str] = []
    ran: list[int] = []

    def report(progress: float, message: str) -> None:
        reports.append(message)

    def cancelled() -> bool:  # DELETE arrives once the second tile of the pass is in
        return sum(f"({stage} done)" in m for m in reports) >= 2

    def counting_map(fn, items):
        for item in items:
            ran.append(item.index)
            yield fn(item)

    ctx = TaskContext(report, cancelled, counting_map)
    with pytest.raises(JobCancelled):
        run_task(_spec(tmp_path, {"tile_points": 5_000}), ctx)
    assert sum(f"({stage} done)" in m for m in reports) == 2
    assert not any("selection" in m or "Writing" in m for m in reports)
    assert not (tmp_path / "results").exists()  # nothing published
    assert len(ran) < 20  # the tiles after the cancel were never started


def test_an_untiled_job_is_cancelled_between_rounds(tmp_path):
    reports: list[str] = []
    ctx = TaskContext(lambda p, m: reports.append(m), lambda: any("round_1" in m for m in reports))
    with pytest.raises(JobCancelled):
        run_task(_spec(tmp_path, {"rounds": 3}), ctx)
    assert not any("round_2" in m for m in reports)

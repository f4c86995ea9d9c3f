"""The worker side of the ``featdet-reconstruct`` process: a watertight mesh of a cloud.

- :func:`reconstruct_step` is the step after the detection: iPSR on the detected
  features (:mod:`featdet.applications.reconstruct`), progress after every Poisson
  solve, the mesh written as PLY and OBJ; it returns ``(document, message)``, the
  keys to add to the job's ``result.json`` and the job's final message.
- :func:`run_reconstruct` is that step as the process table's runner
  (:mod:`service.processes`); the worker reads, checks the memory, detects, runs it
  and publishes the results (all files or none).
- :func:`bytes_per_point` and :func:`reconstruct_bytes` are the memory the step
  needs beyond the detection's estimate (:mod:`service.memory`).

Every failure the input can cause is a :class:`featdet.errors.FeatdetError` (no
features, too few points, points on a line, a degenerate surface, PyMeshLab not
installed), which :func:`service.worker.failure_message` turns into the failed job's
message; the worker process survives it.

Memory: screened Poisson's octree grows with the points it is given (M, the features
plus the sample) and the depth. Peak RSS of one iPSR round over the idle process
(``resource.getrusage``, Fandisk subsets, depth 8): 48 MB for 4 000 points, 123 MB
for 16 000, 284 MB for 50 000, 378 MB for 100 000; depth 10: 158 MB (16 000) and
570 MB (100 000). A line above every one of them::

    bytes = FIXED + PER_USED_POINT * M * DEPTH_GROWTH ** max(depth - 8, 0)

Before the detection M is not known; it is bounded by ``N * min(1, FEATURE_SHARE +
1 / sample_step**2)`` (a cube of ``sample_step`` spacings holds about sample_step**2
points of a surface; FEATURE_SHARE is the largest edge share of the labelled sets,
0.35) for ``features+sample``, by ``FEATURE_SHARE * N`` for ``features`` and by N for
``all``. :mod:`service.memory` adds :func:`bytes_per_point` to its per-point cost and
multiplies by its SAFETY factor; FIXED is within the detection's own fixed cost.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from . import memory

MESH_PLY, MESH_OBJ = "mesh.ply", "mesh.obj"

FIXED = 40 * memory.MB
PER_USED_POINT = 6000.0
DEPTH_GROWTH = 1.25
FEATURE_SHARE = 0.35

#: (fraction of this step done, 0..1; message)
StepReport = Callable[[float, str], None]


def used_share(options) -> float:
    """Largest share of the cloud's points the reconstruction is given (module docstring)."""
    if options.source == "all":
        return 1.0
    if options.source == "features":
        return FEATURE_SHARE
    return min(1.0, FEATURE_SHARE + 1.0 / options.sample_step**2)


def bytes_per_point(options) -> float:
    """Bytes per input point the reconstruction needs beyond the detection (FIXED aside)."""
    return used_share(options) * PER_USED_POINT * DEPTH_GROWTH ** max(options.depth - 8, 0)


def reconstruct_bytes(points: int, options) -> int:
    """Bytes the reconstruction step needs for a cloud of ``points`` points (before SAFETY)."""
    return int(FIXED + points * bytes_per_point(options))


def reconstruct_step(cloud, detection, options, out: Path, report: StepReport) -> tuple[dict[str, Any], str]:
    """iPSR on the detection's features; writes ``mesh.ply`` and ``mesh.obj`` into ``out``.

    Parameters
    ----------
    cloud : featdet.cloud.PointCloud
    detection : featdet.result.Detection
    options : featdet.applications.reconstruct.ReconstructParams
    out : Path
        Existing directory the result files go into.
    report : callable(fraction, message)
        Called after every Poisson solve (one per round, plus the final one).

    Returns
    -------
    document : dict
        ``mesh`` (counts, rounds, why they stopped, the change per round, watertight)
        and ``reconstruction_timings`` (seconds per part of the step); the worker adds
        the options as resolved.
    message : str
    """
    from featdet.applications.reconstruct import reconstruct, write_mesh

    cap = options.iterations + 1

    def on_progress(stage: str, fraction: float) -> None:
        report(min(fraction, 1.0), f"Reconstructing the surface ({stage} done; at most {cap} Poisson solves).")

    report(0.0, "Reconstructing the surface (iPSR).")
    rec = reconstruct(cloud.points, np.asarray(detection.labels) != 0, detection.normals,
                      float(detection.params.spacing), options, progress=on_progress)
    t0 = time.perf_counter()
    write_mesh(out / MESH_PLY, rec.vertices, rec.faces)
    write_mesh(out / MESH_OBJ, rec.vertices, rec.faces)
    timings = {k: round(float(v), 6) for k, v in rec.timings.items()}
    timings["write_mesh"] = round(time.perf_counter() - t0, 6)
    summary = rec.summary()
    document = {"mesh": summary, "reconstruction_timings": timings}
    closed = "watertight" if rec.watertight else "not watertight"
    return document, (f"Reconstruction finished: {summary['faces']} faces ({closed}) from {summary['points_used']} "
                      f"of {len(cloud)} points, {summary['iterations']} rounds ({summary['stop']}).")


def run_reconstruct(ctx) -> tuple[dict[str, Any], str]:
    """The process runner: ``ctx`` carries ``cloud``, ``detection``, ``options`` (a
    validated ReconstructParams), ``out`` and ``report(fraction, message)``."""
    return reconstruct_step(ctx.cloud, ctx.detection, ctx.options, ctx.out, ctx.report)

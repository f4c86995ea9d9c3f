"""The worker side of the ``featdet-reconstruct`` process: a watertight mesh of a cloud.

- :func:`reconstruct_step` is the step after the detection: iPSR on the detected
  features (:mod:`featdet.applications.reconstruct`), progress after every Poisson
  solve, the mesh written as PLY and OBJ; it returns ``(document, message)``, the
  keys to add to the job's ``result.json`` and the job's final message.
- :func:`run_pipeline` is the whole job from its input file, in the manner of
  :func:`service.worker.run_pipeline`: read, check the memory, detect, reconstruct,
  write, publish (all files or none).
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
``all``. :mod:`service.memory` multiplies by its SAFETY factor.
"""

from __future__ import annotations

import io
import json
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from . import files, memory
from .worker import _plain

MESH_PLY, MESH_OBJ = "mesh.ply", "mesh.obj"

#: Progress (0-100) at which the whole job's stages start (run_pipeline).
READ, DETECT, RECONSTRUCT, WRITE = 2, 5, 30, 97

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


def check_memory(points: int, params: dict[str, Any] | None, options, max_job_memory_mb: float = 0.0, *,
                 data_bytes: int = 0, memory_budget_mb: float = 0.0) -> memory.Estimate:
    """Detection plus reconstruction against the memory there is; raises
    :class:`service.memory.MemoryLimitError` (the job's message) when it cannot fit."""
    k = min(memory.expected_neighbours(params), max(points, 1))
    need = memory.estimate_bytes(points, k, data_bytes, wide=memory.has_wide_scale(params)) + \
        int(memory.SAFETY * reconstruct_bytes(points, options))
    available, source = memory.available_bytes(max_job_memory_mb, memory_budget_mb)
    est = memory.Estimate(points, k, need, available, source)
    if not est.fits:
        assert est.available is not None
        raise memory.MemoryLimitError(
            f"The reconstruction would need about {need / memory.MB:,.0f} MB of memory ({points:,} points, "
            f"octree depth {options.depth}) but only {est.available / memory.MB:,.0f} MB are {est.source}; "
            "send a smaller cloud, a smaller depth or source='features+sample' with a larger sample_step.",
            need, est.available)
    return est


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
        and ``reconstruction`` (parameters, timings).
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
    document = {"mesh": summary, "reconstruction": {"parameters": options.model_dump(), "timings": timings}}
    closed = "watertight" if rec.watertight else "not watertight"
    return document, (f"Reconstruction finished: {summary['faces']} faces ({closed}) from {summary['points_used']} "
                      f"of {len(cloud)} points, {summary['iterations']} rounds ({summary['stop']}).")


def run_reconstruct(ctx) -> tuple[dict[str, Any], str]:
    """The process runner: ``ctx`` carries ``cloud``, ``detection``, ``options`` (a
    validated ReconstructParams), ``out`` and ``report(fraction, message)``."""
    return reconstruct_step(ctx.cloud, ctx.detection, ctx.options, ctx.out, ctx.report)


def run_pipeline(
    input_path: Path,
    result_dir: Path,
    params: dict[str, Any],
    options: dict[str, Any] | None,
    report: Callable[[float, str], None],
    *,
    job_id: str | None = None,
    input_format: str | None = None,
    max_points: int | None = None,
    max_job_memory_mb: float = 0.0,
    memory_budget_mb: float = 0.0,
) -> str:
    """One ``featdet-reconstruct`` job: cloud file + parameters -> mesh files; return the message.

    ``params`` are the detection's, ``options`` the reconstruction's (both validated
    here, with :class:`featdet.errors.ParameterError`). ``report(progress 0-100,
    message)`` as :func:`service.worker.run_pipeline`'s. Results in ``result_dir``:
    ``mesh.ply``, ``mesh.obj``, ``labels.npy`` and ``result.json``.
    """
    import featdet
    import featdet.io
    from featdet.applications.reconstruct import parse_reconstruct_params
    from featdet.params import parse_params

    t0 = time.perf_counter()
    report(READ, "Reading the input cloud.")
    fmt = (input_format or input_path.suffix).lower().lstrip(".")
    parsed = parse_params(params)
    opts = parse_reconstruct_params(options or {})
    declared = featdet.io.inspect_cloud(input_path, fmt)
    if declared is not None:  # known from the header: refuse before reading the body
        check_memory(declared.points, params, opts, max_job_memory_mb, data_bytes=declared.data_bytes,
                     memory_budget_mb=memory_budget_mb)
    cloud = featdet.io.read_cloud(input_path, fmt, max_points=max_points)
    if declared is None:
        check_memory(len(cloud), params, opts, max_job_memory_mb, memory_budget_mb=memory_budget_mb)
    t_read = time.perf_counter() - t0

    def on_detect(stage: str, fraction: float) -> None:
        fraction = min(max(float(fraction), 0.0), 1.0)
        report(DETECT + (RECONSTRUCT - DETECT) * fraction, f"Detecting features ({stage} done).")

    report(DETECT, "Detecting features.")
    detection = featdet.detect(cloud, parsed, progress=on_detect)

    def on_step(fraction: float, message: str) -> None:
        report(RECONSTRUCT + (WRITE - RECONSTRUCT) * min(max(fraction, 0.0), 1.0), message)

    partial = files.partial_result_dir(result_dir)
    files.remove_results(result_dir)  # leftovers of an earlier, interrupted run
    partial.mkdir(parents=True)
    document, message = reconstruct_step(cloud, detection, opts, partial, on_step)

    report(WRITE, "Writing the results.")
    labels = np.asarray(detection.labels)
    buf = io.BytesIO()
    np.save(buf, labels, allow_pickle=False)
    files.atomic_write_bytes(partial / files.LABELS_NPY, buf.getvalue())
    timings = {k: round(float(v), 6) for k, v in detection.timings.items()}
    timings["read"] = round(t_read, 6)
    timings["total"] = round(time.perf_counter() - t0, 6)
    result = {"jobID": job_id, "counts": {k: int(v) for k, v in detection.counts.items()},
              "parameters": _plain(detection.params.as_dict()),
              "timings": timings, **document}
    files.atomic_write_bytes(partial / files.RESULT_JSON, json.dumps(result, separators=(",", ":")).encode())
    files.publish_results(partial, result_dir)
    return message

"""The worker-side step of each process, run after the detection (see :mod:`service.processes`).

A runner gets a :class:`RunContext` (the cloud, its detection, the process's options,
the directory to write into, a progress callback), writes its files there and returns
``(document, message)``: keys to add to the job's ``result.json`` and the job's final
message. The worker writes ``labels.npy`` and ``result.json`` itself.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from . import files


@dataclass
class RunContext:
    cloud: Any  # featdet.cloud.PointCloud, N points
    detection: Any  # featdet.result.Detection of the cloud
    options: Any  # the process's options model, validated
    out: Path  # directory the results are written into (published when the job succeeds)
    report: Callable[[float, str], None]  # (fraction of this step done 0..1, message)


def _counts(ctx: RunContext) -> str:
    c = ctx.detection.counts
    return f"{c.get('feature', 0)} feature and {c.get('boundary', 0)} boundary points out of {c.get('points', 0)}"


def run_detect(ctx: RunContext) -> tuple[dict[str, Any], str]:
    """The labelled PLY, as ``featdet detect -o`` writes it."""
    import featdet.io

    featdet.io.write_result_ply(ctx.out / files.RESULT_PLY, ctx.cloud, ctx.detection)
    return {}, f"Detection finished: {_counts(ctx)}."


def run_segment(ctx: RunContext) -> tuple[dict[str, Any], str]:
    """Regions grown over the non-feature points; the PLY gets ``scalar_segment``."""
    import featdet.io
    from featdet.applications import segment

    o, d = ctx.options, ctx.detection
    ctx.report(0.0, "Growing regions.")
    regions = segment(ctx.cloud.points, np.asarray(d.labels) != 0, normals=d.normals, k=o.neighbours,
                      min_size=o.min_size, max_angle_deg=o.max_angle if o.max_angle < 90 else None)
    regions = regions.astype(np.int32)
    ctx.report(0.8, "Writing the segmented cloud.")
    featdet.io.write_cloud_ply(ctx.out / files.RESULT_PLY, ctx.cloud, {
        "scalar_label": np.asarray(d.labels, dtype=np.uint8),
        "scalar_saliency": np.asarray(d.saliency, dtype=np.float32),
        "scalar_boundary": np.asarray(d.boundary_score, dtype=np.float32),
        "scalar_segment": regions,
    }, comments=("featdet segments: scalar_segment is the region id (0 = largest)",))
    _save_npy(ctx.out / files.SEGMENTS_NPY, regions)
    sizes = np.bincount(regions[regions >= 0]).tolist() if regions.size else []
    return ({"segments": regions.tolist(), "regions": len(sizes), "region_sizes": sizes},
            f"Segmentation finished: {len(sizes)} regions ({_counts(ctx)}).")


def multilinestring(lines) -> dict[str, Any]:
    """A GeoJSON MultiLineString geometry of ``FeatureLines`` (positions x, y, z)."""
    return {"type": "MultiLineString",
            "coordinates": [lines.nodes[p].round(9).tolist() for p in lines.polylines]}


def run_lines(ctx: RunContext) -> tuple[dict[str, Any], str]:
    """Polylines through the features: OBJ and GeoJSON."""
    from featdet.applications import extract_feature_lines, write_polylines_obj

    o, d = ctx.options, ctx.detection
    spacing = float(d.params.spacing)
    ctx.report(0.0, "Tracing feature lines.")
    step = o.step * spacing
    lines = extract_feature_lines(ctx.cloud.points, np.asarray(d.labels) != 0, spacing,
                                  radius=o.refine_radius * spacing, step=step, link=o.link * step,
                                  min_length=o.min_length * step)
    ctx.report(0.8, "Writing the polylines.")
    write_polylines_obj(ctx.out / files.LINES_OBJ, lines)
    geometry = multilinestring(lines)
    total = float(lines.lengths().sum()) if lines.polylines else 0.0
    feature = {"type": "Feature", "geometry": geometry,
               "properties": {"polylines": len(lines.polylines), "total_length": total}}
    files.atomic_write_bytes(ctx.out / files.LINES_GEOJSON, json.dumps(feature, separators=(",", ":")).encode())
    return ({"lines": geometry, "polylines": len(lines.polylines), "total_length": total},
            f"Feature lines finished: {len(lines.polylines)} polylines of total length {total:.6g} "
            f"({_counts(ctx)}).")


def _save_npy(path: Path, array: np.ndarray) -> None:
    import io

    buf = io.BytesIO()
    np.save(buf, array, allow_pickle=False)
    files.atomic_write_bytes(path, buf.getvalue())

"""The ``featdet`` command line: ``detect`` (and the applications ``segment``, ``lines``,
``reconstruct``) locally, ``serve`` and ``submit`` for the service.

Every detection parameter of :class:`featdet.params.DetectParams` is a flag
(``--mu-n`` for ``mu_n``), with its help generated from the model, so the CLI and
the API cannot drift apart.
"""

from __future__ import annotations

import argparse
import gc
import json
import sys
import time
from pathlib import Path
from typing import Any, Sequence

from ._pages import small_pages
from .errors import FeatdetError, ParameterError
from .params import DetectParams, allowed_values, parse_params

EXIT_OK, EXIT_INPUT, EXIT_USAGE = 0, 1, 2


class ProgressBar:
    """A one-line progress bar on stderr, shown once a run takes more than a moment."""

    def __init__(self, enabled: bool, delay: float = 0.5, stream=None):
        self.enabled = enabled
        self.delay = delay
        self.stream = stream or sys.stderr
        self.start = time.perf_counter()
        self.shown = False

    def __call__(self, stage: str, fraction: float) -> None:
        if not self.enabled or time.perf_counter() - self.start < self.delay:
            return
        width = 30
        filled = int(round(width * min(max(fraction, 0.0), 1.0)))
        bar = "#" * filled + "-" * (width - filled)
        self.stream.write(f"\r[{bar}] {100 * fraction:5.1f}% {stage:<12}")
        self.stream.flush()
        self.shown = True

    def close(self) -> None:
        if self.shown:
            self.stream.write("\n")
            self.stream.flush()


def _flag(name: str) -> str:
    return "--" + name.replace("_", "-")


def add_param_arguments(parser: argparse.ArgumentParser, model: type = DetectParams, *,
                        title: str = "detection parameters (defaults from --preset)",
                        prefix: str = "param_", flags: dict[str, str] | None = None) -> None:
    """One flag per parameter of ``model``, typed and documented from the model.

    ``flags`` renames some flags (``{"source": "--from"}``); values land in
    ``args.<prefix><name>``, None when not given.
    """
    group = parser.add_argument_group(title)
    for name, field in model.model_fields.items():
        ann = field.annotation
        kind = int if ann is int else (float if ann is float else str)
        default = field.default
        group.add_argument(
            (flags or {}).get(name, _flag(name)),
            dest=f"{prefix}{name}",
            type=kind,
            default=None,
            metavar=name.upper() if kind is not str else None,
            choices=getattr(ann, "__args__", None) if kind is str else None,
            help=f"{field.description} Allowed: {allowed_values(name, model)}; default {default!r}.".replace("%", "%%"),
        )


def collect_params(args: argparse.Namespace, model: type = DetectParams, prefix: str = "param_") -> dict[str, Any]:
    """Parameters of ``model`` the user gave on the command line, by name."""
    out = {}
    for name in model.model_fields:
        value = getattr(args, f"{prefix}{name}", None)
        if value is not None:
            out[name] = value
    return out


def _add_detect(sub) -> None:
    p = sub.add_parser(
        "detect",
        help="detect feature and boundary points of a point cloud file",
        description="Detect feature and boundary points; write a labelled binary PLY (or LAS/LAZ).",
    )
    p.add_argument("input", help="input cloud: .ply, .xyz, .txt, .csv, .npy, .npz, .las or .laz")
    p.add_argument("-o", "--output", help="output PLY with scalar_label, scalar_saliency, scalar_boundary; "
                   "or .las/.laz: the input's points and header with extra bytes label and saliency")
    p.add_argument(
        "--truth",
        metavar="FIELD|color",
        help="ground truth for metrics: a vertex property (nonzero = feature) or 'color' "
        "(PCEDNet colours, non-white = feature)",
    )
    p.add_argument("--json", action="store_true", help="print one JSON document with counts, parameters, timings, metrics")
    p.add_argument("--params", metavar="JSON", help="parameters as a JSON object (flags take precedence)")
    p.add_argument("--no-progress", action="store_true", help="never show the progress bar on stderr")
    add_param_arguments(p)
    p.set_defaults(func=run_detect)


def run_detect(args: argparse.Namespace) -> int:
    from . import io, metrics
    from .detector import detect

    given: dict[str, Any] = {}
    if args.params:
        try:
            given = json.loads(args.params)
        except json.JSONDecodeError as exc:
            raise ParameterError(f"--params is not valid JSON: {exc.msg} at position {exc.pos}") from None
    params = parse_params(given, **collect_params(args))

    timings: dict[str, float] = {}
    t0 = time.perf_counter()
    cloud = io.read_cloud(args.input)
    timings["read"] = time.perf_counter() - t0
    truth = metrics.truth_from_cloud(cloud, args.truth) if args.truth else None

    bar = ProgressBar(enabled=not args.no_progress and sys.stderr.isatty())
    try:
        result = detect(cloud, params, progress=bar)
    finally:
        bar.close()
    timings.update(result.timings)

    if args.output:
        t0 = time.perf_counter()
        io.write_result(args.output, cloud, result, source=args.input)
        timings["write"] = time.perf_counter() - t0
    timings["total"] = sum(timings.values())

    scores = metrics.score(result.labels != 0, truth) if truth is not None else None
    report = {
        "input": str(args.input),
        "output": str(args.output) if args.output else None,
        "counts": result.counts,
        "parameters": result.params.as_dict(),
        "diagnostics": result.diagnostics,
        "timings": {k: round(v, 6) for k, v in timings.items()},
        "metrics": scores,
    }
    if args.json:
        print(json.dumps(report, indent=2))
    else:
        c = result.counts
        print(
            f"{c['points']} points: {c['feature']} feature, {c['boundary']} boundary "
            f"(radius {result.params.radius_abs:.6g}, spacing {result.params.spacing:.6g}) "
            f"in {timings['total']:.2f} s"
        )
        if scores is not None:
            print(
                "Pre {precision:.4f}  Rec {recall:.4f}  IoU {iou:.4f}  F1 {f1:.4f}  MCC {mcc:.4f}".format(**scores)
            )
        if args.output:
            print(f"wrote {args.output}")
        for warning in result.diagnostics.get("warnings", []):
            print(f"featdet: warning: {warning}", file=sys.stderr)
    return EXIT_OK


def _add_applications(sub) -> None:
    seg = sub.add_parser(
        "segment",
        help="segment a cloud into regions separated by its detected features",
        description="Detect features, then grow regions over the non-feature points (paper Section 5); "
        "writes the result PLY plus a scalar_segment property.",
    )
    seg.add_argument("input", help="input cloud")
    seg.add_argument("-o", "--output", required=True, help="output PLY")
    seg.add_argument("--min-size", type=int, default=50, help="regions with fewer points are merged into neighbours")
    seg.add_argument("--max-angle", type=float, default=10.0, help="do not grow across normals differing by more (degrees)")
    add_param_arguments(seg)
    seg.set_defaults(func=run_segment)

    lines = sub.add_parser(
        "lines",
        help="extract feature lines (polylines) from a cloud's detected features",
        description="Detect features, thin them to their ridges and connect them into polylines (paper Section 5); "
        "writes an OBJ of 'l' elements.",
    )
    lines.add_argument("input", help="input cloud")
    lines.add_argument("-o", "--output", required=True, help="output OBJ")
    add_param_arguments(lines)
    lines.set_defaults(func=run_lines)


def _add_reconstruct(sub) -> None:
    from .applications.reconstruct import ReconstructParams

    rec = sub.add_parser(
        "reconstruct",
        help="reconstruct a watertight mesh from a cloud's detected features (iPSR)",
        description="Detect features, then run iterative screened Poisson reconstruction (iPSR, Hou et al. "
        "2022) on them, with no input normals (paper Section 5). Needs PyMeshLab: pip install "
        "'featdet[reconstruct]'.",
    )
    rec.add_argument("input", help="input cloud")
    rec.add_argument("-o", "--output", required=True, help="output mesh: .ply (binary) or .obj")
    rec.add_argument("--json", action="store_true", help="print one JSON document with counts, parameters, timings")
    add_param_arguments(rec, ReconstructParams, title="reconstruction parameters", prefix="rec_",
                        flags={"source": "--from"})
    add_param_arguments(rec)
    rec.set_defaults(func=run_reconstruct)


def run_reconstruct(args: argparse.Namespace) -> int:
    from .applications.reconstruct import (ReconstructParams, mesh_format, parse_reconstruct_params,
                                           reconstruct, write_mesh)

    mesh_format(args.output)  # a bad extension fails before minutes of work
    rparams = parse_reconstruct_params(collect_params(args, ReconstructParams, "rec_"))
    t0 = time.perf_counter()
    cloud, result = _detect_file(args)
    t_detect = time.perf_counter() - t0
    bar = ProgressBar(enabled=sys.stderr.isatty())
    try:
        rec = reconstruct(cloud.points, result.labels != 0, result.normals, result.params.spacing, rparams,
                          progress=bar)
    finally:
        bar.close()
    t1 = time.perf_counter()
    write_mesh(args.output, rec.vertices, rec.faces)
    timings = {"detect": t_detect, **{k: v for k, v in rec.timings.items() if k != "total"},
               "write": time.perf_counter() - t1}
    timings["total"] = t_detect + rec.timings["total"] + timings["write"]
    if args.json:
        print(json.dumps({"input": str(args.input), "output": str(args.output), "counts": result.counts,
                          "mesh": rec.summary(), "parameters": rparams.model_dump(),
                          "timings": {k: round(v, 6) for k, v in timings.items()}}, indent=2))
    else:
        s = rec.summary()
        print(f"{s['faces']} faces, {s['vertices']} vertices ({'watertight' if s['watertight'] else 'NOT watertight'}) "
              f"from {s['points_used']} of {len(cloud)} points; {s['iterations']} rounds ({s['stop']}) "
              f"in {timings['total']:.1f} s; wrote {args.output}")
    return EXIT_OK


def _detect_file(args):
    from . import io
    from .detector import detect

    cloud = io.read_cloud(args.input)
    bar = ProgressBar(enabled=sys.stderr.isatty())
    try:
        return cloud, detect(cloud, parse_params(collect_params(args)), progress=bar)
    finally:
        bar.close()


def run_segment(args: argparse.Namespace) -> int:
    import numpy as np

    from . import io
    from .applications import segment

    cloud, result = _detect_file(args)
    regions = segment(
        cloud.points, result.labels != 0, normals=result.normals, min_size=args.min_size, max_angle_deg=args.max_angle
    )
    io.write_cloud_ply(args.output, cloud, _result_properties(result) | {"scalar_segment": regions.astype(np.int32)})
    print(f"{int(regions.max()) + 1} regions; wrote {args.output}")
    return EXIT_OK


def _result_properties(result) -> dict:
    return {
        "scalar_label": result.labels,
        "scalar_saliency": result.saliency,
        "scalar_boundary": result.boundary_score,
    }


def run_lines(args: argparse.Namespace) -> int:
    from .applications import extract_feature_lines, write_polylines_obj

    cloud, result = _detect_file(args)
    lines = extract_feature_lines(cloud.points, result.labels != 0, result.params.spacing)
    write_polylines_obj(args.output, lines)
    print(f"{len(lines.polylines)} polylines, total length {lines.lengths().sum():.6g}; wrote {args.output}")
    return EXIT_OK


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="featdet",
        description="Feature detection on point clouds (Robust and Accurate Feature Detection "
        "on Point Clouds, CAD 2023): a CLI and a web service.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    _add_detect(sub)
    _add_applications(sub)
    _add_reconstruct(sub)
    try:
        from service.cli import add_service_subcommands
        from service.openapi_export import add_openapi_subcommand
    except ImportError:  # the service package is not installed
        pass
    else:
        add_service_subcommands(sub)
        add_openapi_subcommand(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        with small_pages():  # the read, detect and write of large clouds: featdet._pages
            return _run(args)
    finally:
        # The process ends next: move every object to the permanent generation so the
        # interpreter's final collection does not walk the ~10^6 objects of Numba and
        # LLVM (0.15-0.2 s per run, measured). Objects are still freed by refcounting.
        gc.freeze()


def _run(args: argparse.Namespace) -> int:
    try:
        return int(args.func(args) or 0)
    except ParameterError as exc:
        print(f"featdet: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except (FeatdetError, FileNotFoundError, IsADirectoryError, PermissionError) as exc:
        print(f"featdet: error: {exc}", file=sys.stderr)
        return EXIT_INPUT
    except KeyboardInterrupt:
        print("featdet: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())

"""The processes the service runs: one table, ``PROCESSES`` (id -> :class:`Process`).

Every process reads one cloud, runs the detection on it (so every ``DetectParams``
field and ``truth`` are inputs of every process) and then its own step, in a worker
of the executor's pool. A :class:`Process` entry says everything the API and the
worker need:

- ``options``: a pydantic model of the process's own inputs (beside the cloud, the
  detection parameters and ``truth``); its JSON schema is the inputs' schema;
- ``runner``: the worker-side step, ``runner(ctx) -> (document, message)``, run after
  the detection with a :class:`RunContext` (see :mod:`service.runners`);
- ``outputs``: what it produces, each one file of the job's results directory
  (``GET /jobs/{jobID}/results?format=<format>``) and, optionally, an inline value;
- ``memory_per_point``: bytes per point its step needs beyond the detection (the
  memory estimate of :mod:`service.memory` adds them).

Adding a process is adding one entry to ``PROCESSES`` (and its runner): the routes,
the process descriptions, the OpenAPI document, the worker, the memory estimate and
``featdet submit --process`` follow the table.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from pydantic import BaseModel, ConfigDict, Field

from featdet.errors import ParameterError
from featdet.applications.reconstruct import ReconstructParams
from featdet.params import DetectParams, validate_model

from . import __version__, files, reconstruct, runners
from .schemas import TRUTH_DESCRIPTION


#: Media types a cloud may be sent as -> the reader's format (its file extension): an OGC
#: input's mediaType, or a multipart part's Content-Type when the file name has no known
#: extension (the extension wins).
CLOUD_MEDIA_TYPES: dict[str, str] = {
    "application/x-ply": "ply",
    "application/ply": "ply",
    "text/x-xyz": "xyz",
    "text/plain": "txt",
    "text/csv": "csv",
    "application/x-npy": "npy",
    "application/x-npz": "npz",
    "application/vnd.las": "las",
    "application/vnd.laszip": "laz",
}

JSON, PLY, NPY = "application/json", "application/x-ply", "application/x-npy"
OBJ, GEOJSON = "model/obj", "application/geo+json"



@dataclass(frozen=True)
class Output:
    """One output of a process: a file of the job's results, optionally inline too.

    ``value`` turns the job's result document (``result.json``) into the output's
    inline value; None: the output is only sent by reference (a link to the file).
    """

    id: str
    title: str
    description: str
    format: str  # ?format= of GET /jobs/{jobID}/results that serves the file
    file: str  # file name in the job's results directory
    media_type: str
    schema: dict[str, Any] = field(default_factory=lambda: {"type": "string", "contentEncoding": "binary"})
    value: Callable[[dict[str, Any]], Any] | None = None
    transmission: str = "reference"  # default transmission mode: "value" or "reference"


@dataclass(frozen=True)
class Process:
    """One entry of the process table (see the module docstring)."""

    id: str
    title: str
    description: str
    options: type[BaseModel]
    runner: Callable[["runners.RunContext"], tuple[dict[str, Any], str]]
    outputs: tuple[Output, ...]
    memory_per_point: Callable[[BaseModel], float] = lambda options: 0.0
    keywords: tuple[str, ...] = ()
    version: str = __version__
    # Share of the detection's progress range (10-90 %) left to the runner, and the name
    # of its entry in the results' timings.
    step_share: float = 0.25
    step: str = ""  # default: the id without 'featdet-'

    @property
    def step_name(self) -> str:
        return self.step or self.id.removeprefix("featdet-")

    def output(self, output_id: str) -> Output | None:
        return next((o for o in self.outputs if o.id == output_id), None)

    def by_format(self, fmt: str) -> Output | None:
        return next((o for o in self.outputs if o.format == fmt), None)


class NoOptions(BaseModel):
    """featdet-detect has no inputs beyond the detection parameters."""

    model_config = ConfigDict(extra="forbid", frozen=True)


class SegmentOptions(BaseModel):
    """Region growing (the paper's Section 5) over the points the detection left unlabelled."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    neighbours: int = Field(8, ge=1, le=64, description="Nearest neighbours linked when growing a region.",
                            examples=[8])
    min_size: int = Field(50, ge=1, le=100_000_000, description="Regions with fewer points are dissolved "
                          "into the regions of their nearest points.", examples=[50])
    max_angle: float = Field(10.0, gt=0, le=90, description="A region does not grow across two neighbours "
                             "whose normals differ by more than this, in degrees (90 = no such cut). Detected "
                             "features alone may leave gaps where two faces meet; the angle closes them.",
                             examples=[10.0])


class LinesOptions(BaseModel):
    """Feature lines (the paper's Section 5): refine, thin, connect by a spanning tree, prune.

    Lengths are multiples of the cloud's spacing (``parameters.spacing`` of the results)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    refine_radius: float = Field(3.0, gt=0, le=50, description="Radius within which feature points are pulled "
                                 "onto their ridge, in spacings.", examples=[3.0])
    step: float = Field(2.0, gt=0, le=50, description="Voxel side of the thinning, in spacings (one node per "
                        "voxel).", examples=[2.0])
    link: float = Field(2.5, gt=1, le=10, description="Longest edge of the spanning tree, in multiples of step.",
                        examples=[2.5])
    min_length: float = Field(5.0, ge=0, le=1000, description="Spurs (branches ending in a leaf) shorter than "
                              "this are pruned, in multiples of step.", examples=[5.0])


def _summary(doc: dict[str, Any]) -> dict[str, Any]:
    return {k: v for k, v in doc.items() if k not in ("labels", "segments", "lines", "jobID")}


SUMMARY_SCHEMA = {"type": "object", "description": "counts, metrics, parameters (as resolved), timings."}
LABELS = Output(
    "labels", "Labels", "One label per input point, in input order: 0 non-feature, 1 feature, 2 boundary. "
    "By reference: a NumPy uint8 .npy of shape (N,).", "npy", files.LABELS_NPY, NPY,
    schema={"type": "array", "items": {"type": "integer", "enum": [0, 1, 2]}},
    value=lambda doc: doc["labels"], transmission="value")


def _summary_output(what: str) -> Output:
    return Output("summary", "Summary", f"{what}, the counts of each label, the metrics against 'truth' (null "
                  "without it), the parameters as resolved for the cloud and the time per stage. By reference: "
                  "featdet's results document (result.json).", "json", files.RESULT_JSON, JSON,
                  schema=SUMMARY_SCHEMA, value=_summary, transmission="value")


PROCESSES: dict[str, Process] = {p.id: p for p in (
    Process(
        id="featdet-detect",
        title="Feature detection",
        description="Labels every point of a cloud as non-feature (0), feature (1) or boundary (2), after "
        "Robust and Accurate Feature Detection on Point Clouds (CAD 2023).",
        options=NoOptions,
        runner=runners.run_detect,
        step_share=0.0,  # its runner only writes the labelled PLY
        step="write",
        keywords=("point cloud", "feature detection", "edges"),
        outputs=(  # the cloud first: the statusInfo links keep their order (JSON, PLY, NPY)
            Output("cloud", "Labelled cloud", "The input cloud with scalar_label, scalar_saliency, "
                   "scalar_boundary and label colours, as `featdet detect -o` writes it (binary PLY).",
                   "ply", files.RESULT_PLY, PLY),
            LABELS,
            _summary_output("The detection's summary"),
        ),
    ),
    Process(
        id="featdet-segment",
        title="Segmentation by region growing",
        description="Detects the features, then grows regions over the other points, bounded by the features "
        "and by normal changes (the paper's Section 5); every point gets a region id 0..R-1 (largest first). "
        "With the defaults the sample cube splits into its 6 faces.",
        options=SegmentOptions,
        runner=runners.run_segment,
        # knn of k+1 neighbours and the sparse graph over it: ~110 bytes per point and link
        # (measured on a 200K cube with the defaults: 365 bytes per point beyond the detection).
        memory_per_point=lambda o: 110.0 * (o.neighbours + 1),  # type: ignore[attr-defined]
        keywords=("point cloud", "segmentation", "region growing"),
        outputs=(
            Output("segments", "Region ids", "One region id per input point, in input order (0 = the largest "
                   "region). By reference: a NumPy int32 .npy of shape (N,).", "npy", files.SEGMENTS_NPY, NPY,
                   schema={"type": "array", "items": {"type": "integer", "minimum": -1}},
                   value=lambda doc: doc["segments"], transmission="value"),
            Output("cloud", "Segmented cloud", "The input cloud with scalar_segment (the region id), "
                   "scalar_label, scalar_saliency and scalar_boundary (binary PLY).", "ply", files.RESULT_PLY, PLY),
            _summary_output("The number of regions and their sizes"),
        ),
    ),
    Process(
        id="featdet-lines",
        title="Feature lines",
        description="Detects the features, then thins them to their ridges and connects them into polylines "
        "by a minimum spanning tree (the paper's Section 5), in the cloud's coordinates: a GeoJSON-like "
        "MultiLineString of 3D positions, or an OBJ of 'l' elements.",
        options=LinesOptions,
        runner=runners.run_lines,
        # The refinement's per-neighbour arrays (offsets, 3x3 products) over the feature points,
        # ~150 bytes per neighbour in a ball of refine_radius, counted for a quarter of the
        # points (features are typically under 15 % of a cloud). Measured on a 200K cube with
        # the defaults: the step stays under the detection's own peak.
        memory_per_point=lambda o: 0.25 * 150.0 * max(math.pi * o.refine_radius**2, 1.0),  # type: ignore[attr-defined]
        keywords=("point cloud", "feature lines", "polylines"),
        outputs=(
            Output("lines", "Polylines (GeoJSON)", "The polylines as a GeoJSON MultiLineString geometry whose "
                   "positions are the cloud's x, y, z. By reference: a GeoJSON Feature (lines.geojson).",
                   "geojson", files.LINES_GEOJSON, GEOJSON,
                   schema={"type": "object", "required": ["type", "coordinates"], "properties": {
                       "type": {"const": "MultiLineString"},
                       "coordinates": {"type": "array", "items": {"type": "array", "items": {
                           "type": "array", "items": {"type": "number"}, "minItems": 3, "maxItems": 3}}}}},
                   value=lambda doc: doc["lines"], transmission="value"),
            Output("obj", "Polylines (OBJ)", "The polylines as a Wavefront OBJ of vertices and 'l' elements.",
                   "obj", files.LINES_OBJ, OBJ, schema={"type": "string"}),
            _summary_output("The number of polylines and their total length"),
        ),
    ),
    Process(
        id="featdet-reconstruct",
        title="Surface reconstruction (iPSR)",
        description="Detects the features, then reconstructs a triangle mesh from them by iterative screened "
        "Poisson reconstruction (iPSR, Hou et al., SIGGRAPH 2022; the paper's Section 5), with no input normals: "
        "by default from the features plus a thinned sample of the other points. The progress moves after every "
        "Poisson solve (one per round of normal updates). A cloud without features, too few points or a "
        "degenerate surface fails the job with the reason. Needs the server's reconstruct extra (PyMeshLab).",
        options=ReconstructParams,
        runner=reconstruct.run_reconstruct,
        # Screened Poisson's octree over the points it is given (service/reconstruct.py: measured peak RSS).
        memory_per_point=reconstruct.bytes_per_point,
        keywords=("point cloud", "surface reconstruction", "screened Poisson", "iPSR", "mesh"),
        step_share=0.85,  # the solves take most of the job
        outputs=(
            Output("mesh", "Mesh (PLY)", "The reconstructed triangle mesh as a binary little-endian PLY "
                   "(float32 x, y, z; int32 vertex_indices).", "ply", reconstruct.MESH_PLY, PLY),
            Output("mesh_obj", "Mesh (OBJ)", "The same mesh as a Wavefront OBJ ('v' and 'f' records).",
                   "obj", reconstruct.MESH_OBJ, OBJ, schema={"type": "string"}),
            LABELS,
            _summary_output("The mesh's vertices, faces and points used, the rounds and why they stopped, "
                            "whether it is watertight"),
        ),
    ),
)}

#: The process of a job that names none (POST /jobs without a 'process' field, older jobs).
DEFAULT_PROCESS = "featdet-detect"

#: ?format= names of GET /jobs/{jobID}/results: every output's file, plus the OGC outputs document.
FORMATS = ("json", "outputs", *sorted({o.format for p in PROCESSES.values() for o in p.outputs} - {"json"}))


# -- inputs ---------------------------------------------------------------------------
def _resolved_schema(model: type[BaseModel]) -> dict[str, dict[str, Any]]:
    """Each field's JSON schema, with its $refs inlined (a process description is standalone)."""
    schema = model.model_json_schema()
    defs = schema.pop("$defs", {})

    def inline(node: Any) -> Any:
        if isinstance(node, dict):
            if "$ref" in node and node["$ref"].startswith("#/$defs/"):
                return inline(defs[node["$ref"].split("/")[-1]])
            return {k: inline(v) for k, v in node.items()}
        if isinstance(node, list):
            return [inline(v) for v in node]
        return node

    return {name: inline(sub) for name, sub in schema.get("properties", {}).items()}


def cloud_input_schema() -> dict[str, Any]:
    return {"oneOf": [
        {"type": "string", "contentEncoding": "base64", "contentMediaType": media}
        for media in CLOUD_MEDIA_TYPES
    ]}


def parameter_inputs(process: Process) -> dict[str, dict[str, Any]]:
    """The inputs besides the cloud: name -> (title, description, JSON schema), from the models."""
    out: dict[str, dict[str, Any]] = {}
    for model in (DetectParams, process.options):
        schemas = _resolved_schema(model)
        for name, f in model.model_fields.items():
            schema = {k: v for k, v in schemas[name].items() if k not in ("title", "description")}
            out[name] = {"title": schemas[name].get("title", name), "description": f.description or "",
                         "schema": schema}
    out["truth"] = {"title": "Truth", "description": TRUTH_DESCRIPTION,
                    "schema": {"type": "string", "minLength": 1}}
    return out


def describe_inputs(process: Process) -> dict[str, Any]:
    """OGC inputs of ``process``: the cloud, then every parameter (schemas from the models)."""
    inputs: dict[str, Any] = {"cloud": {
        "title": "Point cloud",
        "description": "The cloud, inline as a qualified value {\"value\": <base64>, \"mediaType\": ..., "
        "\"encoding\": \"base64\"} (base64 is implied), or by reference {\"href\": ...} when the server "
        "allows the host (FEATDET_FETCH_ALLOW). Media types: " + ", ".join(CLOUD_MEDIA_TYPES) + ".",
        "minOccurs": 1, "maxOccurs": 1,
        "schema": cloud_input_schema(),
    }}
    for name, item in parameter_inputs(process).items():
        inputs[name] = {**item, "minOccurs": 0, "maxOccurs": 1}
    return inputs


def describe_outputs(process: Process) -> dict[str, Any]:
    out = {}
    for o in process.outputs:
        schema = dict(o.schema)
        if "contentMediaType" not in schema and o.value is None:
            schema["contentMediaType"] = o.media_type
        out[o.id] = {"title": o.title, "description": o.description, "schema": schema}
    return out


def split_inputs(process: Process, values: dict[str, Any], where: str = "inputs"
                 ) -> tuple[dict[str, Any], str | None, dict[str, Any]]:
    """Parameter inputs -> (detection parameters, truth, the process's options), validated.

    Raises :class:`ParameterError` naming the offending input (its ``parameter``).
    """
    from featdet.params import parse_params

    params: dict[str, Any] = {}
    options: dict[str, Any] = {}
    truth = None
    known = {"truth", *DetectParams.model_fields, *process.options.model_fields}
    for name, value in values.items():
        if name not in known:
            raise ParameterError(f"Unknown parameter {name!r} for process {process.id}. Allowed parameters: "
                                 f"{', '.join(sorted(known))}.", name)
        if name == "truth":
            if value is not None and (not isinstance(value, str) or not value.strip()):
                raise ParameterError("The 'truth' parameter must be the name of a vertex property or "
                                     f"'color'. Got {value!r} instead.", "truth")
            truth = value
        elif name in DetectParams.model_fields:
            params[name] = value
        else:
            options[name] = value
    parse_params(params)
    parse_options(process, options)
    return params, truth, options


def parse_options(process: Process, options: dict[str, Any]) -> BaseModel:
    """The process's options, validated with the detection parameters' one message template."""
    return validate_model(process.options, options)


def result_file(process: Process, result_dir: Path, fmt: str) -> Path | None:
    o = process.by_format(fmt)
    return None if o is None else result_dir / o.file


def extra_per_point(process_id: str, options: dict[str, Any] | None) -> float:
    """Bytes per point the process's own step needs beyond the detection (for the memory estimate)."""
    process = PROCESSES[process_id]
    return float(process.memory_per_point(parse_options(process, options or {})))

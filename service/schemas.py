"""Request and response models of the API (they are also its OpenAPI documentation).

Shapes follow OGC API - Processes - Part 1: Core (statusInfo, jobList, links);
every field carries a description and an example.
"""

from __future__ import annotations

from datetime import datetime
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, RootModel, create_model

from featdet.params import DetectParams

from .store import JobStatus

PROCESS_ID = "featdet-detect"
REL_RESULTS = "http://www.opengis.net/def/rel/ogc/1.0/results"
EXAMPLE_ID = "0f4c2a8e-6a53-4cf6-9f8e-2b1d8f1e6c3a"
EXAMPLE_TIME = "2025-01-31T12:00:00.250000Z"

TRUTH_DESCRIPTION = (
    "Ground truth to score the result against: the name of a vertex property of the "
    "upload (nonzero = feature), or 'color' for PCEDNet-style colours (non-white = "
    "feature). Omit it for no metrics."
)


class Link(BaseModel):
    """A link to a related resource."""

    href: str = Field(description="Target URL (relative to the server root).", examples=[f"/jobs/{EXAMPLE_ID}"])
    rel: str = Field(description="Relation of the target to this resource.", examples=["self"])
    type: str = Field(description="Media type of the target.", examples=["application/json"])
    title: str = Field(description="Human-readable label of the link.", examples=["This job's status"])


class StatusInfo(BaseModel):
    """The status of a job (OGC API - Processes statusInfo)."""

    type: Literal["process"] = Field(
        "process", description="Kind of job; always 'process'.", examples=["process"]
    )
    processID: str = Field(
        PROCESS_ID, description="The process the job runs (GET /processes lists them).", examples=[PROCESS_ID]
    )
    jobID: str = Field(description="Unguessable job identifier.", examples=[EXAMPLE_ID])
    status: JobStatus = Field(
        description="accepted (queued), running, successful, failed or dismissed (cancelled "
        "or removed by DELETE).",
        examples=["running"],
    )
    message: str = Field(
        description="What the job is doing, or why it failed.",
        examples=["Detecting features (normals done)."],
    )
    progress: int = Field(
        ge=0, le=100, description="Percent done, advancing through the stages.", examples=[42]
    )
    created: datetime = Field(description="When the job was accepted (RFC 3339, UTC).", examples=[EXAMPLE_TIME])
    started: datetime | None = Field(
        description="When a worker started it (RFC 3339, UTC); null while queued.", examples=[EXAMPLE_TIME]
    )
    finished: datetime | None = Field(
        description="When it reached a final status (RFC 3339, UTC); null until then.",
        examples=[EXAMPLE_TIME],
    )
    updated: datetime = Field(description="Last change of this status (RFC 3339, UTC).", examples=[EXAMPLE_TIME])
    worker: str | None = Field(
        None,
        description="The worker running the job, or the last one that ran it: `local pid <N>` in the "
        "local pool, a Dask worker's name and address on a cluster; null while queued.",
        examples=["w1 (tcp://10.0.0.7:40123)"],
    )
    cluster: str | None = Field(
        None,
        description="The Dask scheduler of the cluster whose worker runs (or ran) the job; null in "
        "the local pool.",
        examples=["tcp://10.0.0.5:8786"],
    )
    links: list[Link] = Field(
        description="'self' (this status) and the results in JSON, PLY and NPY "
        f"(rel {REL_RESULTS}; 404 result-not-ready until the job is successful).",
        examples=[[{"href": f"/jobs/{EXAMPLE_ID}", "rel": "self", "type": "application/json",
                    "title": "This job's status"}]],
    )


class JobList(BaseModel):
    """One page of jobs, newest first."""

    jobs: list[StatusInfo] = Field(description="The jobs on this page.", examples=[[]])
    numberMatched: int = Field(description="Jobs matching the filter, on all pages.", examples=[1])
    links: list[Link] = Field(
        description="'self', and 'next' / 'prev' pages when there are any.",
        examples=[[{"href": "/jobs?limit=50&offset=0", "rel": "self", "type": "application/json",
                    "title": "This page"}]],
    )


class JobParameters(DetectParams):
    """The ``params`` form field of POST /jobs: detection parameters plus ``truth``.

    Every key is optional; unknown keys and out-of-range values are rejected (422)."""

    model_config = ConfigDict(title="JobParameters")

    truth: str | None = Field(None, description=TRUTH_DESCRIPTION, examples=["label"])


# Fields the core adds when resolving parameters for a cloud; built from
# featdet.params.ResolvedParams so the documented results follow the core.
_RESOLVED_TEXT: dict[str, tuple[str, object]] = {
    "spacing": ("Mean point spacing r̄ of the cloud.", 0.0455),
    "radius_abs": ("Neighbourhood radius as a length.", 0.273),
    "mu_p_abs": ("mu_p as a length.", 0.0227),
    "min_saliency_abs": ("min_saliency as a length.", 0.000455),
    "noise_abs": ("Estimated noise of the cloud, as a length.", 0.0),
    "alpha_used": ("Share of feature points aimed at: alpha, or the one chosen with alpha_mode='auto', as "
                   "the label rules before the ridge band leave it (crease rules, face_edges; not thinned).",
                   0.08),
    "saliency_threshold_abs": ("Saliency cut chosen with alpha_mode='auto' (a length), else null.", None),
}


def _resolved_model() -> type[BaseModel]:
    import dataclasses
    import typing

    from featdet.params import ResolvedParams

    hints = typing.get_type_hints(ResolvedParams)
    extra: dict[str, typing.Any] = {}
    for f in dataclasses.fields(ResolvedParams):
        if f.name in DetectParams.model_fields:
            continue
        text, example = _RESOLVED_TEXT.get(f.name, (f"{f.name}, as resolved for this cloud.", None))
        extra[f.name] = (hints[f.name], Field(description=text, examples=[example]))
    extra["truth"] = (str | None, Field(None, description=TRUTH_DESCRIPTION, examples=["label"]))
    return create_model(
        "ResolvedParameters",
        __base__=DetectParams,
        __doc__="The parameters a job ran with: every detection parameter, lengths made absolute.",
        **extra,
    )


ResolvedParameters = _resolved_model()


class Counts(BaseModel):
    """How many points got each label."""

    points: int = Field(description="Points in the input.", examples=[2904])
    feature: int = Field(description="Points labelled 1 (feature).", examples=[232])
    boundary: int = Field(description="Points labelled 2 (boundary).", examples=[0])
    non_feature: int = Field(description="Points labelled 0 (non-feature).", examples=[2672])
    feature_or_boundary: int = Field(description="Points labelled 1 or 2.", examples=[232])


class Metrics(BaseModel):
    """Scores of the detected features (labels 1 and 2) against the ground truth."""

    tp: int = Field(description="True positives.", examples=[220])
    fp: int = Field(description="False positives.", examples=[12])
    tn: int = Field(description="True negatives.", examples=[2400])
    fn: int = Field(description="False negatives.", examples=[272])
    precision: float = Field(description="Pre = tp / (tp + fp); 0 when undefined.", examples=[0.948])
    recall: float = Field(description="Rec = tp / (tp + fn); 0 when undefined.", examples=[0.447])
    iou: float = Field(description="IoU = tp / (tp + fp + fn); 0 when undefined.", examples=[0.436])
    f1: float = Field(description="F1 score; 0 when undefined.", examples=[0.608])
    mcc: float = Field(description="Matthews correlation coefficient; 0 when undefined.", examples=[0.62])


class Diagnostics(BaseModel):
    """How sure the result is, for a user without ground truth (featdet.diagnostics)."""

    noise_spacings: float | None = Field(
        description="Estimated noise, in spacings (0 = none found; null = not estimated, as with "
        "the paper preset, whose levers do not use it).", examples=[0.0])
    noise_abs: float | None = Field(description="Estimated noise, as a length (null = not estimated).",
                                    examples=[0.0])
    spacing: float = Field(description="The spacing unit used, as a length.", examples=[0.0455])
    spacing_variation: float | None = Field(
        description="90th over 10th percentile of the local point spacing: 1 = even sampling, "
        "1.3-1.5 = random sampling, more = density changing across the cloud; null when not measured.",
        examples=[1.2])
    thin_wall_share: float | None = Field(
        description="Share of points whose neighbourhood holds both faces of a thin wall "
        "(null with walls='off').", examples=[0.0])
    labelled_share: float = Field(description="Share of points labelled feature or boundary.", examples=[0.08])
    denoising: Literal["normal_filter", "clip", "slabs"] | None = Field(
        None, description="How the noisy cloud was denoised: 'normal_filter' (the bilateral normal filter ran "
        "and the filtered cloud was detected), 'clip' (the noise-clipped projection: asked for, or the normal "
        "filter declined because the normals scatter more than sin 15 deg, as on thin walls; accuracy is then "
        "lower), 'slabs' (the filter declined and declined_walls='slabs' moved the points onto the surfaces of "
        "whole regions, a thin wall's two faces apart); null = nothing denoised (no noise found, or denoise 0).", examples=["normal_filter"])
    filtered_noise_spacings: float | None = Field(
        None, description="Estimated noise of the filtered cloud, in spacings (0 = it reads clean and the "
        "noise-free path decided); null when the normal filter did not run.", examples=[0.0])
    normal_scatter: float | None = Field(
        None, description="The normal filter's gate value: the median difference of neighbouring PCA normals "
        "(the filter runs iff it is at most sin 15 deg = 0.26); null when the filter was not tried.",
        examples=[0.17])
    tangential_noise_spacings: float | None = Field(
        None, description="With face_edges on a cloud the normal filter ran on (or, with declined_lines, "
        "one it declined: the slabs' surfaces): the noise measured in the fitted faces' planes, in spacings "
        "(at most the noise along their normals; about 0 for noise along the normal only, about the normal "
        "noise for isotropic noise or a randomly sampled cloud); null when not measured.", examples=[0.4])
    warnings: list[str] = Field(
        description="Plain-words warnings when the cloud is outside what the defaults handle "
        "(implausible labelled share, noise near the spacing, very uneven density); empty when none.",
        examples=[[]])


class Results(BaseModel):
    """The results of a successful job (GET /jobs/{jobID}/results, JSON)."""

    jobID: str = Field(description="The job these are the results of.", examples=[EXAMPLE_ID])
    labels: list[int] = Field(
        description="One label per input point, in input order: 0 non-feature, 1 feature, 2 boundary.",
        examples=[[0, 0, 1, 1, 0, 2]],
    )
    counts: Counts = Field(description="Number of points with each label.")
    metrics: Metrics | None = Field(
        description="Scores against the ground truth named by 'truth'; null without one."
    )
    parameters: ResolvedParameters = Field(  # type: ignore[valid-type]
        description="The parameters as resolved for this cloud."
    )
    diagnostics: Diagnostics = Field(description="How sure the result is: noise, sampling, warnings.")
    timings: dict[str, float] = Field(
        description="Seconds spent per stage ('read', the detection stages, 'write', 'total').",
        examples=[{"read": 0.004, "normals": 0.12, "total": 0.9}],
    )


class Health(BaseModel):
    """Liveness: the HTTP server answers."""

    status: Literal["ok"] = Field(description="Always 'ok' when the server answers.", examples=["ok"])


class Readiness(BaseModel):
    """Readiness: the job store and the worker pool can take jobs."""

    status: Literal["ready"] = Field(description="'ready' (otherwise the answer is a 503 problem).", examples=["ready"])
    workers: int = Field(description="Configured worker processes.", examples=[2])
    live_workers: int = Field(description="Worker processes ready to take a job.", examples=[2])
    running: int = Field(description="Jobs handed to a worker.", examples=[1])
    queued: int = Field(description="Jobs waiting for a worker.", examples=[0])
    max_queue: int = Field(description="Jobs that may wait before POST /jobs answers 429.", examples=[32])
    executor: Literal["local", "dask"] = Field(
        "local", description="Where jobs run: the local process pool or a Dask cluster.", examples=["local"])
    cluster: str | None = Field(
        None, description="The Dask scheduler's address (executor 'dask'); null for the local pool.",
        examples=[None])
    worker_names: list[str] = Field(
        default_factory=list,
        description="The live workers: `local pid <N>`, or each Dask worker's name and address.",
        examples=[["local pid 4242", "local pid 4243"]],
    )


class Landing(BaseModel):
    """The API's landing page."""

    title: str = Field(description="Name of the service.", examples=["featdet"])
    description: str = Field(description="What it does.", examples=["Feature detection on point clouds."])
    version: str = Field(description="Version of featdet serving it.", examples=["0.1.0"])
    links: list[Link] = Field(
        description="The API description, the jobs, a sample cloud and the health checks.",
        examples=[[{"href": "/openapi.json", "rel": "service-desc",
                    "type": "application/vnd.oai.openapi+json;version=3.1", "title": "OpenAPI"}]],
    )


class Outputs(RootModel[dict[str, Any]]):
    """The OGC API - Processes outputs document of a job: each output id (of the process
    description) -> its value: a plain value (e.g. the labels as an array), a qualified
    value ``{"value": ..., "mediaType": ...}`` (objects; files as base64 with
    ``"encoding": "base64"``), or a link ``{"href": ..., "type": ...}`` (by reference)."""

    model_config = ConfigDict(json_schema_extra={"examples": [{
        "labels": [0, 1, 1, 0],
        "summary": {"value": {"counts": {"points": 4}}, "mediaType": "application/json"},
        "cloud": {"href": f"/jobs/{EXAMPLE_ID}/results?format=ply", "type": "application/x-ply",
                  "rel": REL_RESULTS, "title": "Labelled cloud"}}]})


# -- OGC API - Processes: discovery and execution -------------------------------------
class Conformance(BaseModel):
    """The conformance classes this server implements."""

    conformsTo: list[str] = Field(description="Conformance class URIs.",
                                  examples=[["http://www.opengis.net/spec/ogcapi-processes-1/1.0/conf/core"]])


class ProcessSummary(BaseModel):
    """A process, as listed by GET /processes."""

    model_config = ConfigDict(extra="allow")

    id: str = Field(description="The process identifier.", examples=[PROCESS_ID])
    title: str = Field(description="Name of the process.", examples=["Feature detection"])
    description: str = Field(description="What it does.", examples=["Labels every point of a cloud."])
    version: str = Field(description="Version of the process.", examples=["0.1.0"])
    keywords: list[str] = Field(description="Keywords.", examples=[["point cloud"]])
    jobControlOptions: list[Literal["sync-execute", "async-execute", "dismiss"]] = Field(
        description="How it can be executed: synchronously (small clouds, no Prefer header), "
        "asynchronously (Prefer: respond-async), and dismissed.",
        examples=[["async-execute", "sync-execute", "dismiss"]])
    outputTransmission: list[Literal["value", "reference"]] = Field(
        description="How outputs can be sent: inline (value) or as links (reference).",
        examples=[["value", "reference"]])
    links: list[Link] = Field(description="'self': the process description; its execution endpoint.",
                              examples=[[{"href": f"/processes/{PROCESS_ID}", "rel": "self",
                                          "type": "application/json", "title": "Process description"}]])


class ProcessList(BaseModel):
    """The processes this server runs."""

    processes: list[ProcessSummary] = Field(description="Every process.", examples=[[]])
    links: list[Link] = Field(description="'self'.", examples=[[{"href": "/processes", "rel": "self",
                                                                    "type": "application/json",
                                                                    "title": "Processes"}]])


class ProcessDescription(ProcessSummary):
    """A process's full description: its inputs and outputs with their JSON schemas."""

    inputs: dict[str, Any] = Field(description="Input id -> title, description, minOccurs, maxOccurs and "
                                   "JSON schema ('cloud' is the point cloud; the others are parameters).",
                                   examples=[{"alpha": {"title": "Alpha", "schema": {"type": "number"}}}])
    outputs: dict[str, Any] = Field(description="Output id -> title, description and JSON schema.",
                                    examples=[{"labels": {"title": "Labels", "schema": {"type": "array"}}}])


class ExecuteRequest(BaseModel):
    """An OGC API - Processes execute request (JSON)."""

    model_config = ConfigDict(extra="forbid")

    inputs: dict[str, Any] = Field(
        description="'cloud' (required): {\"value\": <base64>, \"mediaType\": \"application/x-ply\", "
        "\"encoding\": \"base64\"} or, where the server allows the host, {\"href\": <URL>}; every other "
        "input (the process's parameters, see its description) as a plain value or {\"value\": ...}.",
        examples=[{"cloud": {"value": "cGx5CmZvcm1hdCBiaW5hcnlfbGl0dGxlX2VuZGlhbiAxLjAK",
                             "mediaType": "application/x-ply", "encoding": "base64"}, "truth": "label"}])
    outputs: dict[str, Any] | None = Field(
        None, description="Optional: the outputs wanted (id -> {\"transmissionMode\": \"value\" | "
        "\"reference\"}); all outputs, each in its default mode, when absent.",
        examples=[{"labels": {"transmissionMode": "value"}}])
    response: Literal["document"] = Field(
        "document", description="Only 'document' (the outputs document) is supported.", examples=["document"])
    subscriber: dict[str, Any] | None = Field(None, description="Not supported: ignored.", examples=[None])

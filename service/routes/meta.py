"""The landing page and the bundled sample cloud."""

from __future__ import annotations

from importlib import resources

from fastapi import APIRouter
from fastapi.responses import FileResponse

from .. import __version__
from ..problems import BASE, ProblemError, problem_responses
from ..schemas import Landing, Link

router = APIRouter(tags=["meta"])

PLY_TYPE = "application/x-ply"


def sample_path():
    """Path of the bundled sample: a cube surface whose 'label' property marks its edges."""
    return resources.files("featdet") / "data" / "sample.ply"


OGC_REL = "http://www.opengis.net/def/rel/ogc/1.0/"
JSON = "application/json"


def landing_document(root: str = "") -> Landing:
    """The JSON landing page, for a server mounted at ``root``: what this service is, with
    links to its API description, the OGC conformance classes, processes and jobs, the
    sample and the checks. ``GET /`` (routes/web.py) answers it to API clients, the web
    app to browsers."""
    return Landing(
        title="featdet",
        description="Feature detection on point clouds (Robust and Accurate Feature Detection "
        "on Point Clouds, CAD 2023), as OGC API - Processes: detection, segmentation and "
        "feature lines. POST a cloud to /jobs or an execute request to "
        "/processes/{processID}/execution, poll the job, fetch its results.",
        version=__version__,
        links=[
            Link(href=f"{root}/", rel="self", type=JSON, title="This document"),
            Link(href=f"{root}/openapi.json", rel="service-desc",
                 type="application/vnd.oai.openapi+json;version=3.1", title="OpenAPI description"),
            Link(href=f"{root}/docs", rel="service-doc", type="text/html", title="Interactive API documentation"),
            Link(href=f"{root}/conformance", rel="http://www.opengis.net/def/rel/ogc/1.0/conformance",
                 type=JSON, title="Conformance classes"),
            Link(href=f"{root}/processes", rel=OGC_REL + "processes", type=JSON, title="Processes"),
            Link(href=f"{root}/jobs", rel=OGC_REL + "job-list", type=JSON, title="Jobs"),
            Link(href=f"{root}/samples/cube.ply", rel="enclosure", type=PLY_TYPE,
                 title="Sample cloud (cube, ground truth in 'label')"),
            Link(href=f"{root}/health", rel="status", type=JSON, title="Liveness"),
            Link(href=f"{root}/ready", rel="status", type=JSON, title="Readiness"),
        ],
    )


@router.get(
    "/samples/cube.ply",
    summary="Download the sample cloud",
    response_class=FileResponse,
    responses={
        200: {"description": "A cube surface of 2904 points (binary PLY) whose vertex property "
              "'label' is 1 on the points along its edges: submit it with "
              "params={\"truth\": \"label\"} to get metrics.",
              "content": {PLY_TYPE: {"schema": {"type": "string", "format": "binary",
                                               "description": "Binary little-endian PLY."}}}},
        **problem_responses(404),
    },
)
def sample() -> FileResponse:
    """The bundled sample cloud, to try the service with."""
    path = sample_path()
    if not path.is_file():
        raise ProblemError(404, BASE + "not-found", "The sample cloud is not installed with this package.")
    return FileResponse(str(path), media_type=PLY_TYPE, filename="cube.ply")

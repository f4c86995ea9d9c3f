"""The web app at ``/`` for browsers, and Swagger UI at ``/docs``, from packaged assets.

``GET /`` negotiates: a browser (``Accept`` preferring ``text/html``) or ``?f=html`` gets
the single-page app in ``service/web/``; everything else, ``?f=json`` included, gets the
JSON landing document that :func:`service.routes.meta.landing_document` builds. Every script,
style sheet and icon the pages use is served from ``/web/`` (``service/web/``, package
data), so both work without any other host: the app's page also says so to the browser
with a Content-Security-Policy allowing only its own origin.
"""

from __future__ import annotations

import base64
import hashlib
import html
import json
from functools import lru_cache
from importlib import resources
from pathlib import Path
from typing import Annotated, Any, Literal

from fastapi import APIRouter, Query, Request
from fastapi.openapi.docs import get_swagger_ui_html
from fastapi.responses import HTMLResponse, JSONResponse, Response
from fastapi.staticfiles import StaticFiles

from .. import __version__
from ..problems import problem_responses
from ..schemas import Landing
from . import meta

router = APIRouter()

#: URL prefix of the packaged assets.
ASSETS = "/web"
HTML, JSON = "text/html", "application/json"


def web_dir() -> Path:
    """The packaged assets: ``service/web/`` (a real directory, in a wheel too)."""
    return Path(str(resources.files("service") / "web"))


def static_files() -> StaticFiles:
    """The ASGI app serving :func:`web_dir` (mounted at :data:`ASSETS`)."""
    return StaticFiles(directory=web_dir())


# -- content negotiation ----------------------------------------------------------
def _accept_quality(accept: str, media_type: str) -> float:
    """Quality the ``Accept`` header gives ``media_type``: that of its most specific
    matching range (``type/sub`` over ``type/*`` over ``*/*``), 0 if none matches."""
    kind = media_type.split("/", 1)[0]
    best_rank, best_q = -1, 0.0
    for item in accept.split(","):
        parts = [p.strip() for p in item.split(";")]
        rng = parts[0].lower()
        q = 1.0
        for p in parts[1:]:
            if p.lower().startswith("q="):
                try:
                    q = min(1.0, max(0.0, float(p[2:])))
                except ValueError:
                    q = 0.0
        rank = 2 if rng == media_type else 1 if rng == f"{kind}/*" else 0 if rng == "*/*" else -1
        if rank > best_rank:
            best_rank, best_q = rank, q
    return best_q if best_rank >= 0 else 0.0


def wants_html(request: Request, f: str | None) -> bool:
    """True when the client asked for the web page: ``f=html``, or an ``Accept`` header
    that rates ``text/html`` above ``application/json`` (a browser's does; ``*/*``, as
    curl and HTTP libraries send, rates them equal and gets JSON)."""
    if f is not None:
        return f == "html"
    accept = request.headers.get("accept", "")
    return _accept_quality(accept, HTML) > _accept_quality(accept, JSON)


# -- the page ---------------------------------------------------------------------
@lru_cache(maxsize=1)
def _template() -> str:
    return (web_dir() / "index.html").read_text(encoding="utf-8")


def _presets() -> dict[str, dict[str, Any]]:
    """The values each preset fills in, for the form to show as its defaults."""
    try:
        from featdet.params import PRESETS
    except ImportError:  # the form then shows the schema's defaults
        return {}
    return {name: dict(values) for name, values in PRESETS.items()}


def _script_json(value: Any) -> str:
    """JSON safe inside a <script> element (no ``</script>``, no HTML comment)."""
    return json.dumps(value, separators=(",", ":")).replace("<", "\\u003c").replace(">", "\\u003e") \
        .replace("&", "\\u0026")


def app_page(request: Request, extensions: tuple[str, ...]) -> HTMLResponse:
    """The web app's HTML, its configuration inlined, with a same-origin-only CSP."""
    root = request.scope.get("root_path", "")
    assets = f"{root}{ASSETS}"
    config = {"root": root, "assets": assets, "version": __version__,
              "extensions": list(extensions), "presets": _presets()}
    # OrbitControls imports the bare name 'three': the import map resolves it.
    importmap = _script_json({"imports": {"three": f"{assets}/vendor/three/three.module.js"}})
    importmap_hash = base64.b64encode(hashlib.sha256(importmap.encode()).digest()).decode()
    page = (_template()
            .replace("{{assets}}", html.escape(assets))
            .replace("{{root}}", html.escape(root))
            .replace("{{version}}", html.escape(__version__))
            .replace("{{accept}}", html.escape(",".join("." + e for e in extensions)))
            .replace("{{importmap}}", importmap)
            .replace("{{config}}", _script_json(config)))
    csp = ("default-src 'none'; "
           f"script-src 'self' 'sha256-{importmap_hash}'; "
           "style-src 'self'; img-src 'self' data: blob:; connect-src 'self'; "
           "font-src 'self'; manifest-src 'self'; base-uri 'none'; form-action 'none'; "
           "frame-ancestors 'none'")
    return HTMLResponse(page, headers={"Vary": "Accept", "Content-Security-Policy": csp,
                                       "Cache-Control": "no-cache"})


@router.get(
    "/",
    summary="Landing page",
    operation_id="getLandingPage",
    tags=["meta"],
    response_model=Landing,
    responses={200: {
        "description": "JSON: what this service is, with links to its API description, jobs, "
        "sample and checks. HTML (a browser's Accept, or f=html): the web app to upload a cloud, "
        "follow its job and look at the labelled cloud in 3D.",
        "content": {HTML: {"schema": {"type": "string"}}},
    }, **problem_responses(422)},
)
def landing(
    request: Request,
    f: Annotated[Literal["json", "html"] | None, Query(
        description="Answer format, overriding the Accept header: 'json' (the landing "
        "document) or 'html' (the web app). Default: HTML when Accept prefers text/html, "
        "else JSON.", examples=["json"])] = None,
) -> Response:
    """The landing page: JSON for API clients (links to the API description, jobs, sample
    and checks); the web app for browsers."""
    if wants_html(request, f):
        state = getattr(request.app.state, "service", None)  # None while starting or stopping
        return app_page(request, state.extensions if state is not None else ())
    doc = meta.landing_document(request.scope.get("root_path", ""))
    return JSONResponse(doc.model_dump(mode="json"), headers={"Vary": "Accept"})


# -- Swagger UI -------------------------------------------------------------------
@router.get("/docs", include_in_schema=False)
def swagger_ui(request: Request) -> HTMLResponse:
    """Swagger UI on /openapi.json, from the vendored swagger-ui-dist."""
    root = request.scope.get("root_path", "")
    vendor = f"{root}{ASSETS}/vendor/swagger-ui"
    return get_swagger_ui_html(
        openapi_url=f"{root}/openapi.json",
        title="featdet - API documentation",
        swagger_js_url=f"{vendor}/swagger-ui-bundle.js",
        swagger_css_url=f"{vendor}/swagger-ui.css",
        swagger_favicon_url=f"{root}{ASSETS}/favicon.svg",
        # No validator badge: it would send the document's URL to another host.
        swagger_ui_parameters={"validatorUrl": None},
    )

"""The web app at ``/`` and Swagger UI at ``/docs``: negotiation, packaged assets, and the
whole flow in a real browser (Debian's Chromium driven by Playwright) against a real server.

The browser tests need ``/usr/bin/chromium`` (``apt-get install chromium``; ``.ci/run``
installs it) and the ``playwright`` package (the ``test`` extra; its own browser
downloads are never used). Without them they skip, except in CI (``CI=true``), where
they fail.
"""

from __future__ import annotations

import base64
import hashlib
import json
import os
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any
from urllib.parse import urlsplit

import httpx
import numpy as np
import pytest
from svc_helpers import SAMPLE, SAMPLE_POINTS, SLOW, Server, submit, wait_for

from service.routes.web import _accept_quality, web_dir

CHROMIUM = os.environ.get("FEATDET_CHROMIUM", "/usr/bin/chromium")
# Headless, software WebGL (SwiftShader: no GPU here), and none of Chromium's own
# background traffic (updates, sync, safe browsing), so every request is the page's.
CHROMIUM_ARGS = [
    "--no-sandbox", "--disable-gpu", "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
    "--disable-background-networking", "--disable-component-update", "--disable-sync",
    "--disable-default-apps", "--disable-extensions", "--no-first-run", "--no-default-browser-check",
    "--metrics-recording-only", "--disable-features=Translate,OptimizationHints,MediaRouter",
]
BROWSER_ACCEPT = "text/html,application/xhtml+xml,application/xml;q=0.9,image/avif,image/webp,*/*;q=0.8"


# -- without a browser -------------------------------------------------------------
@pytest.mark.parametrize(("accept", "html"), [
    (BROWSER_ACCEPT, True),
    ("text/html", True),
    ("*/*", False),
    ("", False),
    ("application/json", False),
    ("application/json, text/html;q=0.5", False),
    ("text/*;q=0.9, application/json;q=0.2", True),
    ("text/html;q=0", False),
])
def test_accept_negotiation(accept, html):
    assert (_accept_quality(accept, "text/html") > _accept_quality(accept, "application/json")) is html


def test_root_negotiates_html_and_json(client):
    page = client.get("/", headers={"Accept": BROWSER_ACCEPT})
    assert page.status_code == 200 and page.headers["content-type"].startswith("text/html")
    assert page.headers["vary"] == "Accept"
    assert 'id="cloud-file"' in page.text and 'id="run"' in page.text and 'id="viewer"' in page.text
    csp = page.headers["content-security-policy"]
    assert "default-src 'none'" in csp and "connect-src 'self'" in csp
    # The file input accepts every format the service reads.
    accept = page.text.split('id="cloud-file"', 1)[1].split('accept="', 1)[1].split('"', 1)[0]
    assert sorted(accept.split(",")) == sorted("." + e for e in ("ply", "xyz", "txt", "csv", "npy", "npz", "las", "laz"))
    for headers, query in (({}, {}), ({"Accept": "application/json"}, {}),
                           ({"Accept": BROWSER_ACCEPT}, {"f": "json"})):
        r = client.get("/", headers=headers, params=query)
        assert r.status_code == 200 and r.headers["content-type"] == "application/json", (headers, query)
        assert r.json()["title"] == "featdet" and r.headers["vary"] == "Accept"
    assert client.get("/", params={"f": "html"}).headers["content-type"].startswith("text/html")
    bad = client.get("/", params={"f": "xml"})
    assert bad.status_code == 422 and bad.headers["content-type"].startswith("application/problem+json")


def test_assets_are_served_from_the_package(client):
    page = client.get("/", params={"f": "html"}).text
    for path in ("/web/app.js", "/web/form.js", "/web/ply.js", "/web/viewer.js", "/web/app.css",
                 "/web/favicon.svg", "/web/vendor/three/three.module.js", "/web/vendor/three/three.core.js",
                 "/web/vendor/three/OrbitControls.js", "/web/vendor/swagger-ui/swagger-ui-bundle.js",
                 "/web/vendor/swagger-ui/swagger-ui.css"):
        r = client.get(path)
        assert r.status_code == 200 and r.content, path
    assert "/web/app.js" in page and "/web/app.css" in page
    missing = client.get("/web/nothing.js")
    assert missing.status_code == 404 and missing.headers["content-type"].startswith("application/problem+json")
    assert client.get("/web/../service/app.py").status_code == 404


def test_vendored_files_match_their_manifest():
    """Every vendored file is the one tools/vendor_web.sh took from npm (sha256), each
    package with its licence."""
    vendor = web_dir() / "vendor"
    manifest = json.loads((vendor / "MANIFEST.json").read_text())
    shipped = {str(p.relative_to(vendor)) for p in vendor.rglob("*") if p.is_file() and p.name != "MANIFEST.json"}
    assert shipped == set(manifest["files"])
    for name, digest in manifest["files"].items():
        assert hashlib.sha256((vendor / name).read_bytes()).hexdigest() == digest, name
    assert {"three/LICENSE", "swagger-ui/LICENSE"} <= shipped
    assert manifest["packages"]["three"]["version"] and manifest["packages"]["swagger-ui-dist"]["version"]


def test_own_assets_name_no_other_host():
    """The app's own files load nothing from another host (vendored files are checked in
    the browser: what they request is recorded there)."""
    identifiers = ("http://www.w3.org/2000/svg", "http://www.opengis.net/def/rel/")  # names, not URLs
    for path in web_dir().glob("*.*"):
        text = path.read_text(encoding="utf-8")
        for name in identifiers:
            text = text.replace(name, "")
        for scheme in ("http://", "https://", "//cdn", "fonts.googleapis"):
            assert scheme not in text, (path.name, scheme)


def test_docs_use_packaged_swagger_ui(client):
    r = client.get("/docs")
    assert r.status_code == 200 and r.headers["content-type"].startswith("text/html")
    assert "/web/vendor/swagger-ui/swagger-ui-bundle.js" in r.text and "/openapi.json" in r.text
    assert "cdn." not in r.text and "https://" not in r.text
    assert client.get("/redoc").status_code == 404  # ReDoc would need a CDN bundle and web fonts


# -- in a real browser -------------------------------------------------------------
@pytest.fixture(scope="module")
def chromium():
    """A headless Chromium (Debian's), or a skip (a failure in CI) saying what is missing."""
    reason = None
    try:
        from playwright.sync_api import sync_playwright
    except ImportError:
        reason = "playwright is not installed (pip install '.[test]')"
    if reason is None and not os.access(CHROMIUM, os.X_OK):
        reason = f"no Chromium at {CHROMIUM} (apt-get install chromium; .ci/run installs it)"
    if reason is not None:
        if os.environ.get("CI", "").lower() == "true":
            pytest.fail(f"the browser tests must run in CI: {reason}")
        pytest.skip(reason)
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, headless=True, args=CHROMIUM_ARGS)
        yield browser
        browser.close()


@contextmanager
def browsing(chromium, origin: str, **context_options) -> Iterator[tuple[Any, "PageLog"]]:
    """A page of a fresh browser context, with its :class:`PageLog`; the context closed after."""
    context = chromium.new_context(**context_options)
    try:
        page = context.new_page()
        yield page, PageLog(page, origin)
    finally:
        context.close()


class PageLog:
    """Every request a page makes, those to other origins aborted, and its console errors."""

    def __init__(self, page, origin: str) -> None:
        self.origin = origin
        self.requests: list[str] = []
        self.posts: list[str] = []
        self.foreign: list[str] = []
        self.errors: list[str] = []
        page.on("console", lambda msg: msg.type == "error" and self.errors.append(f"console: {msg.text}"))
        page.on("pageerror", lambda exc: self.errors.append(f"page error: {exc}"))
        # net::ERR_ABORTED is the browser cancelling a fetch still in flight when the page
        # navigates away (a reload mid-poll): not a failed request.
        page.on("requestfailed", lambda req: req.url.startswith(origin) and req.failure != "net::ERR_ABORTED"
                and self.errors.append(f"request failed: {req.url} {req.failure}"))
        page.route("**/*", self._route)

    def _route(self, route) -> None:
        url = route.request.url
        self.requests.append(url)
        if route.request.method == "POST":
            self.posts.append(url)
        parts = urlsplit(url)
        if parts.scheme in ("data", "blob") or f"{parts.scheme}://{parts.netloc}" == self.origin:
            route.continue_()
        else:  # never let it out; the test fails on it
            self.foreign.append(url)
            route.abort()

    def check(self) -> None:
        assert not self.foreign, f"requests leaving {self.origin}: {self.foreign}"
        assert not self.errors, "\n".join(self.errors)


# Decodes a screenshot (PNG bytes, base64) in the page and counts feature red, boundary
# blue and non-feature grey pixels (any shading). No request: the bytes are passed in.
COUNT_COLOURS = """async (b64) => {
  const bytes = Uint8Array.from(atob(b64), (c) => c.charCodeAt(0));
  const bitmap = await createImageBitmap(new Blob([bytes], {type: "image/png"}));
  const canvas = new OffscreenCanvas(bitmap.width, bitmap.height);
  const ctx = canvas.getContext("2d");
  ctx.drawImage(bitmap, 0, 0);
  const px = ctx.getImageData(0, 0, bitmap.width, bitmap.height).data;
  const n = {red: 0, blue: 0, grey: 0, pixels: px.length / 4};
  for (let i = 0; i < px.length; i += 4) {
    const r = px[i], g = px[i + 1], b = px[i + 2];
    if (r > 90 && r > 2.5 * g && r > 2.5 * b) n.red++;
    else if (b > 90 && b > 1.8 * r && b > 1.4 * g) n.blue++;
    else if (Math.abs(r - g) < 12 && Math.abs(g - b) < 12 && r > 60 && r < 230) n.grey++;
  }
  return n;
}"""


def canvas_colours(page) -> dict[str, int]:
    """Screenshot the viewer's canvas and count its red, blue and grey pixels."""
    png = page.locator("#viewer canvas").screenshot()
    return page.evaluate(COUNT_COLOURS, base64.b64encode(png).decode())


def test_browser_flow_upload_watch_view_reload(chromium, server):
    """The README's promise: open the root URL, upload the sample, watch it run, see its
    red edges in 3D, with no request leaving the server and no console error, and find
    the job in the list after a reload."""
    started = time.monotonic()
    with browsing(chromium, server.url, viewport={"width": 1400, "height": 900}) as (page, log):
        page.goto(server.url + "/")
        page.wait_for_selector("#param-preset")  # the form is built from the server's schema
        # ... from the OGC process description when the landing page links the processes.
        links = httpx.get(server.url + "/?f=json").json()["links"]
        source = ("process description" if any(link["href"].endswith("/processes") for link in links)
                  else "OpenAPI document")
        assert page.locator("#params-form").get_attribute("data-source") == source
        assert page.locator("#param-preset").input_value() == "default"
        assert page.locator("#param-alpha").input_value() == "0.08"  # the preset's value shown
        page.set_input_files("#cloud-file", str(SAMPLE))
        page.fill("#param-truth", "label")
        # A value out of range is refused in the page, before anything is sent.
        page.locator("#advanced-params").evaluate("d => d.open = true")
        page.fill("#param-alpha", "7")
        page.click("#run")
        assert "alpha must be less than 1" in page.locator("#job-status").inner_text()
        assert not log.posts
        page.fill("#param-alpha", "0.08")
        with page.expect_response(lambda r: r.url == server.url + "/jobs" and r.request.method == "POST") as resp:
            page.click("#run")
        assert resp.value.status == 201
        job_id = resp.value.json()["jobID"]
        page.wait_for_function(
            "() => ['successful', 'failed', 'error'].includes(document.querySelector('#job-status').dataset.status)",
            timeout=60_000)
        status = page.locator("#job-status").inner_text()
        assert status.startswith("successful") and "100%" in status, status
        page.wait_for_selector("#viewer[data-state=ready]", timeout=30_000)
        assert page.locator("#viewer").get_attribute("data-points") == str(SAMPLE_POINTS)
        assert page.locator("#viewer").get_attribute("data-job-id") == job_id
        assert float(page.locator("#metrics td[data-metric=f1]").inner_text()) > 0.5
        counts = canvas_colours(page)
        assert counts["red"] > 200 and counts["grey"] > 1000, counts
        # Feature points hidden: no red left; saliency ramp: a different picture.
        page.locator("#label-toggles input[data-label='1']").uncheck()
        assert canvas_colours(page)["red"] < 20
        page.locator("#label-toggles input[data-label='1']").check()
        page.locator("input[name=colour][value=saliency]").check()
        ramp = canvas_colours(page)
        assert ramp["grey"] < counts["grey"] / 4, ramp
        # Smaller points: fewer lit pixels.
        page.locator("input[name=colour][value=labels]").check()
        page.fill("#point-size", "0.5")
        small = canvas_colours(page)
        assert small["grey"] + small["red"] < 0.75 * (counts["grey"] + counts["red"]), small
        page.fill("#point-size", "2")
        # Orbiting (a drag) and zooming (the wheel) redraw a different picture.
        frames = int(page.locator("#viewer").get_attribute("data-frames"))
        before = page.locator("#viewer canvas").screenshot()
        box = page.locator("#viewer canvas").bounding_box()
        page.mouse.move(box["x"] + box["width"] / 2, box["y"] + box["height"] / 2)
        page.mouse.down()
        page.mouse.move(box["x"] + box["width"] / 2 + 120, box["y"] + box["height"] / 2 + 40, steps=4)
        page.mouse.up()
        page.mouse.wheel(0, 300)
        assert int(page.locator("#viewer").get_attribute("data-frames")) > frames + 2
        assert page.locator("#viewer canvas").screenshot() != before
        page.click("#reset-view")
        # The list, after a reload: the job is there, newest first, with its downloads.
        page.reload()
        item = page.locator(f"#jobs li[data-job-id='{job_id}']")
        item.wait_for()
        assert page.locator("#jobs li").first.get_attribute("data-job-id") == job_id
        assert item.get_attribute("data-status") == "successful"
        formats = item.locator("a.download").evaluate_all("as => as.map(a => a.dataset.format)")
        assert {"ply", "npy", "json"} <= set(formats)
        page.wait_for_selector("#viewer[data-state=ready]")  # #job=<id> reopens it
        page.evaluate("() => { document.querySelector('#viewer').dataset.state = 'reopening'; }")
        item.locator("button.open").click()  # and so does its entry in the list
        page.wait_for_selector(f"#viewer[data-state=ready][data-job-id='{job_id}']")
        with httpx.Client(base_url=server.url) as client:
            for a in item.locator("a.download").evaluate_all("as => as.map(a => a.href)"):
                assert client.get(a).status_code == 200, a
        # Dismiss from the list: the job is removed (its files too).
        item.locator("button.dismiss").click()
        page.wait_for_selector(f"#jobs li[data-job-id='{job_id}']", state="detached")
        with httpx.Client(base_url=server.url) as client:
            assert client.get(f"/jobs/{job_id}").status_code == 404
        log.check()
    print(f"\nbrowser flow: {time.monotonic() - started:.1f} s, {len(log.requests)} requests")


def test_browser_failed_job_and_refused_upload_show_the_problem(chromium, server, tmp_path):
    """A refused upload shows the problem's detail; a job that fails shows its message."""
    with browsing(chromium, server.url) as (page, log):
        page.goto(server.url + "/")
        page.wait_for_selector("#param-preset")
        # The header declares more points than the body holds: refused at upload (422).
        bad = tmp_path / "short.ply"
        bad.write_bytes(b"ply\nformat binary_little_endian 1.0\nelement vertex 1000\n"
                        b"property float x\nproperty float y\nproperty float z\nend_header\n" + bytes(12))
        page.set_input_files("#cloud-file", str(bad))
        page.click("#run")
        page.wait_for_function("() => document.querySelector('#job-status').dataset.status === 'error'")
        text = page.locator("#job-status").inner_text()
        assert "1000" in text or "point" in text, text
        # A text cloud whose body is not numbers: accepted, then the job fails.
        junk = tmp_path / "junk.xyz"
        junk.write_text("this is not\na point cloud\n")
        page.set_input_files("#cloud-file", str(junk))
        page.click("#run")
        page.wait_for_function("() => document.querySelector('#job-status').dataset.status === 'failed'",
                               timeout=60_000)
        assert page.locator("#job-status").inner_text().startswith("failed")
        # The 422 of the refused upload is the page's own answer, not an error of the page.
        log.errors = [e for e in log.errors if "422" not in e]
        log.check()


def test_browser_follows_a_running_job_after_reload_and_cancels_it(chromium, server):
    """A reload while the job runs follows it on (#job=<id>); Cancel in the list dismisses it."""
    with browsing(chromium, server.url) as (page, log):
        page.goto(server.url + "/")
        page.wait_for_selector("#param-preset")
        page.set_input_files("#cloud-file", str(SAMPLE))
        page.locator("#advanced-params").evaluate("d => d.open = true")
        page.select_option("#param-preset", SLOW["preset"])
        page.select_option("#param-splitting", SLOW["splitting"])
        page.fill("#param-radius", str(SLOW["radius"]))
        page.fill("#param-rounds", str(SLOW["rounds"]))
        page.click("#run")
        page.wait_for_function("() => document.querySelector('#job-status').dataset.status === 'running'",
                               timeout=30_000)
        job_id = page.locator("#job-status").get_attribute("data-job-id")
        page.reload()
        page.wait_for_function("() => document.querySelector('#job-status').dataset.status === 'running'")
        assert page.locator("#job-status").get_attribute("data-job-id") == job_id
        item = page.locator(f"#jobs li[data-job-id='{job_id}']")
        item.locator("button.dismiss").click()
        page.wait_for_function("() => document.querySelector('#job-status').dataset.status === 'dismissed'")
        page.wait_for_selector(f"#jobs li[data-job-id='{job_id}'][data-status=dismissed]")
        log.check()


def test_browser_shows_boundary_blue_on_an_open_surface(chromium, server, tmp_path):
    """An open L-shaped sheet (.xyz) with boundary detection on: its fold is red, its rim
    blue, the rest grey."""
    u = np.linspace(0.0, 1.0, 36)
    a, b = np.meshgrid(u, u)
    sheet = np.concatenate([np.c_[a.ravel(), b.ravel(), np.zeros(a.size)],            # z = 0
                            np.c_[a.ravel(), np.zeros(a.size), b.ravel()][36:]])      # y = 0, fold shared
    cloud = tmp_path / "sheet.xyz"
    np.savetxt(cloud, sheet, fmt="%.6f")
    with browsing(chromium, server.url) as (page, log):
        page.goto(server.url + "/")
        page.wait_for_selector("#param-preset")
        page.set_input_files("#cloud-file", str(cloud))
        page.locator("#advanced-params").evaluate("d => d.open = true")
        page.fill("#param-boundary_threshold", "0.45")
        # The cut alone (crease_band 0): on this exact grid the default band (0.6 spacings
        # either side of the fold's line; the next rows lie 1.01 away) keeps the fold's own
        # row only, whose few pixels beside the blue rims are too few to count on. This
        # test checks the colours, not the band.
        page.fill("#param-crease_band", "0")
        page.click("#run")
        page.wait_for_selector("#viewer[data-state=ready]", timeout=60_000)
        assert page.locator("#viewer").get_attribute("data-points") == str(len(sheet))
        boundary = int(page.locator("[data-count='2']").inner_text().strip("()").replace(",", ""))
        assert boundary > 0
        counts = canvas_colours(page)
        assert counts["blue"] > 50 and counts["red"] > 20 and counts["grey"] > 500, counts
        log.check()


def test_browser_with_api_keys(chromium, tmp_path):
    """On a server with API keys the page asks for one; with it, the sample runs, the list
    shows the key's jobs and a download (fetched with the key) works."""
    key = "k" * 20 + "-webapp-test"
    srv = Server(tmp_path / "data", env={"FEATDET_API_KEYS": key, "FEATDET_WORKERS": "1"}).start()
    try:
        with browsing(chromium, srv.url, accept_downloads=True) as (page, log):
            page.goto(srv.url + "/")
            page.wait_for_selector("#param-preset")  # the parameters' schema is open
            page.wait_for_function("() => document.querySelector('#jobs-message').textContent.includes('API key')")
            page.fill("#api-key", key)
            page.dispatch_event("#api-key", "change")
            page.wait_for_function("() => document.querySelector('#jobs-message').textContent === 'No jobs yet.'")
            page.click("#use-sample")  # fetches /samples/cube.ply, sets truth=label
            page.wait_for_function("() => !document.querySelector('#run').disabled")
            assert page.locator("#param-truth").input_value() == "label"
            page.click("#run")
            page.wait_for_selector("#viewer[data-state=ready]", timeout=60_000)
            assert page.locator("#metrics td[data-metric=f1]").count() == 1
            link = page.locator("#jobs li a.download[data-format=npy]")
            with page.expect_download() as download:
                link.click()
            assert Path(download.value.path()).read_bytes()[:6] == b"\x93NUMPY"
            # The page's 401s before the key was given are its own answers, not errors of the page.
            log.errors = [e for e in log.errors if "401" not in e]
            log.check()
    finally:
        srv.stop()


def test_docs_render_offline(chromium, server):
    with browsing(chromium, server.url) as (page, log):
        page.goto(server.url + "/docs")
        page.wait_for_selector(".swagger-ui .info .title", timeout=30_000)
        assert "featdet" in page.locator(".swagger-ui .info .title").inner_text()
        page.wait_for_selector(".opblock-tag-section")  # the operations, from /openapi.json
        assert page.locator(".opblock").count() >= 5
        log.check()


def test_results_ply_is_what_the_viewer_reads(client):
    """The viewer reads the results' PLY: binary little-endian with x/y/z, scalar_label
    and scalar_saliency (the JavaScript reader takes exactly these properties)."""
    job = submit(client, params={"truth": "label"}).json()["jobID"]
    assert wait_for(client, job)["status"] == "successful"
    body = client.get(f"/jobs/{job}/results", params={"format": "ply"}).content
    header = body[:body.index(b"end_header")].decode()
    assert "format binary_little_endian 1.0" in header
    for prop in ("x", "y", "z", "scalar_label", "scalar_saliency"):
        assert f" {prop}\n" in header, prop
    assert f"element vertex {SAMPLE_POINTS}\n" in header
    client.delete(f"/jobs/{job}")


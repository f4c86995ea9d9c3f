"""Screenshot the web app's viewer on a real cloud (docs/img/viewer.png in the README).

Samples the Fandisk mesh of the shared data (``featdet.mesh.fandisk``) with its ground
truth in the vertex property ``label``, or takes ``--cloud``; starts ``featdet serve`` on
a loopback port with a temporary data directory (or uses ``--server``); then, in Debian's
Chromium driven by Playwright, uploads the cloud through the page with truth=label, waits
for the job and saves a screenshot of the page. Prints the timings the page reports
(PLY parse) and the job's.

    python tools/viewer_screenshot.py -o docs/img/viewer.png --points 200000
"""

from __future__ import annotations

import argparse
import os
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import httpx
import numpy as np

REPO = Path(__file__).resolve().parents[1]
CHROMIUM_ARGS = ["--no-sandbox", "--disable-gpu", "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
                 "--disable-background-networking", "--disable-component-update", "--disable-sync",
                 "--no-first-run"]


def fandisk_ply(path: Path, n: int) -> Path:
    """Write ``n`` points of Fandisk with x/y/z and the truth ``label`` (1 on sharp edges)."""
    from plyfile import PlyData, PlyElement

    from featdet.mesh import fandisk

    cloud = fandisk(n, seed=1)
    v = np.zeros(len(cloud), dtype=[("x", "f4"), ("y", "f4"), ("z", "f4"), ("label", "u1")])
    v["x"], v["y"], v["z"] = cloud.points.T
    v["label"] = cloud.labels != 0
    PlyData([PlyElement.describe(v, "vertex")]).write(str(path))
    return path


def serve(data_dir: Path) -> tuple[subprocess.Popen, str]:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    env = {**os.environ, "PYTHONPATH": str(REPO), "FEATDET_DATA_DIR": str(data_dir),
           "FEATDET_LOG_LEVEL": "warning"}
    proc = subprocess.Popen([sys.executable, "-m", "service", "serve", "--host", "127.0.0.1",
                             "--port", str(port)], cwd=REPO, env=env)
    url = f"http://127.0.0.1:{port}"
    for _ in range(900):
        try:
            if httpx.get(url + "/ready", timeout=2).status_code == 200:
                return proc, url
        except httpx.HTTPError:
            pass
        time.sleep(0.2)
    proc.kill()
    raise SystemExit("the server did not get ready")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("-o", "--output", type=Path, default=REPO / "docs" / "img" / "viewer.png")
    ap.add_argument("--points", type=int, default=200_000, help="Fandisk sample size")
    ap.add_argument("--cloud", type=Path, help="a cloud to upload instead of Fandisk")
    ap.add_argument("--truth", default="label")
    ap.add_argument("--server", help="use this running server instead of starting one")
    ap.add_argument("--chromium", default="/usr/bin/chromium")
    ap.add_argument("--size", default="1400x860", help="viewport WxH")
    ap.add_argument("--view", default="-1.1,0.9,-1.6", help="camera direction X,Y,Z (default: the viewer's)")
    args = ap.parse_args()
    from playwright.sync_api import sync_playwright

    with tempfile.TemporaryDirectory() as tmp:
        cloud = args.cloud or fandisk_ply(Path(tmp) / f"fandisk-{args.points}.ply", args.points)
        proc, url = (None, args.server) if args.server else serve(Path(tmp) / "data")
        try:
            w, h = (int(x) for x in args.size.split("x"))
            with sync_playwright() as p:
                browser = p.chromium.launch(executable_path=args.chromium, headless=True, args=CHROMIUM_ARGS)
                page = browser.new_page(viewport={"width": w, "height": h})
                page.on("console", lambda m: m.type in ("error", "warning") and print("console:", m.text))
                page.goto(url + "/")
                page.wait_for_selector("#param-preset")
                page.set_input_files("#cloud-file", str(cloud))
                if args.truth:
                    page.fill("#param-truth", args.truth)
                t0 = time.monotonic()
                page.click("#run")
                page.wait_for_function(
                    "() => ['successful', 'failed', 'error'].includes(document.querySelector('#job-status').dataset.status)",
                    timeout=900_000)
                print("job:", page.locator("#job-status").inner_text(), f"({time.monotonic() - t0:.1f} s)")
                page.wait_for_selector("#viewer[data-state=ready]", timeout=300_000)
                print("viewer: points", page.locator("#viewer").get_attribute("data-points"),
                      "PLY parse ms", page.locator("#viewer").get_attribute("data-parse-ms"))
                # Orbit for a second: frames rendered while dragging (render on demand).
                box = page.locator("#viewer canvas").bounding_box()
                cx, cy = box["x"] + box["width"] / 2, box["y"] + box["height"] / 2
                frames0 = int(page.locator("#viewer").get_attribute("data-frames"))
                t1 = time.monotonic()
                page.mouse.move(cx, cy)
                page.mouse.down()
                for i in range(30):
                    page.mouse.move(cx + 4 * (i + 1), cy)
                page.mouse.up()
                dt = time.monotonic() - t1
                frames = int(page.locator("#viewer").get_attribute("data-frames")) - frames0
                print(f"orbit: {frames} frames in {dt:.2f} s ({frames / dt:.1f} fps, software WebGL)")
                page.click("#reset-view")
                if args.view:
                    page.evaluate("""(d) => { const v = document.querySelector('#viewer').viewer;
                        const r = v.camera.position.length();
                        v.camera.position.set(...d).normalize().multiplyScalar(r); v.controls.update(); v.render(); }""",
                                  [float(x) for x in args.view.split(",")])
                page.wait_for_timeout(300)
                args.output.parent.mkdir(parents=True, exist_ok=True)
                page.screenshot(path=str(args.output))
                print("wrote", args.output)
                browser.close()
        finally:
            if proc is not None:
                proc.terminate()
                proc.wait(timeout=30)


if __name__ == "__main__":
    main()

"""Digest of the detector's output on a fixed list of clouds: ``python bench/labels_digest.py``.

One line per cloud, preset and backend: the SHA-256 of the feature and boundary
labels and the float32 saliency and boundary score (in input order). A refactor that
keeps the figures keeps every line; compare two runs with ``diff``.

Clouds: every /work/shared/data/pcednet/*/GT/*.ply and six cadset clouds (three
clean, the same three noisy). Presets: ``default`` and ``paper``. Backends: numba and
the NumPy reference (``--backends``); each backend runs in its own process since the
backend is chosen at import.
"""

from __future__ import annotations

import argparse
import glob
import hashlib
import os
import subprocess
import sys
from pathlib import Path

DATA = Path(os.environ.get("FEATDET_DATA", "/work/shared/data"))
CADSET = ["abc_00000001_000", "abc_00000002_001", "abc_00000003_002"]
PRESETS = {"default": {}, "paper": {"preset": "paper"}}


def clouds() -> list[Path]:
    paths = sorted(Path(p) for p in glob.glob(str(DATA / "pcednet" / "*" / "GT" / "*.ply")))
    for kind in ("clean", "noisy"):
        paths += [DATA / "cadset" / kind / f"{name}.ply" for name in CADSET]
    return [p for p in paths if p.exists()]


def digest(detection) -> str:
    h = hashlib.sha256()
    for a in (detection.feature, detection.boundary, detection.saliency, detection.boundary_score):
        h.update(a.tobytes())
    return h.hexdigest()


def run_here(backend: str) -> None:
    from featdet.detector import detect
    from featdet.io import read_cloud

    for path in clouds():
        cloud = read_cloud(path)
        for preset, params in PRESETS.items():
            d = detect(cloud, dict(params))
            rel = path.relative_to(DATA)
            print(f"{backend} {preset} {rel} {int(d.feature.sum())} {int(d.boundary.sum())} {digest(d)}", flush=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--backends", default="numba,numpy")
    ap.add_argument("--in-process", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.in_process:
        run_here(args.in_process)
        return
    for backend in args.backends.split(","):
        env = dict(os.environ, FEATDET_BACKEND=backend)
        subprocess.run([sys.executable, __file__, "--in-process", backend], env=env, check=True)


if __name__ == "__main__":
    main()

#!/usr/bin/env bash
# The Dockerfile's path without a Docker engine: build the wheel, install it in a fresh
# virtual environment, start `featdet serve` on a loopback port with a temporary data dir,
# poll /health as the HEALTHCHECK does, submit the bundled sample, wait, fetch the
# results, stop the server (on the NumPy backend: see the kernels step below). Exits
# non-zero at the first thing that does not work.
set -euo pipefail
cd "$(dirname "$0")/.."
SRC=$(pwd)
PY=${PYTHON:-python3}
WORK=$(mktemp -d)
SERVER_PID=""

cleanup() {
    if [ -n "$SERVER_PID" ] && kill -0 "$SERVER_PID" 2>/dev/null; then
        kill -TERM "$SERVER_PID" 2>/dev/null || true
        wait "$SERVER_PID" 2>/dev/null || true
    fi
    rm -rf "$WORK"
}
trap cleanup EXIT
fail() { echo "wheel smoke: FAILED: $*" >&2; [ -f "$WORK/server.log" ] && tail -n 50 "$WORK/server.log" >&2; exit 1; }

echo "wheel smoke: building the wheel"
# From a copy of what the Dockerfile copies: no stale build/ of the work tree gets in.
mkdir "$WORK/src"
cp -r "$SRC/pyproject.toml" "$SRC/README.md" "$SRC/featdet" "$SRC/service" "$WORK/src/"
find "$WORK/src" -name __pycache__ -prune -exec rm -rf {} +
"$PY" -m pip wheel --no-deps -q --wheel-dir "$WORK/wheels" "$WORK/src"
echo "wheel smoke: installing it in a fresh virtual environment"
"$PY" -m venv "$WORK/venv"
# --no-compile: pip would byte-compile every module of every dependency (scipy's, numba's, ...) that
# this venv, gone after one job, never imports; the modules the server imports compile as they load.
"$WORK/venv/bin/pip" install -q --disable-pip-version-check --no-compile "$WORK"/wheels/featdet-*.whl
BIN="$WORK/venv/bin"
export NUMBA_CACHE_DIR="$WORK/numba-cache"

# Run outside the source tree with a clean PYTHONPATH: only the installed package counts
# (from the source tree, `python -c` would import ./featdet and compile *its* kernels,
# leaving the installed ones to compile in the server's first worker).
cd "$WORK"
unset PYTHONPATH
# The kernels are imported, not compiled: compiling them (the Dockerfile's build step,
# featdet.kernels.warmup.warm_up) is what the test suite does first, on the same sources,
# and it costs minutes of CPU a second time here. The server then runs on NumPy.
echo "wheel smoke: importing the Numba kernels (every module of featdet.kernels)"
"$BIN/python" - <<'PYEOF' || fail "importing the kernels"
import importlib, pkgutil
import featdet.kernels as kernels
names = [m.name for m in pkgutil.iter_modules(kernels.__path__, "featdet.kernels.")]
for name in names:
    importlib.import_module(name)
assert "featdet.kernels.warmup" in names and len(names) > 5, names
print(f"wheel smoke: {len(names)} kernel modules of {kernels.__path__[0]} import")
PYEOF
export FEATDET_BACKEND=numpy
PORT=$("$BIN/python" -c 'import socket; s = socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])')
URL="http://127.0.0.1:$PORT"
echo "wheel smoke: featdet serve on $URL"
FEATDET_DATA_DIR="$WORK/data" FEATDET_WORKERS=1 "$BIN/featdet" serve --host 127.0.0.1 --port "$PORT" \
    > "$WORK/server.log" 2>&1 &
SERVER_PID=$!

http_ok() { "$BIN/python" -c "import sys, urllib.request; sys.exit(urllib.request.urlopen('$1', timeout=3).status != 200)" 2>/dev/null; }
for _ in $(seq 1 120); do
    http_ok "$URL/health" && break
    kill -0 "$SERVER_PID" 2>/dev/null || fail "the server exited"
    sleep 0.5
done
http_ok "$URL/health" || fail "/health did not answer within 60 s"
for _ in $(seq 1 120); do http_ok "$URL/ready" && break; sleep 0.5; done
http_ok "$URL/ready" || fail "/ready did not answer 200 within 60 s"

echo "wheel smoke: submitting the bundled sample"
"$BIN/python" -c "import urllib.request; urllib.request.urlretrieve('$URL/samples/cube.ply', 'cube.ply')" \
    || fail "GET /samples/cube.ply"
"$BIN/featdet" submit cube.ply --server "$URL" --params '{"truth": "label"}' --wait --quiet \
    -o "$WORK/labelled.ply" > "$WORK/summary.json" || fail "featdet submit"

"$BIN/python" - "$WORK/summary.json" "$WORK/labelled.ply" "$URL" <<'PYEOF' || fail "checking the results"
import json, sys, urllib.request
import featdet
summary = json.load(open(sys.argv[1]))
assert summary["counts"]["points"] == 2904, summary
assert summary["metrics"] is not None, summary
assert len(featdet.read_cloud(sys.argv[2])) == 2904
jobs = json.load(urllib.request.urlopen(sys.argv[3] + "/jobs"))
job_id = jobs["jobs"][0]["jobID"]
results = json.load(urllib.request.urlopen(f"{sys.argv[3]}/jobs/{job_id}/results"))
assert len(results["labels"]) == 2904
# The web app and Swagger UI come from the wheel's package data, not the source tree.
page = urllib.request.urlopen(urllib.request.Request(sys.argv[3] + "/", headers={"Accept": "text/html"}))
assert page.headers["content-type"].startswith("text/html") and b'id="cloud-file"' in page.read()
assert b"swagger-ui-bundle.js" in urllib.request.urlopen(sys.argv[3] + "/docs").read()
for asset in ("app.js", "viewer.js", "vendor/three/three.module.js", "vendor/three/three.core.js",
              "vendor/three/OrbitControls.js", "vendor/swagger-ui/swagger-ui-bundle.js",
              "vendor/swagger-ui/swagger-ui.css"):
    assert urllib.request.urlopen(f"{sys.argv[3]}/web/{asset}").status == 200, asset
metrics = urllib.request.urlopen(sys.argv[3] + "/metrics").read().decode()
assert 'featdet_jobs{status="successful"} 1' in metrics
print("wheel smoke: results ok:", json.dumps(summary["metrics"]))
PYEOF

echo "wheel smoke: stopping the server"
kill -TERM "$SERVER_PID"
# uvicorn re-raises SIGTERM after its graceful shutdown, so 143 (128 + 15) is a clean stop.
status=0; wait "$SERVER_PID" || status=$?
SERVER_PID=""
[ "$status" = 0 ] || [ "$status" = 143 ] || fail "the server exited with status $status on SIGTERM"
grep -q "Application shutdown complete" "$WORK/server.log" || fail "no graceful shutdown"
echo "wheel smoke: OK"

#!/usr/bin/env bash
# Vendor the web app's third-party assets from npm, at pinned versions, into
# service/web/vendor/ (shipped in the wheel; the app never loads anything from another
# host).  `npm pack` fetches each tarball; its sha512 must equal the pinned one, so a
# re-run reproduces the committed files or fails.  MANIFEST.json records every copied
# file's sha256 (tests/service/test_webapp.py checks the shipped files against it).
# Run from anywhere; needs npm and python3.  Not needed to build or test: the vendored
# files are committed.
set -euo pipefail
cd "$(dirname "$0")/.."
DEST=service/web/vendor
# name version sha512 (the registry's dist.integrity)
PACKAGES=(
  "three 0.187.0 sha512-Qiu7R+Cmh8CstZsY1uJOSWnVlfo7ZtNLV7mF8Jltk3LB3AtDu9cRZlcnRKkAk8Y4z6KKw35z7Y7Urd7jWY8etA=="
  "swagger-ui-dist 5.36.0 sha512-Lt6/Kb0gXmLdiabLhvso4VdJP9V7qJWB0zh0gzeXUV3+CMOTzMmvpJRSXN7EAjfwixwmoi9ezDbLHiexC7lA9A=="
)
WORK=$(mktemp -d)
trap 'rm -rf "$WORK"' EXIT

fetch() {  # name version sha512 -> $WORK/name/package
    (cd "$WORK" && npm pack --silent "$1@$2" > /dev/null)
    local tgz="$WORK/$1-$2.tgz"
    mkdir -p "$WORK/$1" && tar xzf "$tgz" -C "$WORK/$1"
    local got
    got=$(python3 -c 'import base64, hashlib, sys; print("sha512-" + base64.b64encode(hashlib.sha512(open(sys.argv[1], "rb").read()).digest()).decode())' "$tgz")
    [ "$got" = "$3" ] || { echo "vendor_web: $1@$2 has integrity $got, pinned $3" >&2; exit 1; }
    echo "$1 $2 $got" >> "$WORK/integrity.txt"
}

for entry in "${PACKAGES[@]}"; do
    set -- $entry
    fetch "$1" "$2" "$3"
done

rm -rf "$DEST"
mkdir -p "$DEST/three" "$DEST/swagger-ui"
T="$WORK/three/package"
cp "$T/LICENSE" "$T/build/three.module.js" "$T/build/three.core.js" "$DEST/three/"
cp "$T/examples/jsm/controls/OrbitControls.js" "$DEST/three/"
S="$WORK/swagger-ui-dist/package"
cp "$S/LICENSE" "$S/NOTICE" "$S/swagger-ui-bundle.js" "$S/swagger-ui-bundle.js.LICENSE.txt" \
   "$S/swagger-ui.css" "$DEST/swagger-ui/"
# The bundles end with a sourceMappingURL comment; the maps are not shipped, so the
# browser's developer tools would ask for a missing file.
sed -i '/^\/\/# sourceMappingURL=/d' "$DEST/swagger-ui/swagger-ui-bundle.js"
sed -i 's#/\*\# sourceMappingURL=[^*]*\*/##' "$DEST/swagger-ui/swagger-ui.css"

python3 - "$DEST" "$WORK/integrity.txt" <<'PY'
import hashlib, json, pathlib, sys
dest = pathlib.Path(sys.argv[1])
packages = {}
for line in open(sys.argv[2]):
    name, version, integrity = line.split()
    packages[name] = {"version": version, "integrity": integrity}
files = {str(p.relative_to(dest)): hashlib.sha256(p.read_bytes()).hexdigest()
         for p in sorted(dest.rglob("*")) if p.is_file() and p.name != "MANIFEST.json"}
json.dump({"packages": packages, "files": files}, open(dest / "MANIFEST.json", "w"), indent=1, sort_keys=True)
print(json.dumps(packages, indent=1))
PY

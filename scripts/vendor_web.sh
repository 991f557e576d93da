#!/usr/bin/env bash
# Vendor the display's front-end libraries from the npm registry (web/package-lock.json)
# into the package, so that neither a user's install nor the running service needs npm,
# a CDN or a build step:
#   src/busenergy/web/static/vendor/{uplot,leaflet}/  built dist files + LICENSE (shipped)
#   tests/web/vendor/axe-core/                        axe.min.js + LICENSE (tests only)
# Run it after changing web/package.json (then `npm install --package-lock-only` in web/)
# and check the copied files in.
set -euo pipefail

root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
web="$root/web"
static="$root/src/busenergy/web/static/vendor"
testvendor="$root/tests/web/vendor"

command -v npm >/dev/null || { echo "vendor_web.sh: npm is needed (node >= 18)" >&2; exit 2; }

cd "$web"
npm ci --ignore-scripts --no-audit --no-fund
nm="$web/node_modules"

copy() {  # copy SRC DEST_DIR: one file, failing loudly when the package changed its layout
  local src="$1" dest="$2"
  [[ -f "$src" ]] || { echo "vendor_web.sh: missing $src (package layout changed?)" >&2; exit 1; }
  mkdir -p "$dest"
  cp "$src" "$dest/"
}

rm -rf "$static/uplot" "$static/leaflet" "$testvendor/axe-core"

copy "$nm/uplot/dist/uPlot.iife.min.js" "$static/uplot"
copy "$nm/uplot/dist/uPlot.min.css" "$static/uplot"
copy "$nm/uplot/LICENSE" "$static/uplot"

copy "$nm/leaflet/dist/leaflet.js" "$static/leaflet"
copy "$nm/leaflet/dist/leaflet.css" "$static/leaflet"
copy "$nm/leaflet/LICENSE" "$static/leaflet"
mkdir -p "$static/leaflet/images"
cp "$nm/leaflet/dist/images/"*.png "$static/leaflet/images/"

copy "$nm/axe-core/axe.min.js" "$testvendor/axe-core"
copy "$nm/axe-core/LICENSE" "$testvendor/axe-core"

# versions, for the record and for the tests
node -e '
const fs = require("fs"), p = (n) => require(process.argv[1] + "/" + n + "/package.json");
const v = {uplot: p("uplot").version, leaflet: p("leaflet").version, "axe-core": p("axe-core").version};
fs.writeFileSync(process.argv[2] + "/VERSIONS.json", JSON.stringify(v, null, 2) + "\n");
console.log("vendored", JSON.stringify(v));
' "$nm" "$static"
cp "$static/VERSIONS.json" "$testvendor/VERSIONS.json"

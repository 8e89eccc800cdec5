#!/usr/bin/env bash
# Rebuilds the vendored viewer script diffav/assets/viewer/viewer.js from tools/node/viewer
# (three.js, GLTFLoader, OrbitControls and viewer.js, bundled and minified by esbuild, versions
# pinned by tools/node/viewer/package-lock.json), and copies three.js's licence beside it.
# Only needed after changing viewer.js or the pinned versions: `diffav view` uses the built file
# and needs no node.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
src="$root/tools/node/viewer"
dst="$root/diffav/assets/viewer"
command -v npm >/dev/null || { echo "build_viewer: npm not found" >&2; exit 1; }
(cd "$src" && npm ci --no-audit --no-fund --loglevel=error >/dev/null)
mkdir -p "$dst"
version=$(node -p "require('$src/node_modules/three/package.json').version")
"$src/node_modules/.bin/esbuild" "$src/viewer.js" --bundle --minify --format=iife --target=es2020 \
  --legal-comments=none --banner:js="/* diffav viewer; three.js r${version#0.} (MIT, see LICENSE-three.txt) */" \
  --outfile="$dst/viewer.js.tmp" --log-level=warning
mv "$dst/viewer.js.tmp" "$dst/viewer.js"
cp "$src/node_modules/three/LICENSE" "$dst/LICENSE-three.txt"
echo "built $dst/viewer.js ($(wc -c <"$dst/viewer.js") bytes, three $version)"

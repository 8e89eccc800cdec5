#!/usr/bin/env bash
# Installs the Node tools the tests use (the Khronos glTF validator) into tools/node/node_modules,
# pinned by tools/node/package-lock.json. Idempotent: a second run with the same lock installs
# nothing. Without node/npm it installs Debian's (nodejs, npm) where apt-get is there; elsewhere it
# says so and succeeds, and the tests that need them skip.
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")/node" && pwd)"
if ! command -v node >/dev/null || ! command -v npm >/dev/null; then
  if command -v apt-get >/dev/null; then
    echo "diffav: installing Debian's nodejs and npm (the glTF validator runs on node)"
    SUDO=""; [[ $(id -u) -ne 0 ]] && SUDO="sudo"
    $SUDO apt-get update -qq
    DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq --no-install-recommends nodejs npm >/dev/null
  else
    echo "diffav: node/npm not found and apt-get is unavailable; the glTF validator test will be skipped" >&2
    exit 0
  fi
fi
stamp="$here/node_modules/.diffav-lock"
if [[ -f "$stamp" ]] && cmp -s "$stamp" "$here/package-lock.json" && [[ -f "$here/node_modules/gltf-validator/package.json" ]]; then
  exit 0
fi
echo "diffav: installing Node tools into $here/node_modules (npm ci)"
(cd "$here" && npm ci --no-audit --no-fund --loglevel=error >/dev/null)
cp "$here/package-lock.json" "$stamp"

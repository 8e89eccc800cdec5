#!/usr/bin/env bash
# Does an installed (non-editable) diffav work outside the checkout? `pip install .` into a fresh
# venv that reuses this checkout's .venv packages (a .pth line, so nothing is downloaded and the
# editable diffav of .venv stays out), then, from an empty folder elsewhere:
#   diffav render --rig orbit --views 2      (the scene presets are package data)
#   diffav train texture-tiny --steps 1      (the presets are package code, not REPO_ROOT/train)
# on a one-subject dataset made with diffav synth + diffav dataset build. Prints PASS or fails.
set -euo pipefail
REPO="$(cd "$(dirname "$0")/.." && pwd)"
VENV_PY="${VENV_PY:-$REPO/.venv/bin/python}"
T="$(mktemp -d)"
trap 'rm -rf "$T"' EXIT
SITE="$("$VENV_PY" -c 'import sysconfig; print(sysconfig.get_paths()["purelib"])')"
BASE="$("$VENV_PY" -c 'import sys; print(sys.base_prefix)')/bin/python3"
"$BASE" -m venv --without-pip "$T/venv"
NEW_SITE="$("$T/venv/bin/python" -c 'import sysconfig; print(sysconfig.get_paths()["purelib"])')"
echo "$SITE" > "$NEW_SITE/_reuse_checkout_env.pth"
# A copy of the source tree: the build must not see (or write into) the checkout.
mkdir "$T/src" && (cd "$REPO" && git ls-files -z | xargs -0 cp --parents -t "$T/src")
"$T/venv/bin/python" -m pip install -q --no-deps --no-build-isolation --no-compile "$T/src" 2>&1 | grep -v "^WARNING: Location" || true
rm -rf "$T/src"
mkdir "$T/run" && cd "$T/run"
where="$("$T/venv/bin/python" -c 'import diffav; print(diffav.__file__)')"
case "$where" in "$NEW_SITE"/*) ;; *) echo "FAIL: diffav imports from $where, not the fresh install"; exit 1;; esac
D="$T/venv/bin/diffav"
"$D" render --rig orbit --views 2 --res 64 --spp 4 --passes rgb,mask --out render --no-progress
ls render | head
"$D" synth scans --n 1 --seed 0 --uv-res 64 --texture-res 128 --no-preview --no-progress --out scans
"$D" dataset build --scans scans --out data --res 64 --uv-res 64 --spp 4 --frontal 2 --orbit 0 --seg-views 0 \
  --no-corrupt --no-contact-sheets --no-progress
"$D" train texture-tiny --data data --out run --steps 1 --no-progress   # a preset field as an option
test -f run/texture.safetensors
echo "PASS: installed diffav ($where) rendered, built a dataset and trained texture-tiny outside the checkout"

#!/usr/bin/env bash
# Makes sure an LLVM >= 16 shared library exists for Dr.Jit's LLVM backend.
set -euo pipefail
if [[ -n "${DRJIT_LIBLLVM_PATH:-}" && -f "${DRJIT_LIBLLVM_PATH}" ]]; then
  exit 0
fi
shopt -s nullglob
for lib in /usr/lib/x86_64-linux-gnu/libLLVM*.so* /usr/lib/aarch64-linux-gnu/libLLVM*.so* \
           /usr/lib/llvm-*/lib/libLLVM*.so* /usr/local/lib/libLLVM*.so*; do
  ver=$(basename "$lib" | sed -E 's/^libLLVM-?([0-9]+).*/\1/')
  if [[ "$ver" =~ ^[0-9]+$ ]] && (( ver >= 16 )); then
    exit 0
  fi
done
if ! command -v apt-get >/dev/null; then
  echo "diffav: no LLVM >= 16 found and apt-get is unavailable; install libLLVM 16+ and set DRJIT_LIBLLVM_PATH" >&2
  exit 1
fi
echo "diffav: installing Debian's libllvm19 (Dr.Jit needs LLVM >= 16)"
SUDO=""; [[ $(id -u) -ne 0 ]] && SUDO="sudo"
$SUDO apt-get update -qq
DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq libllvm19 >/dev/null

#!/usr/bin/env bash
# Brings onnxruntime's shared library onto this machine without any download
# outside the package registries: the pinned PyPI wheel is fetched with pip,
# its sha256 checked, and libonnxruntime extracted into a git-ignored cache.
#
#   scripts/setup-onnxruntime.sh [cpu|gpu]   (default cpu)
#
# Prints the library's absolute path on its last line; the Makefile exports
# it as ORT_DYLIB_PATH. Idempotent: a verified cached copy is reused.
set -euo pipefail

variant=${1:-cpu}
version=1.31.1
root=$(cd "$(dirname "$0")/.." && pwd)
case "$variant" in
  cpu)
    package=onnxruntime
    wheel=onnxruntime-1.31.1-cp311-cp311-manylinux_2_28_x86_64.whl
    sha256=5752bd508126ae7c49894d3b9d2e83f0c3d487319246d04c444b393308d7ad7f
    ;;
  gpu)
    package=onnxruntime-gpu
    # CUDA 13 + cuDNN 9 build; the CUDA/cuDNN libraries themselves come from
    # `pip install "onnxruntime-gpu[cuda,cudnn]==1.31.1"` or the CUDA base image.
    wheel=onnxruntime_gpu-1.31.1-cp311-cp311-manylinux_2_28_x86_64.whl
    sha256=e26c475fe361b2015f45b4b824bd13f0bb20204e59b62814e6f0acd5f3d491a6
    ;;
  *)
    echo "usage: $0 [cpu|gpu]" >&2
    exit 2
    ;;
esac

dest="$root/.cache/onnxruntime/$version/$variant"
lib="$dest/libonnxruntime.so.$version"
stamp="$dest/wheel.sha256"

if [[ -f "$lib" && -f "$stamp" && "$(cat "$stamp")" == "$sha256" ]]; then
  echo "$lib"
  exit 0
fi

command -v python3 >/dev/null || { echo "setup-onnxruntime: python3 with pip is required" >&2; exit 1; }
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT

# The wheel is pinned by filename: ask pip for exactly that platform tag so
# the checksum below always applies, whatever Python this machine runs.
echo "setup-onnxruntime: fetching $package==$version from PyPI" >&2
python3 -m pip download --quiet --no-deps --only-binary=:all: \
  --python-version 3.11 --implementation cp --abi cp311 \
  --platform manylinux_2_28_x86_64 --platform manylinux_2_27_x86_64 \
  -d "$tmp" "$package==$version" >&2

file="$tmp/$wheel"
if [[ ! -f "$file" ]]; then
  echo "setup-onnxruntime: expected $wheel, pip fetched: $(ls "$tmp")" >&2
  exit 1
fi
got=$(sha256sum "$file" | cut -d' ' -f1)
if [[ "$got" != "$sha256" ]]; then
  echo "setup-onnxruntime: sha256 mismatch for $wheel: expected $sha256, got $got" >&2
  exit 1
fi

mkdir -p "$dest"
# Extract the runtime and, for the GPU wheel, its provider libraries, which
# onnxruntime loads from its own directory.
python3 - "$file" "$dest" <<'PY'
import os, sys, zipfile
wheel, dest = sys.argv[1], sys.argv[2]
with zipfile.ZipFile(wheel) as z:
    for name in z.namelist():
        base = os.path.basename(name)
        if name.startswith("onnxruntime/capi/") and base.startswith("libonnxruntime"):
            with z.open(name) as src, open(os.path.join(dest, base), "wb") as out:
                out.write(src.read())
PY
[[ -f "$lib" ]] || { echo "setup-onnxruntime: $wheel has no libonnxruntime.so.$version" >&2; exit 1; }
echo "$sha256" > "$stamp"
echo "$lib"

#!/usr/bin/env bash
# Checks ONNX files with the reference checker,
# `onnx.checker.check_model(path, full_check=True)` (which also runs ONNX's
# shape inference in strict mode). onnx comes from PyPI, pinned, into a
# git-ignored venv under .cache/ so CI and developers run the same checker.
#
#   scripts/check-onnx.sh FILE.onnx [FILE.onnx ...]
#
# Exits non-zero naming the first file that fails.
set -euo pipefail

onnx_version=1.23.2
root=$(cd "$(dirname "$0")/.." && pwd)
venv="$root/.cache/venv-onnx"
stamp="$venv/onnx-$onnx_version.ok"

if [[ $# -eq 0 ]]; then
  echo "usage: $0 FILE.onnx [FILE.onnx ...]" >&2
  exit 2
fi
command -v python3 >/dev/null || { echo "check-onnx: python3 is required" >&2; exit 1; }

if [[ ! -f "$stamp" ]]; then
  echo "check-onnx: installing onnx==$onnx_version into $venv" >&2
  python3 -m venv "$venv"
  "$venv/bin/python" -m pip install --quiet --disable-pip-version-check "onnx==$onnx_version"
  touch "$stamp"
fi

"$venv/bin/python" - "$@" <<'PY'
import sys
import onnx

for path in sys.argv[1:]:
    try:
        onnx.checker.check_model(path, full_check=True)
    except Exception as e:  # the checker raises several types
        print(f"check-onnx: {path}: {e}", file=sys.stderr)
        sys.exit(1)
    m = onnx.load(path)
    print(f"check-onnx: {path}: ok (ir {m.ir_version}, opset {m.opset_import[0].version}, "
          f"{len(m.graph.node)} nodes)")
PY

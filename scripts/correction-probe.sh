#!/usr/bin/env bash
# Runs scripts/correction-probe.py (what sets an anchored model's
# correction, and whether σ, an ensemble's spread or the feature's distance
# from the training set flags a new airframe family) with numpy, onnx and
# onnxruntime from PyPI, pinned, in a git-ignored venv under .cache/.
#
#   scripts/correction-probe.sh MODEL.onnx --train TRAIN.ddc NAME=CACHE.ddc ... [--ensemble M.onnx ...]
set -euo pipefail

root=$(cd "$(dirname "$0")/.." && pwd)
pins=(numpy==2.4.6 onnx==1.23.2 onnxruntime==1.31.1)
venv="$root/.cache/venv-probe"
stamp="$venv/$(printf '%s_' "${pins[@]}").ok"
command -v python3 >/dev/null || { echo "correction-probe: python3 is required" >&2; exit 1; }
if [[ ! -f "$stamp" ]]; then
  echo "correction-probe: installing ${pins[*]} into $venv" >&2
  python3 -m venv "$venv"
  "$venv/bin/python" -m pip install --quiet --disable-pip-version-check "${pins[@]}"
  touch "$stamp"
fi
exec "$venv/bin/python" "$root/scripts/correction-probe.py" "$@"

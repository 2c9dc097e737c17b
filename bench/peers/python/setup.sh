#!/usr/bin/env bash
# Installs the Python peer's pinned dependencies into .cache/venv-peer and
# generates its gRPC stubs from the project's proto into .cache/peer-gen.
# Prints the venv's python on the last line.
set -euo pipefail
root=$(cd "$(dirname "$0")/../../.." && pwd)
venv="$root/.cache/venv-peer"
req="$root/bench/peers/python/requirements.txt"
stamp="$venv/requirements.$(sha256sum "$req" | cut -c1-16).ok"
gen="$root/.cache/peer-gen"
command -v python3 >/dev/null || { echo "peer setup: python3 is required" >&2; exit 1; }
if [[ ! -f "$stamp" ]]; then
  echo "peer setup: installing $(grep -vc '^#' "$req") pinned packages into $venv" >&2
  python3 -m venv "$venv"
  "$venv/bin/python" -m pip install --quiet --disable-pip-version-check -r "$req"
  touch "$stamp"
fi
mkdir -p "$gen"
"$venv/bin/python" -m grpc_tools.protoc -I "$root/proto" \
  --python_out="$gen" --grpc_python_out="$gen" "$root/proto/dronedar/v1/ranging.proto"
echo "$venv/bin/python"

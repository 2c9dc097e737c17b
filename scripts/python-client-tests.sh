#!/usr/bin/env bash
# Tests the Python client package (clients/python) against the real server.
# Pinned wheels from PyPI go into a git-ignored venv under .cache/; the
# package itself is pip-installed from its directory (not editable) on every
# run, so the tests exercise what `pip install ./clients/python` installs.
# The server binary is target/debug/dronedar-server (built here if needed;
# `cargo test` builds it too) or $DD_CLIENT_SERVER_BIN.
#
#   scripts/python-client-tests.sh [PYTEST_ARGS ...]
#
# Needs python3 and ORT_DYLIB_PATH (the Makefile exports it; `make setup`).
# Never pass DRONEDAR_* variables through: the server reads them all as
# configuration and refuses unknown keys, so the tests strip them.
set -euo pipefail

root=$(cd "$(dirname "$0")/.." && pwd)
venv="$root/.cache/venv-python-client"
# Runtime pins match the committed stubs (grpcio-tools 1.85.1 output: grpcio
# >= 1.85.1, protobuf 7.x >= 7.35.1); grpcio-tools is for the staleness test.
pins=(
  grpcio==1.85.1
  grpcio-tools==1.85.1
  grpcio-health-checking==1.85.1
  protobuf==7.37.0
  numpy==2.4.6
  pillow==13.0.0
  pytest==9.2.0
)
stamp="$venv/pins-$(printf '%s\n' "${pins[@]}" | cksum | cut -d' ' -f1).ok"
pip=("$venv/bin/python" -m pip --disable-pip-version-check --quiet)

command -v python3 >/dev/null || { echo "python-client-tests: python3 is required" >&2; exit 1; }

if [[ ! -f "$stamp" ]]; then
  echo "python-client-tests: installing ${pins[*]} into $venv" >&2
  rm -rf "$venv"
  python3 -m venv "$venv"
  "${pip[@]}" install --only-binary :all: "${pins[@]}"
  touch "$stamp"
fi

# The package under test, from its source directory, every time (no deps:
# they are the pins above, and pip must not replace them).
"${pip[@]}" install --only-binary :all: --no-deps --force-reinstall "$root/clients/python"
rm -rf "$root/clients/python/build" "$root/clients/python/src/dronedar_client.egg-info"
"${pip[@]}" check

if [[ -z "${DD_CLIENT_SERVER_BIN:-}" ]]; then
  (cd "$root" && cargo build --quiet --bin dronedar-server)
  export DD_CLIENT_SERVER_BIN="$root/target/debug/dronedar-server"
fi
export ORT_DYLIB_PATH="${ORT_DYLIB_PATH:-$root/.cache/onnxruntime/1.31.1/cpu/libonnxruntime.so.1.31.1}"
[[ -f "$ORT_DYLIB_PATH" ]] || { echo "python-client-tests: $ORT_DYLIB_PATH missing; run make setup" >&2; exit 1; }

cd "$root/clients/python"
PYTHONDONTWRITEBYTECODE=1 "$venv/bin/python" -m pytest -p no:cacheprovider "$@" tests

#!/usr/bin/env bash
# synth-once.sh OUT FLAGS…: `dronedar-train synth --out OUT FLAGS…`, unless
# OUT.done says an earlier run finished it. synth writes OUT/synth.json
# first, so only the marker beside OUT tells a finished root from an
# interrupted one, which is generated again from scratch. The trainer binary
# is $T (default target/release/dronedar-train), built by the caller.
set -euo pipefail
out=$1
shift
[ -f "$out.done" ] && exit 0
T=${T:-$(dirname "$0")/../target/release/dronedar-train}
[ -x "$T" ] || { echo "synth-once.sh: build $T first (cargo build --release -p dronedar-trainer)" >&2; exit 1; }
rm -rf "$out"
"$T" synth --out "$out" "$@"
touch "$out.done"

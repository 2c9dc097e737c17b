#!/usr/bin/env bash
# Generates the evaluation roots of docs/shifted/ under WORK_DIR (default
# /tmp/dd_shifted); roots already there are kept. Shared by
# scripts/shifted-eval.sh and scripts/ranger-eval.sh, so both score models on
# the same frames. About 9 minutes on 2 cores. The caller builds the trainer
# (the same binary the caller trains with).
#   classic/      the original generator, seed 2026: the previous default's
#                 (and DroneRanger's) training set; its test split is their own
#                 distribution
#   families/     --families: training families only in train/val/test, and
#                 families/shifted/{val,test}: 30 flights of held-out families
#                 (airframe, background, lighting, sensor and camera all unseen)
#   own-camera/   --families --fixed-camera: every flight at the previous
#                 default's camera (1920×1080, 50° HFOV); own-camera/shifted/
#                 holds out airframe, background, lighting and sensor families
set -euo pipefail
cd "$(dirname "$0")/.."
W=${1:-/tmp/dd_shifted}
mkdir -p "$W"
T=./target/release/dronedar-train
[ -x "$T" ] || { echo "shifted-data.sh: build $T first (cargo build --release -p dronedar-trainer)" >&2; exit 1; }
# synth writes synth.json first, so a marker beside each root says that it
# finished; an interrupted root is generated again from scratch.
gen() { # name, synth flags…
  local name=$1
  shift
  [ -f "$W/$name.done" ] && return
  rm -rf "${W:?}/$name"
  $T synth --out "$W/$name" "$@"
  touch "$W/$name.done"
}
gen classic --seed 2026 --flights 40 --frames-per-flight 50
gen families --families --seed 2026 --flights 40 --frames-per-flight 20 --shifted-flights 30
gen own-camera --families --fixed-camera --seed 2027 --flights 20 --frames-per-flight 20 --shifted-flights 24

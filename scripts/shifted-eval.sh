#!/usr/bin/env bash
# Reproduces docs/shifted/: the shipped ONNX models scored by
# `dronedar-train eval` (onnxruntime, the server's preprocessing) on
# in-distribution and shifted test splits, each with the pinhole row, and the
# box-noise sweep (0 / 5 / 10 / 20 % edge jitter).
#
#   bash scripts/shifted-eval.sh [WORK_DIR]     # about 25 minutes on 2 cores
#
# Data (generated, never committed), under WORK_DIR (default /tmp/dd_shifted):
#   classic/      the original generator, exactly the shipped model's training
#                 set (seed 2026); its test split is the model's own distribution
#   families/     --families: training families only in train/val/test, and
#                 families/shifted/{val,test}: 30 flights of held-out families
#                 (airframe, background, lighting, sensor and camera all unseen)
#   own-camera/   --families --fixed-camera: every flight at the shipped model's
#                 camera (1920×1080, 50° HFOV); own-camera/shifted/ holds out
#                 airframe, background, lighting and sensor families only
set -euo pipefail
cd "$(dirname "$0")/.."
W=${1:-/tmp/dd_shifted}
OUT=docs/shifted

make setup
export ORT_DYLIB_PATH="$PWD/.cache/onnxruntime/1.31.1/cpu/libonnxruntime.so.1.31.1"
cargo build --release -p dronedar-trainer
T=./target/release/dronedar-train

[ -d "$W/classic" ] || $T synth --out "$W/classic" --seed 2026 --flights 40 --frames-per-flight 50
[ -d "$W/families" ] || $T synth --out "$W/families" --families --seed 2026 \
  --flights 40 --frames-per-flight 20 --shifted-flights 30
[ -d "$W/own-camera" ] || $T synth --out "$W/own-camera" --families --fixed-camera --seed 2027 \
  --flights 20 --frames-per-flight 20 --shifted-flights 24

# The pinhole row's span prior is the shipped model's: the mean span of its
# training split (classic/train), the same 0.3984 m pinhole-hfov50.onnx holds.
# Its focal length is each frame's true one (metadata focal_px).
SPAN=0.3984
MODELS=(--model models/dronedar-paper-r18-220.onnx --model models/pinhole-hfov50.onnx)
for set in classic families families/shifted own-camera own-camera/shifted; do
  name=${set//\//-}
  $T eval "${MODELS[@]}" "$W/$set" --split test --span-m "$SPAN" \
    --box-noise 0,0.05,0.1,0.2 --seed 2026 --quiet --out "$OUT/$name"
done

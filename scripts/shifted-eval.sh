#!/usr/bin/env bash
# Reproduces docs/shifted/: the shipped ONNX models scored by
# `dronedar-train eval` (onnxruntime, the server's preprocessing) on
# in-distribution and shifted test splits, each with the pinhole row, and the
# box-noise sweep (0 / 5 / 10 / 20 % edge jitter).
#
#   bash scripts/shifted-eval.sh [WORK_DIR]     # about 25 minutes on 2 cores
#
# Data (generated, never committed): scripts/shifted-data.sh's roots under
# WORK_DIR (default /tmp/dd_shifted): classic/, families/ (with
# families/shifted/) and own-camera/ (with own-camera/shifted/).
set -euo pipefail
cd "$(dirname "$0")/.."
W=${1:-/tmp/dd_shifted}
OUT=docs/shifted

make setup
export ORT_DYLIB_PATH="$PWD/.cache/onnxruntime/1.31.1/cpu/libonnxruntime.so.1.31.1"
cargo build --release -p dronedar-trainer
T=./target/release/dronedar-train

bash scripts/shifted-data.sh "$W"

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

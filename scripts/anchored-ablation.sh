#!/usr/bin/env bash
# The first anchored-head ablation (docs/anchored/): paper-style head with box
# norm vs the anchored head (Huber in feet, Huber in log range, with
# photometric augmentation and box jitter), ResNet-18 from scratch vs
# EfficientNet-Lite0 from ImageNet, each exported to ONNX and scored by
# `dronedar-train eval` on the in-distribution and the shifted test splits
# beside the pinhole (true focal length, the training split's mean span).
#
#   bash scripts/anchored-ablation.sh [WORK_DIR]   # about 70 minutes on 2 cores
#
# Small on purpose (the family set of scripts/shifted-eval.sh: 558 training
# samples, 64² crops, 12 epochs), so one session can run it; the new default
# wants the ≥ 6,000-frame set of docs/anchored/README.md.
#
# Epochs are selected on the *shifted* validation split: the cache is made
# from a root whose val/ is families/shifted/val (symlinks), so the best
# checkpoint and the σ scale are chosen on held-out families, never on the
# shifted test split that the table reports.
set -euo pipefail
cd "$(dirname "$0")/.."
W=${1:-/tmp/dd_shifted}
OUT=docs/anchored
SPAN=0.526   # mean span of the families' training split (synth.json airframes, as flown)

make setup
bash scripts/efficientnet-lite0.sh >/dev/null
export ORT_DYLIB_PATH="$PWD/.cache/onnxruntime/1.31.1/cpu/libonnxruntime.so.1.31.1"
cargo build --release -p dronedar-trainer
T=./target/release/dronedar-train
FAM="$W/families"
bash scripts/shifted-data.sh "$W" families

MIX="$W/anchored-mix"
mkdir -p "$MIX/metadata"
ln -sfn "$FAM/train" "$MIX/train"
ln -sfn "$FAM/shifted/val" "$MIX/val"
ln -sfn "$FAM/test" "$MIX/test"
ln -sfn "$FAM/metadata/train" "$MIX/metadata/train"
ln -sfn "$FAM/shifted/metadata/val" "$MIX/metadata/val"
ln -sfn "$FAM/metadata/test" "$MIX/metadata/test"
[ -f "$MIX/prep/crops_64.ddc" ] || $T prepare "$MIX" --out "$MIX/prep" --size 64 --box-features angular_size

INIT=.cache/efficientnet-lite0/efficientnet-lite0.safetensors
COMMON=(--cache "$MIX/prep/crops_64.ddc" --epochs 12 --batch-size 16 --uncertainty --box-norm --quiet)
run() {
  local name=$1; shift
  [ -f "$MIX/runs/$name/summary.json" ] || $T train --run "$MIX/runs/$name" "${COMMON[@]}" "$@"
  [ -f "$MIX/onnx/$name.onnx" ] || { mkdir -p "$MIX/onnx"; $T export --run "$MIX/runs/$name" --out "$MIX/onnx/$name.onnx"; }
}
run boxnorm --arch resnet18
run anch-huber --arch resnet18 --anchored
run anch-log --arch resnet18 --anchored --loss log
run anch-aug --arch resnet18 --anchored --augment --box-jitter 0.05,0.08
run effnet-anch-aug --arch efficientnet-lite0 --init "$INIT" --anchored --augment --box-jitter 0.05,0.08

MODELS=()
for m in boxnorm anch-huber anch-log anch-aug effnet-anch-aug; do MODELS+=(--model "$MIX/onnx/$m.onnx"); done
$T eval "${MODELS[@]}" "$FAM" --split test --span-m "$SPAN" --seed 2026 --quiet --out "$OUT/in-distribution"
$T eval "${MODELS[@]}" "$FAM/shifted" --split test --span-m "$SPAN" --seed 2026 --quiet --out "$OUT/shifted"

#!/usr/bin/env bash
# DroneRanger (the paper's baseline) as docs/training/ trains it, judged on
# frames it was not made from: trained at 512² on the classic generator's
# training split, exported to ONNX, then scored by `dronedar-train eval`
# (onnxruntime, the server's preprocessing) beside the previous default
# (models/dronedar-paper-r18-220.onnx, the same data at 220²) and the pinhole
# on the classic test split and on the two shifted ones of docs/shifted/, with
# the box-noise sweep. Writes docs/training/shifted/.
#
#   bash scripts/ranger-eval.sh [WORK_DIR]   # about an hour on 2 cores, most of it the training
#
# Finished steps are skipped when run again; an interrupted training goes on
# with --resume. WORK_DIR (default /tmp/dd_shifted) holds scripts/shifted-data.sh's
# roots, the 512² crop cache (1.5 GB), the run and the exported model.
set -euo pipefail
cd "$(dirname "$0")/.."
W=${1:-/tmp/dd_shifted}
EPOCHS=${EPOCHS:-6}
OUT=docs/training/shifted

make setup
export ORT_DYLIB_PATH="$PWD/.cache/onnxruntime/1.31.1/cpu/libonnxruntime.so.1.31.1"
cargo build --release -p dronedar-trainer --features x86-v4
T=./target/release/dronedar-train
bash scripts/shifted-data.sh "$W"

P=$W/prep_ranger
R=$W/runs/ranger-512
M=$W/models/ranger-512.onnx
[ -f "$P/crops_512.ddc" ] || $T prepare "$W/classic" --out "$P" --size 512
if [ ! -f "$R/summary.json" ]; then
  if [ -d "$R" ]; then resume=--resume; else resume=; fi
  $T train --cache "$P/crops_512.ddc" --run "$R" --arch ranger --epochs "$EPOCHS" \
    --batch-size 16 --seed 2026 $resume --quiet
fi
mkdir -p "$W/models"
[ -f "$M" ] || $T export --run "$R" --out "$M" --name dronedar-ranger-512 --version 0.1.0 \
  --cache "$P/crops_512.ddc"

# The pinhole row's span is the classic training split's mean, as in docs/shifted/.
SPAN=0.3984
MODELS=(--model "$M" --model models/dronedar-paper-r18-220.onnx)
for set in classic own-camera/shifted families/shifted; do
  $T eval "${MODELS[@]}" "$W/$set" --split test --span-m "$SPAN" \
    --box-noise 0,0.05,0.1,0.2 --seed 2026 --quiet --out "$OUT/${set//\//-}"
done
cp "$R/metrics.jsonl" "$R/config.toml" "$OUT/"

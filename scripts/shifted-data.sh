#!/usr/bin/env bash
# Generates the evaluation roots of docs/shifted/ under WORK_DIR (default
# /tmp/dd_shifted): all three, or the ones named after it; roots already
# there are kept (scripts/synth-once.sh). Shared by shifted-eval.sh,
# ranger-eval.sh, tracker-grade-eval.sh and anchored-ablation.sh, so all of
# them score models on the same frames. About 9 minutes on 2 cores for all
# three. The caller builds the trainer (the binary it trains with).
#
#   bash scripts/shifted-data.sh [WORK_DIR [classic|families|own-camera …]]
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
shift || true
if [ $# -gt 0 ]; then ROOTS=("$@"); else ROOTS=(classic families own-camera); fi
mkdir -p "$W"
for root in "${ROOTS[@]}"; do
  case $root in
    classic) flags=(--seed 2026 --flights 40 --frames-per-flight 50) ;;
    families) flags=(--families --seed 2026 --flights 40 --frames-per-flight 20 --shifted-flights 30) ;;
    own-camera) flags=(--families --fixed-camera --seed 2027 --flights 20 --frames-per-flight 20
      --shifted-flights 24) ;;
    *) echo "shifted-data.sh: unknown root $root (classic, families, own-camera)" >&2; exit 1 ;;
  esac
  bash scripts/synth-once.sh "$W/$root" "${flags[@]}"
done

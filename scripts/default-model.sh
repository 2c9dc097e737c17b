#!/usr/bin/env bash
# The candidates for the anchored default model and the ablation that picks
# one (docs/default-model/): trained on the ≥ 6,000-frame families set,
# epochs and the σ scale chosen on the *shifted* validation split (1,050
# samples, 35 flights of held-out families), scored by `dronedar-train eval`
# on the in-distribution and shifted test splits beside the pinhole (true
# focal length, the training split's mean span) and the old default.
#
#   bash scripts/default-model.sh [WORK_DIR]
#
# Idempotent: each step is skipped when its output exists, so an
# interrupted run goes on where it stopped. On 2 cores: the set ≈ 45 min,
# each DroneRanger run ≈ 4 min, ResNet-18 ≈ 7 min and EfficientNet-Lite0
# ≈ 6 min per epoch (3 epochs each).
# STEPS="synth prepare ranger r18 effnet eval" (the default) picks stages;
# STEPS=ship then exports the chosen candidate as models/dronedar-anchored-2.1.0.onnx
# (the default until issue 30's span-trained model, scripts/span-model.sh);
# STEPS="wide-synth wide-prepare wide-train wide-eval" retrains the
# EfficientNet candidates with a three times wider shifted validation split;
# STEPS=oracle writes the span-oracle pinhole tables; STEPS=bound trains and
# scores the shipped recipe with a ×1.5 bound, STEPS=rscale with range-scale
# augmentation, STEPS=blind with a correction blind to the box's shape,
# STEPS=probe what sets the correction (scripts/correction-probe.py).
set -euo pipefail
cd "$(dirname "$0")/.."
W=${1:-/tmp/dd_default}
OUT=docs/default-model
STEPS=${STEPS:-synth prepare ranger r18 effnet eval}
has() { [[ " $STEPS " == *" $1 "* ]]; }

make setup >/dev/null
export ORT_DYLIB_PATH="$PWD/.cache/onnxruntime/1.31.1/cpu/libonnxruntime.so.1.31.1"
# T=path uses a trainer binary built elsewhere (one that a rebuild of
# target/ cannot change under a long run).
if [ -z "${T:-}" ]; then
  cargo build --release -p dronedar-trainer
  T=./target/release/dronedar-train
fi
FAM="$W/families"
if has synth; then
  # 300 flights × 30 frames: 210 training flights (6,300 frames), 45
  # validation and 45 test flights of the training families; 70 shifted
  # flights (35 val, 35 test). Cameras 20–90° HFOV, 720p–4K (the families).
  T=$T bash scripts/synth-once.sh "$FAM" --families --seed 2031 --flights 300 \
    --frames-per-flight 30 --shifted-flights 70
fi

# Training flights, the *shifted* validation split (for epochs and the σ
# scale), the in-distribution test split: the shifted test split is never
# in a cache.
MIX="$W/mix"
mkdir -p "$MIX/metadata"
ln -sfn "$FAM/train" "$MIX/train"
ln -sfn "$FAM/shifted/val" "$MIX/val"
ln -sfn "$FAM/test" "$MIX/test"
ln -sfn "$FAM/metadata/train" "$MIX/metadata/train"
ln -sfn "$FAM/shifted/metadata/val" "$MIX/metadata/val"
ln -sfn "$FAM/metadata/test" "$MIX/metadata/test"
CACHE="$MIX/prep/crops_64.ddc"
if has prepare && [ ! -f "$CACHE" ]; then
  $T prepare "$MIX" --out "$MIX/prep" --size 64 --box-features angular_size
fi

# RUN_SEED=N (default 2031) trains a run with another seed.
COMMON=(--cache "$CACHE" --batch-size 16 --quiet)
run() {
  local name=$1; shift
  if [ ! -f "$MIX/runs/$name/summary.json" ]; then
    /usr/bin/time -f "$name: %e s wall, %M KiB peak RSS" -a -o "$MIX/times.txt" \
      $T train --run "$MIX/runs/$name" "${COMMON[@]}" --seed "${RUN_SEED:-2031}" "$@"
  fi
  # --cache: test figures into the metadata, σ scale refitted on the
  # (shifted) validation split.
  [ -f "$MIX/onnx/$name.onnx" ] || $T export --run "$MIX/runs/$name" --out "$MIX/onnx/$name.onnx" --cache "$CACHE"
  MODELS+=(--model "$MIX/onnx/$name.onnx")
}
MODELS=(--model models/dronedar-paper-r18-220.onnx)
if has ranger; then
  run ranger-paper --arch ranger --epochs 12 --uncertainty
  run ranger-boxnorm --arch ranger --epochs 12 --uncertainty --box-norm
  run ranger-anch-huber --arch ranger --epochs 12 --uncertainty --box-norm --anchored
  run ranger-anch-log --arch ranger --epochs 12 --uncertainty --box-norm --anchored --loss log
  run ranger-anch-log-b1.5 --arch ranger --epochs 12 --uncertainty --box-norm --anchored --loss log --anchor-bound 0.405465
  run ranger-anch-log-blind --arch ranger --epochs 12 --uncertainty --box-norm --anchored --loss log --size-blind
  run ranger-anch-log-aug --arch ranger --epochs 12 --uncertainty --box-norm --anchored --loss log \
    --augment --box-jitter 0.05,0.08
fi
if has r18; then
  run r18-anch-log --arch resnet18 --epochs 3 --uncertainty --box-norm --anchored --loss log
fi
if has effnet; then
  bash scripts/efficientnet-lite0.sh >/dev/null
  run effnet-anch-log --arch efficientnet-lite0 --init .cache/efficientnet-lite0/efficientnet-lite0.safetensors \
    --epochs 3 --uncertainty --box-norm --anchored --loss log
  run effnet-anch-log-aug --arch efficientnet-lite0 --init .cache/efficientnet-lite0/efficientnet-lite0.safetensors \
    --epochs 2 --uncertainty --box-norm --anchored --loss log --augment --box-jitter 0.05,0.08
fi

# A wider shifted validation split (the `wide` steps): the 35 shifted val
# flights above plus the val half of 140 more shifted flights of 15 frames
# from another seed (70 flights, 1,050 frames, ≈ 7 min), so that the best
# epoch and the σ scale rest on 105 held-out-family flights instead of 35
# (with 35, the σ fitted to 68.3 % on val held 84.6 % of the shifted test
# split). Same training flights, same in-distribution test split; the
# shifted test split stays out of every cache.
EXTRA="$W/extra"
if has wide-synth; then
  T=$T bash scripts/synth-once.sh "$EXTRA" --families --seed 4049 --flights 1 \
    --frames-per-flight 15 --shifted-flights 140
fi
WIDE="$W/mix-wide"
if has wide-prepare && [ ! -f "$WIDE/prep/crops_64.ddc" ]; then
  rm -rf "$WIDE"
  mkdir -p "$WIDE/val" "$WIDE/metadata/val"
  ln -sfn "$FAM/train" "$WIDE/train"
  ln -sfn "$FAM/test" "$WIDE/test"
  ln -sfn "$FAM/metadata/train" "$WIDE/metadata/train"
  ln -sfn "$FAM/metadata/test" "$WIDE/metadata/test"
  # Both sets name their shifted flights by the same dates, so the extra
  # flights' date folders are linked under a prefix of their own.
  for src in "$FAM/shifted" "$EXTRA/shifted"; do
    tag=$([ "$src" = "$FAM/shifted" ] && echo "" || echo "9")
    for d in "$src"/val/*/; do
      ln -sfn "$d" "$WIDE/val/$tag$(basename "$d")"
    done
    for m in "$src"/metadata/val/*.csv; do
      ln -sfn "$m" "$WIDE/metadata/val/$tag$(basename "$m")"
    done
  done
  $T prepare "$WIDE" --out "$WIDE/prep" --size 64 --box-features angular_size
fi
WIDE_CACHE="$WIDE/prep/crops_64.ddc"
wide_run() {
  local name=$1; shift
  if [ ! -f "$WIDE/runs/$name/summary.json" ]; then
    /usr/bin/time -f "$name: %e s wall, %M KiB peak RSS" -a -o "$WIDE/times.txt" \
      $T train --run "$WIDE/runs/$name" --cache "$WIDE_CACHE" --batch-size 16 --seed 2031 --quiet "$@"
  fi
  [ -f "$WIDE/onnx/$name.onnx" ] || $T export --run "$WIDE/runs/$name" --out "$WIDE/onnx/$name.onnx" --cache "$WIDE_CACHE"
  WIDE_MODELS+=(--model "$WIDE/onnx/$name.onnx")
}
WIDE_MODELS=(--model "$MIX/onnx/effnet-anch-log-aug.onnx")
if has wide-train; then
  bash scripts/efficientnet-lite0.sh >/dev/null
  EFF=(--arch efficientnet-lite0 --init .cache/efficientnet-lite0/efficientnet-lite0.safetensors
    --epochs 2 --uncertainty --box-norm --anchored --loss log --augment --box-jitter 0.05,0.08)
  wide_run wide-effnet-anch-log-aug "${EFF[@]}"
  wide_run wide-effnet-anch-log-aug-blind "${EFF[@]}" --size-blind
fi
if has wide-eval; then
  mkdir -p "$OUT/wide"
  SPAN=$(python3 -c 'import json,sys; print(json.load(open(sys.argv[1]))["span_m"])' "$OUT/in-distribution/summary.json")
  $T eval "${WIDE_MODELS[@]}" "$FAM" --split test --seed 2031 --quiet --out "$OUT/wide/in-distribution"
  $T eval "${WIDE_MODELS[@]}" "$FAM/shifted" --split test --span-m "$SPAN" --seed 2031 --quiet \
    --box-noise 0,0.05,0.1,0.2 --out "$OUT/wide/shifted"
  $T eval "${WIDE_MODELS[@]}" "$WIDE" --split val --span-m "$SPAN" --seed 2031 --quiet \
    --out "$OUT/wide/shifted-val"
  cp "$WIDE/times.txt" "$OUT/wide/train-times.txt"
fi

# The shipped recipe with the correction bounded by ×1.5 instead of ×3
# (docs/default-model/bound/): does a tighter bound stop the short answers
# beyond 300 ft on new airframes? Scored beside the shipped default.
if has bound; then
  bash scripts/efficientnet-lite0.sh >/dev/null
  MODELS=(--model "$MIX/onnx/effnet-anch-log-aug.onnx")
  run effnet-anch-log-aug-b1.5 --arch efficientnet-lite0 \
    --init .cache/efficientnet-lite0/efficientnet-lite0.safetensors --epochs 2 --uncertainty \
    --box-norm --anchored --loss log --augment --box-jitter 0.05,0.08 --anchor-bound 0.405465
  SPAN=$(python3 -c 'import json,sys; print(json.load(open(sys.argv[1]))["span_m"])' "$OUT/in-distribution/summary.json")
  $T eval "${MODELS[@]}" "$MIX" --split val --span-m "$SPAN" --seed 2031 --quiet --out "$OUT/bound/shifted-val"
  $T eval "${MODELS[@]}" "$FAM" --split test --seed 2031 --quiet --out "$OUT/bound/in-distribution"
  $T eval "${MODELS[@]}" "$FAM/shifted" --split test --span-m "$SPAN" --seed 2031 --quiet \
    --box-noise 0,0.05,0.1,0.2 --out "$OUT/bound/shifted"
  grep '^effnet-anch-log-aug-b1.5:' "$MIX/times.txt" >"$OUT/bound/train-times.txt"
fi

# The shipped recipe with range-scale augmentation (docs/default-model/
# range-scale/): training samples moved to up to 4 times their range, with
# probability 0.5 or 1 (P = 1 and the baseline also with a second seed), so
# that box size stops telling which airframe it is (the shipped model
# shortens every tiny box: right for the training families' smallest
# airframes, wrong for new ones). Scored beside the shipped default; the
# shifted validation split decides.
if has rscale; then
  bash scripts/efficientnet-lite0.sh >/dev/null
  # The 2.0.0 default: the run effnet-anch-log-aug as STEPS=effnet exported it.
  MODELS=(--model "$MIX/onnx/effnet-anch-log-aug.onnx")
  RS=(--arch efficientnet-lite0 --init .cache/efficientnet-lite0/efficientnet-lite0.safetensors
    --epochs 2 --uncertainty --box-norm --anchored --loss log --augment --box-jitter 0.05,0.08)
  # Three trainings share the 2 cores, one thread each; the rerun is the
  # shipped recipe trained by the same binary, the baseline of the two.
  pids=()
  (export RAYON_NUM_THREADS=1; run effnet-anch-log-aug-rerun "${RS[@]}") & pids+=($!)
  (export RAYON_NUM_THREADS=1; run effnet-anch-log-aug-rs0.5x4 "${RS[@]}" --range-scale 0.5,4) & pids+=($!)
  (export RAYON_NUM_THREADS=1; run effnet-anch-log-aug-rs1x4 "${RS[@]}" --range-scale 1,4) & pids+=($!)
  for p in "${pids[@]}"; do wait "$p"; done
  # The same two recipes with another seed: how far apart two trainings of
  # one recipe land, against which the differences above are read.
  pids=()
  (export RAYON_NUM_THREADS=1 RUN_SEED=2032; run effnet-anch-log-aug-rerun-s2032 "${RS[@]}") & pids+=($!)
  (export RAYON_NUM_THREADS=1 RUN_SEED=2032; run effnet-anch-log-aug-rs1x4-s2032 "${RS[@]}" --range-scale 1,4) & pids+=($!)
  for p in "${pids[@]}"; do wait "$p"; done
  for n in effnet-anch-log-aug-rerun effnet-anch-log-aug-rs0.5x4 effnet-anch-log-aug-rs1x4 \
    effnet-anch-log-aug-rerun-s2032 effnet-anch-log-aug-rs1x4-s2032; do
    MODELS+=(--model "$MIX/onnx/$n.onnx")
  done
  R="$OUT/range-scale"
  SPAN=$(python3 -c 'import json,sys; print(json.load(open(sys.argv[1]))["span_m"])' "$OUT/in-distribution/summary.json")
  $T eval "${MODELS[@]}" "$MIX" --split val --span-m "$SPAN" --seed 2031 --quiet --out "$R/shifted-val"
  $T eval "${MODELS[@]}" "$FAM" --split test --seed 2031 --quiet --out "$R/in-distribution"
  $T eval "${MODELS[@]}" "$FAM/shifted" --split test --span-m "$SPAN" --seed 2031 --quiet \
    --box-noise 0,0.05,0.1,0.2 --out "$R/shifted"
  # The second shifted test split of docs/shifted/ and docs/tracker-grade.md
  # (30 flights of the same held-out families, seed 2026), on which the
  # shipped default is worse than the pinhole.
  T=$T bash scripts/shifted-data.sh "$W/small" families
  $T eval "${MODELS[@]}" "$W/small/families/shifted" --split test --span-m "$SPAN" --seed 2031 \
    --quiet --out "$R/small-shifted"
  grep -E '^effnet-anch-log-aug-(rs|rerun)' "$MIX/times.txt" >"$R/train-times.txt"
  for d in shifted-val in-distribution shifted small-shifted; do
    python3 scripts/error-by-box-size.py "$R/$d" >"$R/$d/error-by-box-size.md"
  done
fi

# The shipped recipe with the correction blind to the box's shape
# (docs/default-model/blind/): on the training families the flattest boxes
# are the quadcopters, the smallest airframes, so the shipped model reads a
# flat box as "small, nearer", and both new families have flat boxes: the
# fixed wings (larger than the prior) are answered short. `--aspect-blind`
# lets the correction see the box's area but not its aspect (seeds 2031 and
# 2032); with `--size-blind` too it sees no box feature. Scored beside the
# shipped default and the two reruns of its recipe (STEPS=rscale), by split
# and by airframe family; then two more seeds of the aspect-blind recipe.
if has blind; then
  bash scripts/efficientnet-lite0.sh >/dev/null
  # The 2.0.0 default: the run effnet-anch-log-aug as STEPS=effnet exported it.
  MODELS=(--model "$MIX/onnx/effnet-anch-log-aug.onnx")
  BL=(--arch efficientnet-lite0 --init .cache/efficientnet-lite0/efficientnet-lite0.safetensors
    --epochs 2 --uncertainty --box-norm --anchored --loss log --augment --box-jitter 0.05,0.08)
  pids=()
  (export RAYON_NUM_THREADS=1; run effnet-anch-log-aug-aspblind "${BL[@]}" --aspect-blind) & pids+=($!)
  (export RAYON_NUM_THREADS=1 RUN_SEED=2032; run effnet-anch-log-aug-aspblind-s2032 "${BL[@]}" --aspect-blind) & pids+=($!)
  (export RAYON_NUM_THREADS=1; run effnet-anch-log-aug-boxblind "${BL[@]}" --aspect-blind --size-blind) & pids+=($!)
  for p in "${pids[@]}"; do wait "$p"; done
  # Two more seeds of the aspect-blind recipe: how often a training leaves
  # the new airframes to geometry, as 2031 does and 2032 does not.
  pids=()
  for seed in 2033 2034; do
    (export RAYON_NUM_THREADS=1 RUN_SEED=$seed; run "effnet-anch-log-aug-aspblind-s$seed" "${BL[@]}" --aspect-blind) & pids+=($!)
  done
  for p in "${pids[@]}"; do wait "$p"; done
  for n in effnet-anch-log-aug-rerun effnet-anch-log-aug-rerun-s2032 effnet-anch-log-aug-aspblind \
    effnet-anch-log-aug-aspblind-s2032 effnet-anch-log-aug-aspblind-s2033 \
    effnet-anch-log-aug-aspblind-s2034 effnet-anch-log-aug-boxblind; do
    [ -f "$MIX/onnx/$n.onnx" ] || { echo "$MIX/onnx/$n.onnx missing (STEPS=rscale trains the reruns)" >&2; exit 1; }
    MODELS+=(--model "$MIX/onnx/$n.onnx")
  done
  B="$OUT/blind"
  SPAN=$(python3 -c 'import json,sys; print(json.load(open(sys.argv[1]))["span_m"])' "$OUT/in-distribution/summary.json")
  $T eval "${MODELS[@]}" "$MIX" --split val --span-m "$SPAN" --seed 2031 --quiet --out "$B/shifted-val"
  $T eval "${MODELS[@]}" "$FAM" --split test --seed 2031 --quiet --out "$B/in-distribution"
  $T eval "${MODELS[@]}" "$FAM/shifted" --split test --span-m "$SPAN" --seed 2031 --quiet \
    --box-noise 0,0.05,0.1,0.2 --out "$B/shifted"
  T=$T bash scripts/shifted-data.sh "$W/small" families
  $T eval "${MODELS[@]}" "$W/small/families/shifted" --split test --span-m "$SPAN" --seed 2031 \
    --quiet --out "$B/small-shifted"
  grep -E '^effnet-anch-log-aug-(aspblind|boxblind)' "$MIX/times.txt" >"$B/train-times.txt"
  for d in shifted-val in-distribution shifted small-shifted; do
    python3 scripts/error-by-box-size.py "$B/$d" --by family >"$B/$d/error-by-family.md"
    python3 scripts/error-by-box-size.py "$B/$d" >"$B/$d/error-by-box-size.md"
  done
fi

# What sets the correction, and whether anything in a model knows a new
# airframe when it sees one (docs/default-model/blind/probe-*.md): the
# previous default (2.0.0, the run effnet-anch-log-aug, with its recipe's
# two reruns as an ensemble) and the two aspect-blind models (2.1.0 is the
# first), probed on the training
# cache and on caches of both shifted splits (val and test; only the probe
# reads them, never a training run).
if has probe; then
  mkdir -p "$OUT/blind"
  for s in shifted small; do
    root="$FAM/shifted"; [ "$s" = small ] && root="$W/small/families/shifted"
    [ -f "$W/probe/$s/crops_64.ddc" ] || $T prepare "$root" --out "$W/probe/$s" --size 64 --box-features angular_size
  done
  PR=(--train "$CACHE" "mix=$CACHE" "shifted=$W/probe/shifted/crops_64.ddc" "small=$W/probe/small/crops_64.ddc")
  bash scripts/correction-probe.sh "$MIX/onnx/effnet-anch-log-aug.onnx" "${PR[@]}" \
    --ensemble "$MIX/onnx/effnet-anch-log-aug-rerun.onnx" "$MIX/onnx/effnet-anch-log-aug-rerun-s2032.onnx" \
    >"$OUT/blind/probe-effnet-anch-log-aug.md"
  # Each aspect-blind seed with the other three as its ensemble.
  AB=(effnet-anch-log-aug-aspblind effnet-anch-log-aug-aspblind-s2032
    effnet-anch-log-aug-aspblind-s2033 effnet-anch-log-aug-aspblind-s2034)
  for n in "${AB[@]}"; do
    others=()
    for m in "${AB[@]}"; do [ "$m" = "$n" ] || others+=("$MIX/onnx/$m.onnx"); done
    bash scripts/correction-probe.sh "$MIX/onnx/$n.onnx" "${PR[@]}" --ensemble "${others[@]}" \
      >"$OUT/blind/probe-$n.md"
  done
fi

# The pinhole told each flight's true span (docs/default-model/oracle/):
# how much of the pinhole's error is the unknown span.
if has oracle; then
  mkdir -p "$OUT/oracle"
  python3 scripts/pinhole-oracle.py "$FAM" >"$OUT/oracle/in-distribution-test.md"
  python3 scripts/pinhole-oracle.py "$FAM/shifted" --span-m 0.509 >"$OUT/oracle/shifted-test.md"
  python3 scripts/pinhole-oracle.py "$FAM/shifted" --split val --span-m 0.509 >"$OUT/oracle/shifted-val.md"
  python3 scripts/pinhole-oracle.py "$EXTRA/shifted" --split val --span-m 0.509 >"$OUT/oracle/extra-shifted-val.md"
fi

if has eval; then
  mkdir -p "$OUT"
  $T eval "${MODELS[@]}" "$FAM" --split test --seed 2031 --quiet --out "$OUT/in-distribution"
  SPAN=$(python3 -c 'import json,sys; print(json.load(open(sys.argv[1]))["span_m"])' "$OUT/in-distribution/summary.json")
  $T eval "${MODELS[@]}" "$FAM/shifted" --split test --span-m "$SPAN" --seed 2031 --quiet \
    --box-noise 0,0.05,0.1,0.2 --out "$OUT/shifted"
  python3 scripts/error-by-box-size.py "$OUT/shifted" --by family >"$OUT/shifted/error-by-family.md"
  cp "$MIX/times.txt" "$OUT/train-times.txt"
fi

# The 2.1.0 default (models/dronedar-anchored-2.1.0.onnx): the candidate with
# the lowest shifted-validation MAE (docs/default-model/README.md), with its
# name, version and dataset in the metadata, and the shifted validation split
# scored on its own. The shipped file is `dronedar-train declare-span` of this
# export (models/README.md), which this step does not run.
if has ship; then
  # 2.0.0 was the run effnet-anch-log-aug (STEPS=effnet), exported the
  # same way; 2.1.0 is the aspect-blind run of STEPS=blind, the lowest
  # shifted-validation MAE of every candidate (docs/default-model/README.md).
  $T export --run "$MIX/runs/effnet-anch-log-aug-aspblind" --out models/dronedar-anchored-2.1.0.onnx \
    --name dronedar-effnet-anchored-synthetic --version 2.1.0 \
    --dataset "synthetic style families: dronedar-train synth --families --seed 2031 --flights 300 --frames-per-flight 30 --shifted-flights 70; validation = the shifted (held-out families) val split" \
    --cache "$CACHE"
  SPAN=$(python3 -c 'import json,sys; print(json.load(open(sys.argv[1]))["span_m"])' "$OUT/in-distribution/summary.json")
  $T eval --model models/dronedar-anchored-2.1.0.onnx "$FAM/shifted" --split val --span-m "$SPAN" --seed 2031 \
    --quiet --out "$OUT/shifted-val"
fi

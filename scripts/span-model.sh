#!/usr/bin/env bash
# Issue 30's measurements and the shipped default: the 2.1.0 default
# (models/dronedar-anchored-2.1.0.onnx) and a candidate trained with
# a known span (`train --span-prior sample`), each scored by `dronedar-train
# eval` with no span, the class table's spans and each drone's true span
# (`--span none|class|sample`, as the server answers a detection without a
# span, with a class_id, with span_m), beside the pinhole told the same, on
# the in-distribution, shifted and unseen-class test splits.
#
#   bash scripts/span-model.sh [WORK_DIR]
#
# STEPS="synth prepare train eval" (the default) picks stages; each is
# skipped when its output exists; STEPS=ship writes models/dronedar-default.onnx
# (below). On 2 cores: the set ≈ 27 min (1,592 s),
# training ≈ 2.2 min an epoch (4 epochs: 529 s), the 18 evaluations ≈ 11 s
# each. T=path uses a trainer binary built elsewhere. Tables land in WORK_DIR/eval/<model>/<split>-<span>/ and
# the summary (every figure of the model card's "Told the span") is printed
# by scripts/span-table.py at the end.
set -euo pipefail
cd "$(dirname "$0")/.."
W=${1:-/tmp/dd_span}
STEPS=${STEPS:-synth prepare train eval}
has() { [[ " $STEPS " == *" $1 "* ]]; }

make setup >/dev/null
export ORT_DYLIB_PATH="$PWD/.cache/onnxruntime/1.31.1/cpu/libonnxruntime.so.1.31.1"
if [ -z "${T:-}" ]; then
  cargo build --release -p dronedar-trainer
  T=./target/release/dronedar-train
fi
CLASSES=models/synthetic-classes.toml
# The prior a span-trained model answers with when nothing says the size: a
# DJI Phantom 4 tip to tip (DJI's published 350 mm diagonal wheelbase plus
# one 9.45-inch, 240 mm propeller), a common small quadcopter; not the
# training mix's mean (0.857 m on this set, 36 % of its training samples
# wings).
PRIOR_SPAN_M=${PRIOR_SPAN_M:-0.59}

SET="$W/set"
if has synth; then
  # 260 flights × 24 frames (182 training flights, 4,368 frames; 39 val, 39
  # test), 60 shifted flights (three held-out models in every trained class,
  # backgrounds, sensors, cameras), 20 flights of the unseen class.
  T=$T bash scripts/synth-once.sh "$SET" --families --seed 3030 --flights "${FLIGHTS:-260}" \
    --frames-per-flight 24 --shifted-flights "${SHIFTED_FLIGHTS:-60}" --unseen-class-flights 20
fi

# Training flights, the shifted validation split (epochs, σ scale), the
# in-distribution test split; the shifted and unseen-class test splits are
# never in the cache.
MIX="$W/mix"
mkdir -p "$MIX/metadata"
ln -sfn "$SET/train" "$MIX/train"
ln -sfn "$SET/shifted/val" "$MIX/val"
ln -sfn "$SET/test" "$MIX/test"
ln -sfn "$SET/metadata/train" "$MIX/metadata/train"
ln -sfn "$SET/shifted/metadata/val" "$MIX/metadata/val"
ln -sfn "$SET/metadata/test" "$MIX/metadata/test"
CACHE="$MIX/prep/crops_64.ddc"
if has prepare && [ ! -f "$CACHE" ]; then
  $T prepare "$MIX" --out "$MIX/prep" --size 64 --box-features angular_size
fi

# The 2.1.0 default's recipe (models/README.md), anchored on each
# sample's true span instead of one span for all. NAME=… EXTRA_TRAIN="…"
# trains a variant (NAME=effnet-span-sample-blind EXTRA_TRAIN=--size-blind:
# a correction that sees no box feature at all, only pixels); BLIND= lets
# the correction see the box's shape too (2.1.0's --aspect-blind kept
# a model that guesses size from reading flat boxes as quadcopters; one
# anchored on the true span has no size to guess).
NAME_GIVEN=${NAME:-}
NAME=${NAME:-effnet-span-sample}
RUN="$MIX/runs/$NAME"
# The export fits one ratio per airframe class on the training split
# (`export --class-ratios`: each class's own box-to-span geometry, applied
# when the detector names the class); CLASS_RATIOS= exports without.
CLASS_RATIOS=${CLASS_RATIOS---class-ratios}
CAND="$MIX/onnx/$NAME${CLASS_RATIOS:+-ratios}.onnx"
if has train; then
  [ -f .cache/efficientnet-lite0/efficientnet-lite0.safetensors ] || bash scripts/efficientnet-lite0.sh
  if [ ! -f "$RUN/summary.json" ]; then
    /usr/bin/time -f "$NAME: %e s wall, %M KiB peak RSS" -a -o "$MIX/times.txt" \
      $T train --cache "$CACHE" --run "$RUN" --quiet \
      --arch efficientnet-lite0 --init .cache/efficientnet-lite0/efficientnet-lite0.safetensors \
      --epochs "${EPOCHS:-4}" --batch-size 16 --seed 2031 --uncertainty --box-norm --anchored --loss log \
      --augment --box-jitter 0.05,0.08 ${BLIND---aspect-blind} \
      --span-prior sample --prior-span-m "$PRIOR_SPAN_M" ${EXTRA_TRAIN:-}
  fi
  # The share of the image correction kept is fitted on the cache's
  # validation split (the shifted one): what the correction learnt of this
  # renderer is not kept. The fit and the σ scale are in export.log.
  if [ ! -f "$CAND" ]; then
    mkdir -p "$(dirname "$CAND")"
    $T export --run "$RUN" --out "$CAND" --cache "$CACHE" \
      --correction-scale "${CORRECTION_SCALE:-fit}" $CLASS_RATIOS \
      | tee "$RUN/export${CLASS_RATIOS:+-ratios}.log"
  fi
fi

# STEPS=ship NAME=… VERSION=x.y.z: the run validation chose, exported as the
# shipped default (models/README.md: NAME=effnet-span-sample-aspect-swap
# BLIND= EXTRA_TRAIN="--colour-swap 0.5"), the same export as the
# candidate's with the shipped name and version.
if has ship; then
  VERSION=${VERSION:?STEPS=ship needs VERSION=x.y.z}
  # The default NAME is not a choice: shipping it by accident would ship
  # another recipe.
  [ -n "$NAME_GIVEN" ] || { echo "STEPS=ship: name the chosen run (NAME=…)" >&2; exit 2; }
  # Earlier evaluations of models/dronedar-default.onnx were of another file.
  rm -rf "$W/eval/dronedar-default"
  $T export --run "$RUN" --out models/dronedar-default.onnx --cache "$CACHE" \
    --correction-scale "${CORRECTION_SCALE:-fit}" $CLASS_RATIOS \
    --name dronedar-effnet-anchored-span-synthetic --version "$VERSION" \
    --dataset "synthetic style families, wings in training: dronedar-train synth --families --seed 3030 --flights ${FLIGHTS:-260} --frames-per-flight 24 --shifted-flights ${SHIFTED_FLIGHTS:-60} --unseen-class-flights 20; validation = the shifted (held-out airframe models and families) val split" \
    | tee "docs/span-priors/shipped-$VERSION-export.log"
fi

if has eval; then
  # The pinhole's "mean span" is the training split's, on every root (the
  # shifted and unseen-class roots have no train split of their own).
  MEAN=$(python3 - "$SET/metadata/train" <<'EOF'
import csv, glob, math, sys
spans = []
for path in glob.glob(sys.argv[1] + "/*.csv"):
    for row in csv.DictReader(open(path)):
        d, s = row.get("distance_3d_ft", ""), row.get("span_m", "")
        if d and s and not math.isnan(float(d)):
            spans.append(float(s))
print(f"{sum(spans) / len(spans):.6f}")
EOF
)
  echo "training split's mean span: $MEAN m"
  # EVAL_MODELS="a.onnx b.onnx" scores other files.
  for model in ${EVAL_MODELS:-models/dronedar-anchored-2.1.0.onnx $CAND}; do
    name=$(basename "$model" .onnx)
    for root in "$SET" "$SET/shifted" "$SET/unseen-class"; do
      split=$(basename "$root")
      [ "$split" = set ] && split=in-distribution
      for span in none class sample; do
        out="$W/eval/$name/$split-$span"
        [ -f "$out/summary.json" ] && continue
        # A class table with class and true spans: the sample is sent as a
        # detection with its class_id (and, for sample, its span_m).
        table=()
        [ "$span" != none ] && table=(--class-table "$CLASSES")
        mkdir -p "$out"
        $T eval "$root" --model "$model" --split test --span "$span" "${table[@]}" \
          --span-m "$MEAN" --quiet --out "$out" >"$out/eval.log" 2>&1 || { cat "$out/eval.log"; exit 1; }
      done
    done
  done
  python3 scripts/span-table.py "$W/eval" --mean-span-m "$MEAN" --set "$SET" --class-table "$CLASSES"
fi

#!/usr/bin/env bash
# Reproduces the tracker-grade tables from nothing: the calibration table
# (docs/uncertainty/), the cross-camera table (docs/cameras/) and the
# filtered-vs-raw table (docs/tracking/), and the four models on camera A's
# test split beside the shifted split of held-out style families
# (docs/shifted/tracker-grade-*). About 80 minutes on 2 cores, most of it the
# four trainings (≈17 min each); finished steps are skipped when run again,
# and an interrupted training is resumed.
#
#   bash scripts/tracker-grade-eval.sh            # work files under /tmp
#   WORK=/data/dd bash scripts/tracker-grade-eval.sh
#
# Camera A (training camera): 1920×1080, horizontal field of view drawn per
# flight from 40–60°. Camera B (never trained on): 1280×720 or 2560×1440,
# 20–30°, so the same drone at the same range is about twice as wide in
# frame fractions. All four models are ResNet-18 DroneDAR at 96² with the
# uncertainty head; they differ in the box feature set (the paper's
# wh_area_aspect or the camera-aware angular_size) and in whether the head
# sees the box features raw (the paper) or log-standardised (--box-norm).
set -euo pipefail
cd "$(dirname "$0")/.."
W=${WORK:-/tmp}
SIZE=96
EPOCHS=${EPOCHS:-12}

cargo build --release -p dronedar-trainer --features x86-v4
cargo build --release --example tracking_eval
ORT_DYLIB_PATH=$(bash scripts/setup-onnxruntime.sh cpu | tail -1)
export ORT_DYLIB_PATH
T=target/release/dronedar-train

synth() { # name, flags…
    local out=$W/$1
    shift
    T=$T bash scripts/synth-once.sh "$out" "$@"
}
synth dd_camA --seed 2026 --flights 40 --frames-per-flight 50 --hfov-deg 40,60
synth dd_camA_jitter --seed 2026 --flights 40 --frames-per-flight 50 --hfov-deg 40,60 --box-noise 0.05
synth dd_camB --seed 2027 --flights 40 --frames-per-flight 25 --hfov-deg 20,30 --sizes 1280x720,2560x1440
# The shifted split of scripts/shifted-eval.sh: the same roots.
bash scripts/shifted-data.sh "$W/shifted" families

for cam in A B; do
    for fs in wh_area_aspect angular_size; do
        p=$W/prep_${cam}_$fs
        [ -f "$p/crops_$SIZE.ddc" ] || $T prepare "$W/dd_cam$cam" --out "$p" --size $SIZE --box-features $fs
    done
done

for fs in angular_size wh_area_aspect; do
    for norm in "" -boxnorm; do
        run=$W/runs/A-$fs$norm
        [ -f "$run/summary.json" ] && continue
        # An interrupted run goes on from its last finished epoch.
        resume=
        [ -d "$run" ] && resume=--resume
        $T train --cache "$W/prep_A_$fs/crops_$SIZE.ddc" --run "$run" \
            --arch resnet18 --epochs "$EPOCHS" --batch-size 16 --seed 2026 --uncertainty \
            ${norm:+--box-norm} $resume --quiet
    done
done

# All four models, as the server loads them.
for fs in angular_size wh_area_aspect; do
    for norm in "" -boxnorm; do
        m=A-$fs$norm
        [ -f "$W/models/$m.onnx" ] || $T export --run "$W/runs/$m" --out "$W/models/$m.onnx" \
            --name "dronedar-r18-96-${m#A-}-uncertainty" --version 0.2.0 \
            --cache "$W/prep_A_$fs/crops_$SIZE.ddc"
    done
done

runs() { # camera…: one --run per model and camera
    for fs in wh_area_aspect angular_size; do
        for norm in "" -boxnorm; do
            for cam in "$@"; do
                printf -- '--run\0%s\0' "$fs${norm:+ + box norm} on $cam=$W/runs/A-$fs$norm@$W/prep_${cam}_$fs"
            done
        done
    done
}

# Calibration on the training camera's test flights.
runs A | xargs -0 $T compare --split test --bin-ft 50 --out docs/uncertainty \
    --title "Uncertainty: DroneDAR R18 96² with log_var, trained and tested on camera A"

# Trained on camera A, tested on A and on B.
runs A B | xargs -0 $T compare --split test --bin-ft 50 --out docs/cameras \
    --title "Cross-camera: trained on camera A, tested on cameras A and B"

# The served models on whole flights, exact and jittered boxes: the best
# one, and the paper-head one (noisier frame to frame, so the filter has
# more to remove). The server
# refuses an answer outside the model's training range widened by
# limits.range_margin (2 by default), and a refused frame would leave a hole
# in the track; the wider margin changes no answer the default lets through.
for m in A-angular_size-boxnorm:filtered-vs-raw A-angular_size:filtered-vs-raw-paper-head; do
    target/release/examples/tracking_eval --model "$W/models/${m%%:*}.onnx" \
        --data "$W/dd_camA" --data "$W/dd_camA_jitter" --split test --range-margin 1000 \
        --out "docs/tracking/${m#*:}.md"
done

# In-distribution (camera A's test flights) beside shifted (held-out
# airframes, backgrounds, lighting, sensors and cameras), through onnxruntime
# with the server's preprocessing; the pinhole row uses each frame's true
# focal length and camera A's mean training span.
SPAN_A=$(python3 -c 'import csv,glob,sys
v=[float(r["span_m"]) for f in glob.glob(sys.argv[1]+"/metadata/train/*.csv")
   for r in csv.DictReader(open(f)) if r["distance_3d_ft"]!="nan"]
print(f"{sum(v)/len(v):.4f}")' "$W/dd_camA")
# The two earlier defaults beside the four: the paper head (the classic
# generator) and the anchored 2.1.0 (the families set), as docs/tracker-grade.md
# measured them.
MODELS=()
for m in A-wh_area_aspect A-angular_size A-wh_area_aspect-boxnorm A-angular_size-boxnorm; do
    MODELS+=(--model "$W/models/$m.onnx")
done
MODELS+=(--model models/dronedar-paper-r18-220.onnx --model models/dronedar-anchored-2.1.0.onnx)
$T eval "${MODELS[@]}" "$W/dd_camA" --split test --span-m "$SPAN_A" --quiet \
    --out docs/shifted/tracker-grade-camA
$T eval "${MODELS[@]}" "$W/shifted/families/shifted" --split test --span-m "$SPAN_A" --quiet \
    --out docs/shifted/tracker-grade-shifted

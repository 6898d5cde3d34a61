#!/usr/bin/env bash
# Table III (paper §IV-D, DESIGN §4 "Evaluation") for the shipped `slam` model: `scancov evaluate`
# on held-out sequences — simulated worlds with speed changes and degenerate stretches, seeds never
# trained on (default-models trains on seeds 1 and 2), riverside02 keyframes 125–165 and
# nuscenes_keyframes — then `python -m scancov_train.table3` writes models/TABLE3.md.
# `make table3` runs it. Resumable: every evaluation's result stays in $WORK and is not redone.
#
# Rows per sequence: odometry, EKF fixed, EKF per-frame learned, with p-gating (two-part models),
# EKF per-frame scaled Hessian (models carrying baseline_scales.hessian); the same NIS gate
# (χ²₆ 0.999) on every filter row, the process noise tuned once on the fixed baseline.
# MEASUREMENT=increment fuses the odometry's increments instead of its poses (`scancov evaluate
# --measurement`): its results get their own names in $WORK, and OUT should be another file.
# WHEEL=1 also fuses each simulated sequence's wheel speed in every filter row (`scancov evaluate
# --wheel-speed`; the real sequences have no odometer and are left out); its results get their
# own names too. FRAMES_<world> overrides FRAMES for one world (FRAMES_mixed=2400 drives the
# whole urban → highway → tunnel → open route). SURFACE_ROUGHNESS=M simulates the worlds with
# that surface texture (`scancov simulate --surface-roughness`; sequences named `-rough<M>`).
set -euo pipefail

cd "$(dirname "$0")/.."
. training/common.sh

WORK=${WORK:-out/table3}
SCANCOV=${SCANCOV:-target/release/scancov}
PYTHON=${PYTHON:-.venv/bin/python}
MODELS=${MODELS:-models}
MODEL=${MODEL:-slam}
WORLDS=${WORLDS:-"mixed tunnel highway"}
SEED=${SEED:-3}
FRAMES=${FRAMES:-1000}
WINDOW=${WINDOW:-200}
REAL_DATA=${REAL_DATA:-${SCANCOV_REAL_DATA:-}}
MEASUREMENT=${MEASUREMENT:-pose}
WHEEL=${WHEEL:-0}
OUT=${OUT:-models/TABLE3.md}
SURFACE_ROUGHNESS=${SURFACE_ROUGHNESS:-0}
suffix=""
[ "$MEASUREMENT" = pose ] || suffix="-$MEASUREMENT"
wheel_args=()
fused="odometry fused as ${MEASUREMENT}s"
if [ "$WHEEL" = 1 ]; then
    suffix="$suffix-wheel"
    wheel_args=(--wheel-speed)
    fused="$fused, with the wheel speed"
fi

mkdir -p "$WORK"

results=()
evaluate() {
    local name=$1 dir=$2 window=$3
    local out="$WORK/$name$suffix.json"
    if [ ! -s "$out" ]; then
        stage "evaluate $name (window $window, $fused)"
        "$SCANCOV" evaluate --sequence "$dir" --models "$MODELS" --model "$MODEL" \
            --window "$window" --measurement "$MEASUREMENT" "${wheel_args[@]}" \
            --out "$out.partial" >"$WORK/$name$suffix.txt"
        mv "$out.partial" "$out"
    fi
    results+=(--result "$name=$out")
}

for world in $WORLDS; do
    frames_var="FRAMES_$world"
    frames=${!frames_var:-$FRAMES}
    name="$world-$SEED"
    [ "$frames" = 1000 ] || name="$world-$SEED-$frames"
    [ "$SURFACE_ROUGHNESS" = 0 ] || name="$name-rough$SURFACE_ROUGHNESS"
    dir="$WORK/data/$name"
    if [ ! -f "$dir/poses.txt" ] || [ ! -f "$dir/wheel_speed.txt" ]; then
        # Sequences simulated before the odometer existed are remade.
        rm -rf "$dir"
        stage "simulate $world seed $SEED ($frames frames)"
        "$SCANCOV" simulate --world "$world" --frames "$frames" --seed "$SEED" \
            --surface-roughness "$SURFACE_ROUGHNESS" --out "$dir"
    fi
    evaluate "$name" "$dir" "$WINDOW"
done

# riverside02's poses are valid for keyframes 0–165 only, and 0–110 may be trained on: keyframes
# 125–165 as a sequence of their own (links to the scans, the matching lines of poses and times).
if [ "$WHEEL" = 1 ]; then
    echo "WHEEL=1: the real sequences have no wheel speed and are left out" >&2
elif [ -n "$REAL_DATA" ] && [ -d "$REAL_DATA/riverside02" ]; then
    sub="$WORK/data/riverside02-125-165"
    if [ ! -f "$sub/poses.txt" ]; then
        rm -rf "$sub" && mkdir -p "$sub/scans"
        for k in $(seq 125 165); do
            ln -s "$(realpath "$REAL_DATA/riverside02/scans/$(printf %06d "$k").pcd")" \
                "$sub/scans/$(printf %06d $((k - 125))).pcd"
        done
        sed -n '126,166p' "$REAL_DATA/riverside02/times.txt" >"$sub/times.txt"
        sed -n '126,166p' "$REAL_DATA/riverside02/poses.txt" >"$sub/poses.txt.partial"
        mv "$sub/poses.txt.partial" "$sub/poses.txt"
    fi
    evaluate riverside02-125-165 "$sub" 20
    [ -d "$REAL_DATA/nuscenes_keyframes" ] &&
        evaluate nuscenes_keyframes "$REAL_DATA/nuscenes_keyframes" 13
else
    echo "SCANCOV_REAL_DATA is not set: the real sequences are left out" >&2
fi

"$PYTHON" -m scancov_train.table3 "${results[@]}" --out "$OUT" \
    --header "## Table III: model \`$MODEL\` of \`$MODELS\`, $fused (written by \`make table3\`, training/table3.sh)"

# The model card's Targets section reads $MODELS/TABLE3.json (the pose-measurement table).
if [ "$OUT" = "$MODELS/TABLE3.md" ] && [ -f "$MODELS/metrics.json" ]; then
    stage "the model card's Targets section → $MODELS/README.md"
    "$PYTHON" -m scancov_train render-card --models "$MODELS"
fi

#!/usr/bin/env bash
# The shipped default models, from nothing: simulate → label (both scenarios) → export → train
# PointNet and PointNet++ → evaluate (Table II) → models/localization/$MODEL_VERSION,
# models/slam/$MODEL_VERSION (3 by default: the v3 recipe of issue 15, textured worlds) and the model card
# models/README.md. `make default-models` runs it; see models/README.md for what it did last.
#
# Every stage leaves its output under $WORK and is skipped when that output is already there, so
# a run that was interrupted goes on where it stopped (a labelling job cut off midway is redone).
#
# This is a *cheaper* recipe than the paper's (which stay the defaults of `scancov label` and
# `python -m scancov_train train`), sized to finish in under 2 hours on 2 CPU cores:
# n = $SAMPLES Monte Carlo runs per frame instead of 100, every $STRIDE-th frame of short simulated
# sequences, N = $NUM_POINTS points, few epochs. Each knob is an environment variable below.
# Labelling spends its budget on frames, not samples (DESIGN §4: a label is essentially one draw of
# the ICP error, so the model learns from many frames; n ≈ 10 is enough): n = 10 on every 5th frame
# costs less than n = 20 on every 6th did, with more frames. These defaults are what shipped v3
# (about 3860 s on the 2-core machine: labelling 3071 s, training 323 s; v2, the same recipe on
# exact planes, SURFACE_ROUGHNESS=0 MODEL_VERSION=2, took 4116 s); STRIDE=3 with
# ARCHS="pointnet2 pointnet" is the bigger recipe (about 2.5 h there).
set -euo pipefail

cd "$(dirname "$0")/.."
. training/common.sh

WORK=${WORK:-out/default-models}
SCANCOV=${SCANCOV:-target/release/scancov}
PYTHON=${PYTHON:-.venv/bin/python}
WORLDS=${WORLDS:-"urban tunnel highway open mixed"}
SEEDS=${SEEDS:-"1 2"}
FRAMES=${FRAMES:-300}
STRIDE=${STRIDE:-5}
SAMPLES=${SAMPLES:-10}
# RMS surface texture of the simulated worlds (m; `scancov simulate --surface-roughness`). 0.02:
# what v3 was trained on; 0: the exact planes of v1 and v2. A WORK whose sequences were simulated
# with another value is refused: give each value a WORK of its own.
SURFACE_ROUGHNESS=${SURFACE_ROUGHNESS:-0.02}
SIGMA=${SIGMA:-}   # start perturbation σ (x,y,z m, roll,pitch,yaw rad; `scancov label --sigma`); empty: the paper's
# reference: the paper's Algorithm 1; odometry (slam only): the odometry's own registration — its
# map from its estimated poses, its constant-velocity guess perturbed by SIGMA — so the samples
# are its increments' errors (`scancov label --start`). Pair odometry with a small SIGMA.
START=${START:-reference}
SCENARIOS=${SCENARIOS:-"localization slam"}
NUM_POINTS=${NUM_POINTS:-1024}
VOXEL=${VOXEL:-0.4}
MAX_RANGE=${MAX_RANGE:-80}
SAMPLING=${SAMPLING:-fps}
EPOCHS=${EPOCHS:-60}
# mixture (the two-part model, DESIGN §4), gaussian, or paper (the paper's KL + Huber).
LOSS=${LOSS:-mixture}
# Sampling weight = (largest |label entry|)^WEIGHT_POWER. The paper's is 1; the simulated labels
# span 1e-6 (streets) to 1e4 (open field), so with 1 nearly every draw is an open-field or tunnel
# scan. On the first 300 localization rows (PointNet, v1 paper loss) 0 (uniform) gave validation
# KL 6.9 after 100 epochs, 1 gave 7.4-7.7 after 60; the model card states which was used.
WEIGHT_POWER=${WEIGHT_POWER:-0}
ARCHS=${ARCHS:-pointnet}
# scan: the v2 and v3 models take the scan-only prior (scan_prior_cholesky.npy, which the server computes
# from the scan) as a second input and learn a correction to it (`--prior scan`); none: points only.
PRIOR=${PRIOR:-scan}
SHIP_ARCH=${SHIP_ARCH:-best}   # best: the arch with the better val score (inlier NLL); or pointnet / pointnet2
DEVICE=${DEVICE:-cpu}
MODELS=${MODELS:-models}
# Where the trained runs go (<scenario>-<arch>/); `make model-report` trains its other losses
# into RUNS of their own.
RUNS=${RUNS:-$WORK/runs}
MODEL_VERSION=${MODEL_VERSION:-3}   # ships models/<scenario>/$MODEL_VERSION (v1 and v2 stay beside it)
# Real data for evaluation only (never trained on): each REAL_SETS entry name:frames is the
# sequence $REAL_DATA/<name> (REAL_DATA defaults to $SCANCOV_REAL_DATA), labelled on those frames
# every REAL_STRIDE-th and evaluated as its own held-out set in the model card; a set whose
# directory is missing is skipped. riverside02: keyframes 125–165 (its poses are valid for
# keyframes 0–165 only, and 0–110 is kept for training on real labels); nuscenes_keyframes: all
# 39 keyframes, fully held out (the headline real number).
# REAL_FRAMES (deprecated): frames of riverside02 alone, used when REAL_SETS is unset.
REAL_DATA=${REAL_DATA:-${SCANCOV_REAL_DATA:-}}
REAL_SETS=${REAL_SETS:-${REAL_FRAMES:+riverside02:$REAL_FRAMES}}
REAL_SETS=${REAL_SETS:-"riverside02:125..166 nuscenes_keyframes:0..39"}
REAL_STRIDE=${REAL_STRIDE:-1}

mkdir -p "$WORK/data" "$WORK/jobs" "$WORK/times"

# The job id in a `scancov label --json` output file.
job_id() { "$PYTHON" -c 'import json, sys; print(json.load(open(sys.argv[1]))["job_id"])' "$1"; }
# The --prior and --loss a finished run was trained with, as "prior loss" (none for runs from
# before --prior).
run_config() {
    "$PYTHON" -c 'import json, sys
try:
    c = json.load(open(sys.argv[1] + "/training.json"))["config"]
    print(c.get("prior", "none"), c["loss"])
except (OSError, ValueError, KeyError):
    print("unknown")' "$1"
}
# The surface roughness a simulated sequence was made with (world.json; 0 before the knob).
sequence_roughness() {
    "$PYTHON" -c 'import json, sys
print(json.load(open(sys.argv[1] + "/world.json"))["sensor"].get("surface_roughness", 0))' "$1"
}

simulate() {
    for world in $WORLDS; do
        for seed in $SEEDS; do
            local dir="$WORK/data/$world-$seed"
            if [ -f "$dir/poses.txt" ]; then
                # A sequence of another texture would be reused silently: refuse it instead.
                local had
                had=$(sequence_roughness "$dir")
                "$PYTHON" -c 'import sys; sys.exit(float(sys.argv[1]) != float(sys.argv[2]))' \
                    "$had" "$SURFACE_ROUGHNESS" || {
                    echo "$dir was simulated with surface roughness $had m, this run asks for" \
                        "SURFACE_ROUGHNESS=$SURFACE_ROUGHNESS: use a WORK of its own (or delete $WORK)" >&2
                    exit 2
                }
                continue
            fi
            rm -rf "$dir"
            stage "simulate $world seed $seed ($FRAMES frames)"
            "$SCANCOV" simulate --world "$world" --frames "$FRAMES" --seed "$seed" \
                --surface-roughness "$SURFACE_ROUGHNESS" --out "$dir"
        done
    done
}

label() {
    for scenario in $SCENARIOS; do
        for world in $WORLDS; do
            for seed in $SEEDS; do
                local out="$WORK/jobs/$world-$seed-$scenario.json"
                [ -s "$out" ] && continue
                stage "label $world-$seed $scenario (every ${STRIDE}th frame, n = $SAMPLES)"
                "$SCANCOV" label --sequence "$WORK/data/$world-$seed" --scenario "$scenario" \
                    --stride "$STRIDE" --samples "$SAMPLES" --seed 0 --db "$WORK/labels.db" \
                    ${SIGMA:+--sigma "$SIGMA"} --start "$START" --json >"$out.partial"
                mv "$out.partial" "$out"
            done
        done
    done
}

export_sets() {
    for scenario in $SCENARIOS; do
        local out="$WORK/dataset-$scenario"
        if [ -f "$out/manifest.json" ]; then
            # An export from before scan_prior_cholesky.npy cannot train --prior scan: redo it.
            [ "$PRIOR" != scan ] || [ -f "$out/scan_prior_cholesky.npy" ] && continue
            rm -rf "$out"
        fi
        local jobs=()
        for world in $WORLDS; do
            for seed in $SEEDS; do
                jobs+=(--job "$(job_id "$WORK/jobs/$world-$seed-$scenario.json")")
            done
        done
        stage "export $scenario dataset"
        "$SCANCOV" export --db "$WORK/labels.db" "${jobs[@]}" --out "$out" \
            --num-points "$NUM_POINTS" --voxel "$VOXEL" --max-range "$MAX_RANGE" --sampling "$SAMPLING"
    done
}

train() {
    for scenario in $SCENARIOS; do
        for arch in $ARCHS; do
            local out="$RUNS/$scenario-$arch"
            # Done only if trained with this PRIOR and LOSS (a run from before --prior counts as none).
            if [ -f "$out/model.onnx" ] && [ "$(run_config "$out")" = "$PRIOR $LOSS" ]; then
                continue
            fi
            rm -rf "$out"
            stage "train $arch on $scenario"
            "$PYTHON" -m scancov_train train --data "$WORK/dataset-$scenario" --arch "$arch" \
                --out "$out" --epochs "$EPOCHS" --seed 0 --device "$DEVICE" \
                --weight-power "$WEIGHT_POWER" --loss "$LOSS" --prior "$PRIOR" \
                --sensor "scancov simulate, default sensor (64 beams, 2000 steps, 10 Hz), surface texture $SURFACE_ROUGHNESS m RMS" \
                --trained-on "default-models recipe: worlds $WORLDS, seeds $SEEDS, $FRAMES frames, every ${STRIDE}th frame, n = $SAMPLES, surface roughness $SURFACE_ROUGHNESS m"
        done
    done
}

# Labels and exports each REAL_SETS sequence per scenario: jobs in $WORK/jobs/<name>-<scenario>.json,
# datasets in $WORK/real-<name>-<scenario> (skipped without REAL_DATA or the sequence's directory).
real_data() {
    [ -n "$REAL_DATA" ] || return 0
    local entry name frames
    for entry in $REAL_SETS; do
        name=${entry%%:*}
        frames=${entry#*:}
        if [ "$frames" = "$entry" ] || [ -z "$name" ] || [ -z "$frames" ]; then
            echo "REAL_SETS entry '$entry': expected name:frames" >&2
            exit 2
        fi
        if [ ! -d "$REAL_DATA/$name" ]; then
            stage "skip real set $name: no $REAL_DATA/$name"
            continue
        fi
        for scenario in $SCENARIOS; do
            local job="$WORK/jobs/$name-$scenario.json"
            if [ ! -s "$job" ]; then
                stage "label $name $scenario (frames $frames every ${REAL_STRIDE}th, n = $SAMPLES)"
                "$SCANCOV" label --sequence "$REAL_DATA/$name" --scenario "$scenario" \
                    --frames "$frames" --stride "$REAL_STRIDE" --samples "$SAMPLES" --seed 0 \
                    ${SIGMA:+--sigma "$SIGMA"} --start "$START" --db "$WORK/labels.db" --json >"$job.partial"
                mv "$job.partial" "$job"
            fi
            local out="$WORK/real-$name-$scenario"
            if [ -f "$out/manifest.json" ]; then
                [ "$PRIOR" != scan ] || [ -f "$out/scan_prior_cholesky.npy" ] && continue
                rm -rf "$out"
            fi
            stage "export $name $scenario"
            "$SCANCOV" export --db "$WORK/labels.db" \
                --job "$(job_id "$job")" \
                --out "$out" --num-points "$NUM_POINTS" --voxel "$VOXEL" --max-range "$MAX_RANGE" \
                --sampling "$SAMPLING"
        done
    done
}

# The REAL_SETS entries with an export for any scenario (what the card evaluates), space-separated.
real_sets_done() {
    local entry scenario found=()
    for entry in $REAL_SETS; do
        for scenario in $SCENARIOS; do
            if [ -f "$WORK/real-${entry%%:*}-$scenario/manifest.json" ]; then
                found+=("$entry")
                break
            fi
        done
    done
    echo "${found[*]-}"
}

evaluate_and_ship() {
    local runs=() entry dir
    for scenario in $SCENARIOS; do
        runs+=(--scenario "$scenario=$WORK/dataset-$scenario")
        for entry in $REAL_SETS; do
            dir="$WORK/real-${entry%%:*}-$scenario"
            if [ -f "$dir/manifest.json" ]; then
                runs+=(--heldout "$scenario=$dir")
            fi
        done
    done
    stage "evaluate, ship and write the model card"
    "$PYTHON" -m scancov_train card --runs "$RUNS" "${runs[@]}" --ship "$SHIP_ARCH" \
        --models "$MODELS" --model-version "$MODEL_VERSION" --times "$WORK/times" --recipe "$(recipe)"
}

recipe() {
    cat <<EOF
{"worlds": "$WORLDS", "seeds": "$SEEDS", "frames": $FRAMES, "surface_roughness": $SURFACE_ROUGHNESS, "stride": $STRIDE, "samples": $SAMPLES, "sigma": "${SIGMA:-paper}", "start": "$START",
 "num_points": $NUM_POINTS, "voxel": $VOXEL, "max_range": $MAX_RANGE, "sampling": "$SAMPLING",
 "epochs": $EPOCHS, "weight_power": $WEIGHT_POWER, "loss": "$LOSS", "prior": "$PRIOR", "archs": "$ARCHS", "device": "$DEVICE",
 "real_sets": "$(real_sets_done)", "real_stride": $REAL_STRIDE}
EOF
}

case "${1:-all}" in
data)
    timed "$WORK/times" simulate simulate
    timed "$WORK/times" label label
    ;;
datasets)   # everything training needs, nothing trained or shipped (`make model-report`)
    timed "$WORK/times" simulate simulate
    timed "$WORK/times" label label
    timed "$WORK/times" export export_sets
    timed "$WORK/times" real real_data
    ;;
train)      # train only, into RUNS (the datasets must be there)
    train
    ;;
recipe)     # the recipe's JSON, as the model card records it
    recipe
    ;;
all)
    timed "$WORK/times" simulate simulate
    timed "$WORK/times" label label
    timed "$WORK/times" export export_sets
    timed "$WORK/times" train train
    timed "$WORK/times" real real_data
    evaluate_and_ship
    ;;
*)
    echo "usage: $0 [all|data|datasets|train|recipe]" >&2
    exit 2
    ;;
esac

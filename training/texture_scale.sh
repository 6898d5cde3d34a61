#!/usr/bin/env bash
# Sim-to-real (issue 15, item 5): does the simulator's surface texture move the labels' Hessian
# scale toward the real value? Simulates WORLDS at SEED with each of ROUGHNESS (`scancov simulate
# --surface-roughness`), labels every STRIDE-th frame in both scenarios (n = SAMPLES), exports,
# and prints the model card's measurement (`python -m scancov_train hessian-scale`) per scenario:
# the one s of s·σ̂²H⁻¹ their inlier samples need (riverside02's is in models/README.md).
# `make texture-scale` runs it (~8 min on 2 cores). Resumable: what is in $WORK is not redone.
set -euo pipefail

cd "$(dirname "$0")/.."
. training/common.sh

WORK=${WORK:-out/texture-scale}
SCANCOV=${SCANCOV:-target/release/scancov}
PYTHON=${PYTHON:-.venv/bin/python}
WORLDS=${WORLDS:-"urban highway"}
ROUGHNESS=${ROUGHNESS:-"0 0.02"}
SEED=${SEED:-7}
FRAMES=${FRAMES:-150}
STRIDE=${STRIDE:-5}
SAMPLES=${SAMPLES:-10}

mkdir -p "$WORK/data" "$WORK/jobs"

for scenario in localization slam; do
    sets=()
    for world in $WORLDS; do
        for rough in $ROUGHNESS; do
            name="$world-$SEED-rough$rough"
            dir="$WORK/data/$name"
            if [ ! -f "$dir/poses.txt" ]; then
                rm -rf "$dir"
                stage "simulate $name"
                "$SCANCOV" simulate --world "$world" --frames "$FRAMES" --seed "$SEED" \
                    --surface-roughness "$rough" --out "$dir" >/dev/null
            fi
            job="$WORK/jobs/$name-$scenario.json"
            if [ ! -s "$job" ]; then
                stage "label $name $scenario"
                "$SCANCOV" label --sequence "$dir" --scenario "$scenario" --stride "$STRIDE" \
                    --samples "$SAMPLES" --seed 0 --db "$WORK/labels.db" --json >"$job.partial"
                mv "$job.partial" "$job"
            fi
            out="$WORK/dataset-$name-$scenario"
            if [ ! -f "$out/manifest.json" ]; then
                rm -rf "$out"
                id=$("$PYTHON" -c 'import json, sys; print(json.load(open(sys.argv[1]))["job_id"])' "$job")
                "$SCANCOV" export --db "$WORK/labels.db" --job "$id" --out "$out" \
                    --num-points 1024 --voxel 0.4 --max-range 80 --sampling fps >/dev/null
            fi
            sets+=(--data "$name=$out")
        done
    done
    echo "### $scenario"
    "$PYTHON" -m scancov_train hessian-scale "${sets[@]}"
done

#!/usr/bin/env bash
# `make model-report` (issue 15 item 9): the loss ablation and Table III for the shipped recipe.
#
# 1. The default-models datasets: `training/default_models.sh datasets` in the same WORK
#    (out/default-models), so after `make default-models` nothing is simulated or labelled again.
# 2. The recipe trained once per loss in LOSSES into $WORK/ablation/<loss>/<scenario>-<arch>/
#    (`training/default_models.sh train` with LOSS and RUNS set; the other knobs are the recipe's).
# 3. Table III of the shipped slam model (training/table3.sh in TABLE3_WORK → models/TABLE3.md).
# 4. `python -m scancov_train ablation` → models/ABLATION.md and models/ablation.json: every loss
#    scored like the model card on the test split and the real sets, the loss chosen on val.
#
# Resumable like its parts: each stage's output stays in $WORK and is not redone. The seconds
# each stage took (datasets, train, table3) are in $WORK/report-times and in ABLATION.md.
# Nothing is shipped. The recipe's knobs are default_models.sh's environment variables.
set -euo pipefail

cd "$(dirname "$0")/.."
. training/common.sh

export WORK=${WORK:-out/default-models}
PYTHON=${PYTHON:-.venv/bin/python}
MODELS=${MODELS:-models}
LOSSES=${LOSSES:-"mixture gaussian paper"}
SCENARIOS=${SCENARIOS:-"localization slam"}
TABLE3=${TABLE3:-1}   # 0: leave Table III out
TABLE3_WORK=${TABLE3_WORK:-out/table3}   # table3.sh's own WORK (`make table3` shares it)
export SCENARIOS

times="$WORK/report-times"
mkdir -p "$times"

stage "datasets (training/default_models.sh datasets, WORK=$WORK)"
timed "$times" datasets training/default_models.sh datasets

train_losses() {
    for loss in $LOSSES; do
        LOSS=$loss RUNS="$WORK/ablation/$loss" training/default_models.sh train
    done
}
timed "$times" train train_losses

if [ "$TABLE3" = 1 ]; then
    timed "$times" table3 env WORK="$TABLE3_WORK" MODELS="$MODELS" training/table3.sh
fi

# The same dataset arguments the card gets (default_models.sh evaluate_and_ship).
args=()
for scenario in $SCENARIOS; do
    args+=(--scenario "$scenario=$WORK/dataset-$scenario")
    for dir in "$WORK"/real-*-"$scenario"; do
        if [ -f "$dir/manifest.json" ]; then
            args+=(--heldout "$scenario=$dir")
        fi
    done
done
stage "score the losses → $MODELS/ABLATION.md and $MODELS/ablation.json"
"$PYTHON" -m scancov_train ablation --runs "$WORK/ablation" "${args[@]}" --models "$MODELS" \
    --times "$times" --recipe "$(training/default_models.sh recipe)"

if [ -f "$MODELS/metrics.json" ]; then
    stage "the model card's Targets section (the ablation, Table III) → $MODELS/README.md"
    "$PYTHON" -m scancov_train render-card --models "$MODELS"
fi

# Shell helpers the training scripts source (default_models.sh, model_report.sh, table3.sh,
# texture_scale.sh); not run on its own.

# A progress line on stderr: "== HH:MM:SS what".
stage() { echo "== $(date -u +%H:%M:%S) $*" >&2; }

# timed DIR NAME CMD...: runs CMD and adds the seconds it took to DIR/NAME (summed over
# interrupted and resumed runs; the model card and ABLATION.md report them).
timed() {
    local dir=$1 name=$2
    shift 2
    local t0 before
    t0=$(date +%s)
    "$@"
    mkdir -p "$dir"
    before=$(cat "$dir/$name" 2>/dev/null || echo 0)
    echo $((before + $(date +%s) - t0)) >"$dir/$name"
}

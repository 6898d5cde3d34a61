#!/usr/bin/env bash
# Predict latency at c = 1 with the shipped localization model (issue 14): idle, then while a
# riverside02 labelling job (slam, n = 100) runs in the same server process.
# Usage: benches/predict_while_labelling.sh [BINARY [TAG]]  (needs SCANCOV_REAL_DATA; run from the
# checkout after make onnxruntime and a release build).
set -euo pipefail
cd "$(dirname "$0")/.."
BIN=${1:-target/release/scancov}; TAG=${2:-scancov}
DATA=${SCANCOV_REAL_DATA:?set SCANCOV_REAL_DATA to shared/data/real}
export ORT_DYLIB_PATH=$PWD/.ort/libonnxruntime.so.1.31.1
W=$(mktemp -d)
SCAN=$DATA/riverside02/scans/$(ls $DATA/riverside02/scans | sed -n 100p)
$BIN serve --grpc-addr 127.0.0.1:0 --http-addr 127.0.0.1:0 --db $W/db --data-root $DATA --models models > $W/out 2> $W/log &
PID=$!
for i in $(seq 100); do grep -q serving $W/out 2>/dev/null && break; sleep 0.2; done
GRPC=$(grep -o 'grpc=[^ ]*' $W/out | cut -d= -f2); HTTP=$(grep -o 'http=[^ ]*' $W/out | cut -d= -f2)
$BIN loadtest --grpc http://$GRPC --scan $SCAN --concurrency 1 --requests 300 --warmup-seconds 1 --json > $W/idle.json
curl -s -XPOST $HTTP/v1/jobs -H 'content-type: application/json' -d '{"labelling": {"sequence": "riverside02", "scenario": "slam", "frame_start": 20, "frame_end": 160, "stride": 10, "samples": 100}}' > /dev/null
sleep 3
$BIN loadtest --grpc http://$GRPC --scan $SCAN --concurrency 1 --requests 300 --warmup-seconds 1 --json > $W/busy.json
curl -s $HTTP/v1/jobs/1 | python3 -c 'import json,sys; j=json.load(sys.stdin); print("job", j["state"], j["progress"]["done"], "/", j["progress"]["total"])'
kill $PID; wait $PID || true
python3 - "$W" "$TAG" <<'PY'
import json, sys
w, tag = sys.argv[1], sys.argv[2]
for name in ("idle", "busy"):
    d = json.load(open(f"{w}/{name}.json"))
    lv = d["levels"][0] if "levels" in d else d
    print(tag, name, "ok", lv["ok"], "p50 %.1f p90 %.1f p99 %.1f max %.1f ms" % tuple(lv["latency_ms"][k] for k in ("p50","p90","p99","max")), "preprocess %.1f ms" % lv["server_mean_ms"]["preprocess"], "%.1f req/s" % lv["throughput_per_s"])
PY

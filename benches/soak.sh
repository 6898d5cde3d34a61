#!/usr/bin/env bash
# `make soak` (not in `make test`): SOAK_SECONDS (default 300) of mixed traffic against one
# server on loopback, with API keys: 16 PredictStreams (`scancov loadtest --stream`, the shipped
# localization model, a simulated 125k-point scan) with a ReloadModel every 10 s, and beside it a
# loop that submits a labelling job, reads it, cancels it and lists jobs, every 2 s. Passes when
# no request that should succeed failed; prints the server's RSS, open descriptors and threads at
# the start and the end. Everything goes to out/soak/.
set -euo pipefail
cd "$(dirname "$0")/.."
BIN=target/release/scancov
OUT=out/soak
SOAK_SECONDS=${SOAK_SECONDS:-300}
rm -rf "$OUT" && mkdir -p "$OUT/data"
"$BIN" simulate --world urban --frames 30 --seed 5 --out "$OUT/data/urban" > /dev/null
KEY=$("$BIN" keys add --file "$OUT/keys.txt" --role admin --name soak 2> /dev/null)
"$BIN" serve --db "$OUT/soak.db" --data-root "$OUT/data" --api-keys "$OUT/keys.txt" \
  --grpc-addr 127.0.0.1:0 --http-addr 127.0.0.1:0 > "$OUT/serve.out" 2> "$OUT/serve.log" &
PID=$!
trap 'kill $PID ${JOBS:-} ${SAMPLER:-} 2> /dev/null || true' EXIT
for _ in $(seq 200); do grep -q "scancov serving" "$OUT/serve.out" 2> /dev/null && break; sleep 0.1; done
GRPC=$(sed -n 's/.*grpc=\([^ ]*\).*/\1/p' "$OUT/serve.out")
HTTP=$(sed -n 's/.*http=\([^ ]*\).*/\1/p' "$OUT/serve.out")

sample() {
  local rss fds threads
  rss=$(awk '/^VmRSS/ {print $2}' "/proc/$PID/status")
  threads=$(awk '/^Threads/ {print $2}' "/proc/$PID/status")
  fds=$(find "/proc/$PID/fd" -mindepth 1 -maxdepth 1 | wc -l)
  echo "$1: rss ${rss} KiB, ${fds} open descriptors, ${threads} threads"
}

# One warm-up batch of predictions, so the start sample has the model's arena allocated.
"$BIN" loadtest --grpc "http://$GRPC" --scan "$OUT/data/urban/velodyne/000000.bin" \
  --concurrency 16 --requests 64 --warmup-seconds 0 --api-key "$KEY" > /dev/null
START=$(sample start)

# Jobs: submit → get → cancel → list, every 2 s; any unexpected status is counted.
(
  ok=0; bad=0
  while true; do
    body='{"labelling": {"sequence": "urban", "scenario": "slam", "stride": 5, "samples": 4}}'
    id=$(curl -s -H "authorization: Bearer $KEY" -H 'content-type: application/json' \
      -d "$body" "http://$HTTP/v1/jobs" | sed -n 's/^{"id":\([0-9]*\).*/\1/p')
    if [ -n "$id" ] \
      && [ "$(curl -s -o /dev/null -w '%{http_code}' -H "authorization: Bearer $KEY" "http://$HTTP/v1/jobs/$id")" = 200 ] \
      && [ "$(curl -s -o /dev/null -w '%{http_code}' -X POST -H "authorization: Bearer $KEY" "http://$HTTP/v1/jobs/$id/cancel")" = 200 ] \
      && [ "$(curl -s -o /dev/null -w '%{http_code}' -H "authorization: Bearer $KEY" "http://$HTTP/v1/jobs?page_size=10")" = 200 ]; then
      ok=$((ok + 1))
    else
      bad=$((bad + 1))
    fi
    echo "$ok $bad" > "$OUT/jobs.count"
    sleep 2
  done
) &
JOBS=$!
# RSS every 30 s, to tell a plateau from a leak.
(
  while true; do
    sleep 30
    awk '/^VmRSS/ {print $2}' "/proc/$PID/status" >> "$OUT/rss.series" 2> /dev/null || exit 0
  done
) &
SAMPLER=$!

"$BIN" loadtest --grpc "http://$GRPC" --scan "$OUT/data/urban/velodyne/000000.bin" \
  --concurrency 16 --seconds "$SOAK_SECONDS" --warmup-seconds 0 --stream \
  --reloads $((SOAK_SECONDS / 10)) --api-key "$KEY" --json > "$OUT/loadtest.json"
END=$(sample end)
kill $SAMPLER 2> /dev/null || true
kill $JOBS 2> /dev/null || true
wait $JOBS 2> /dev/null || true
read -r JOBS_OK JOBS_BAD < "$OUT/jobs.count"
kill -TERM $PID
wait $PID || { echo "the server did not stop cleanly"; exit 1; }

PYTHON=${PYTHON:-python3}
"$PYTHON" - "$OUT/loadtest.json" "$JOBS_OK" "$JOBS_BAD" "$START" "$END" << 'PY'
import json, sys
report = json.load(open(sys.argv[1]))
level = report["levels"][0]
errors = sum(level["errors"].values())
reloads = report.get("reloads") or {"requested": 0, "failed": 0}
jobs_ok, jobs_bad = int(sys.argv[2]), int(sys.argv[3])
print(f"predictions: {level['ok']} ok, {errors} failed {dict(level['errors'])}, "
      f"{level['throughput_per_s']:.1f}/s, p50 {level['latency_ms']['p50']:.1f} ms, "
      f"p99 {level['latency_ms']['p99']:.1f} ms over {level['seconds']:.0f} s at c = 16")
print(f"reloads: {reloads['requested']} requested, {reloads['failed']} failed")
print(f"job cycles (submit, get, cancel, list): {jobs_ok} ok, {jobs_bad} failed")
print(sys.argv[4]); print(sys.argv[5])
try:
    series = [int(v) // 1024 for v in open(sys.argv[1].replace("loadtest.json", "rss.series"))]
    print("rss every 30 s (MiB):", " ".join(map(str, series)))
except FileNotFoundError:
    pass
sys.exit(0 if errors == 0 and reloads["failed"] == 0 and jobs_bad == 0 and jobs_ok > 0 else 1)
PY

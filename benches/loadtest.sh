#!/usr/bin/env bash
# `make loadtest`: the covariance service under load on this machine (issue 5's figures).
#   1. a 125k-point urban scan from the simulator (KITTI HDL-64 layout);
#   2. random-weight PointNet-size models (N = 4096, global feature width 256 / 512 / 1024,
#      random sampling, no voxel filter) from training/'s fixture generator — never trained;
#   3. `scancov serve` on free ports with the default settings;
#   4. `scancov loadtest` per model at concurrency 1, 8, 64 with the model's own throughput
#      (--direct, batches back to back, no gRPC), then 10 000 requests with 50 reloads while
#      the server's RSS is read before and after.
# Everything goes to out/loadtest/. WIDTHS, SECONDS_PER_LEVEL and SERVE_FLAGS can be overridden.
set -euo pipefail
cd "$(dirname "$0")/.."
BIN=target/release/scancov
OUT=out/loadtest
WIDTHS=${WIDTHS:-"256 512 1024"}
SECONDS_PER_LEVEL=${SECONDS_PER_LEVEL:-10}
SERVE_FLAGS=${SERVE_FLAGS:-}
mkdir -p "$OUT"
if [ ! -f "$OUT/scan/velodyne/000000.bin" ]; then
  rm -rf "$OUT/scan"
  "$BIN" simulate --world urban --frames 1 --seed 1 --out "$OUT/scan"
fi
SCAN="$OUT/scan/velodyne/000000.bin"
for w in $WIDTHS; do
  f="$OUT/models/pointnet$w/1/model.onnx"
  [ -f "$f" ] || .venv/bin/python -m scancov_train.fixtures pointnet --out "$f" \
    --num-points 4096 --voxel-size 0 --sampling random --width "$w"
done

rm -f "$OUT/scancov.db"*
# shellcheck disable=SC2086
"$BIN" serve --db "$OUT/scancov.db" --data-root "$OUT" --models "$OUT/models" \
  --grpc-addr 127.0.0.1:0 --http-addr 127.0.0.1:0 $SERVE_FLAGS \
  > "$OUT/serve.out" 2> "$OUT/serve.log" &
PID=$!
trap 'kill $PID 2>/dev/null || true' EXIT
for _ in $(seq 100); do grep -q "scancov serving" "$OUT/serve.out" 2>/dev/null && break; sleep 0.1; done
GRPC=$(sed -n 's/.*grpc=\([^ ]*\).*/\1/p' "$OUT/serve.out")
echo "server pid $PID at $GRPC ($(nproc) cores)"

for w in $WIDTHS; do
  echo "== pointnet$w (N = 4096, random sampling)"
  "$BIN" loadtest --grpc "http://$GRPC" --model "pointnet$w" --scan "$SCAN" \
    --concurrency 1,8,64 --seconds "$SECONDS_PER_LEVEL" \
    --direct "$OUT/models/pointnet$w/1/model.onnx" --server-pid "$PID"
done

w=$(echo $WIDTHS | awk '{print $1}')
echo "== memory: 10 000 requests and 50 reloads of pointnet$w at concurrency 8"
"$BIN" loadtest --grpc "http://$GRPC" --model "pointnet$w" --scan "$SCAN" \
  --concurrency 8 --requests 10000 --reloads 50 --warmup-seconds 2 --server-pid "$PID"

#!/usr/bin/env bash
# The image's entry point: `scancov serve` with the image's layout as defaults (next to this
# script: ../lib, ../models). Every default yields to a SCANCOV_* variable already set or to a
# flag in "$@". The addresses default to 0.0.0.0, so the server refuses to start without
# SCANCOV_API_KEYS (a key file, `scancov keys add`): an image is for a network.
set -euo pipefail
root="$(cd "$(dirname "$0")/.." && pwd)"
: "${SCANCOV_ONNXRUNTIME:=$root/lib/libonnxruntime.so.1.31.1}"
: "${SCANCOV_MODELS:=$root/models}"
: "${SCANCOV_DB:=/var/lib/scancov/scancov.db}"
: "${SCANCOV_DATA_ROOT:=/data}"
: "${SCANCOV_GRPC_ADDR:=0.0.0.0:50051}"
: "${SCANCOV_HTTP_ADDR:=0.0.0.0:8080}"
export SCANCOV_ONNXRUNTIME SCANCOV_MODELS SCANCOV_DB SCANCOV_DATA_ROOT SCANCOV_GRPC_ADDR \
  SCANCOV_HTTP_ADDR
exec "$root/bin/scancov" serve "$@"

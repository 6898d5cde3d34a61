#!/usr/bin/env bash
# Stages what the image holds into DEST: bin/scancov, bin/entrypoint.sh, lib/ (the ONNX Runtime
# library from the onnxruntime wheel, `make onnxruntime`) and models/ (the shipped models). The
# Dockerfile's build stage runs it; tests/docker.rs runs it in a clean directory and starts the
# server through the staged entrypoint, so what the image does is tested without a Docker engine.
#
#   docker/build.sh DEST              cargo build --release --locked, then stage
#   SCANCOV_BIN=FILE docker/build.sh DEST   stage FILE instead of building (the test's binary)
set -euo pipefail
here="$(cd "$(dirname "$0")/.." && pwd)"
dest="${1:?usage: docker/build.sh DEST}"
ort_version=1.31.1

bin="${SCANCOV_BIN:-}"
if [ -z "$bin" ]; then
  (cd "$here" && cargo build --release --locked --bin scancov)
  bin="$here/target/release/scancov"
fi
make -C "$here" --no-print-directory onnxruntime >&2

mkdir -p "$dest/bin" "$dest/lib"
install -m 0755 "$bin" "$dest/bin/scancov"
install -m 0755 "$here/docker/entrypoint.sh" "$dest/bin/entrypoint.sh"
install -m 0644 "$here/.ort/libonnxruntime.so.$ort_version" "$dest/lib/"
rm -rf "$dest/models"
cp -R "$here/models" "$dest/models"
echo "staged scancov, ONNX Runtime $ort_version and models/ in $dest" >&2

#!/usr/bin/env bash
# make fuzz: each cargo-fuzz target for FUZZ_SECONDS (default 60), one after the other, with the
# committed corpus as seeds; new inputs go to out/fuzz/corpus/<target>/ (the committed corpus
# stays small), crashes to fuzz/artifacts/<target>/ (commit them: make test replays them).
# Prints executions per target. cargo-fuzz needs nightly -Z flags: the machines have one stable
# toolchain, so RUSTC_BOOTSTRAP=1 lets it take them. `--sanitizer none`: the code the targets
# reach is safe Rust (the crate's only unsafe blocks are in main.rs and the thread-pool setup,
# which no target calls), so AddressSanitizer would only slow the runs; panics and failed
# assertions are what the targets find.
set -euo pipefail
cd "$(dirname "$0")/.."
seconds="${FUZZ_SECONDS:-60}"
targets="${FUZZ_TARGETS:-kitti_bin pcd ply poses times calib config predict_request filter_request}"
export RUSTC_BOOTSTRAP=1
export PATH="$PWD/.tools/bin:$PATH"
cargo fuzz build --sanitizer none --release
# Cuts of the real data join the scratch corpus (never the committed one: fuzz/seeds.py says why).
if [ -n "${SCANCOV_REAL_DATA:-}" ]; then
  python3 fuzz/seeds.py --real out/fuzz/corpus
fi
summary=out/fuzz/summary.txt
mkdir -p out/fuzz
: > "$summary"
status=0
for t in $targets; do
  mkdir -p "out/fuzz/corpus/$t" "fuzz/artifacts/$t"
  log="out/fuzz/$t.log"
  echo "fuzzing $t for ${seconds} s (log: $log)"
  if cargo fuzz run --sanitizer none --release "$t" "out/fuzz/corpus/$t" "fuzz/corpus/$t" -- \
      -max_total_time="$seconds" -max_len=65536 -print_final_stats=1 > "$log" 2>&1; then
    result=ok
  else
    result="CRASH (see $log and fuzz/artifacts/$t/)"
    status=1
  fi
  runs=$(grep -Eo 'stat::number_of_executed_units: *[0-9]+' "$log" | grep -Eo '[0-9]+$' || echo '?')
  cov=$(grep -Eo 'cov: [0-9]+' "$log" | tail -1 | grep -Eo '[0-9]+' || echo '?')
  printf '%-16s %12s execs in %4s s  cov %6s  %s\n' "$t" "$runs" "$seconds" "$cov" "$result" | tee -a "$summary"
done
echo "summary: $summary"
exit "$status"

#!/usr/bin/env bash
# Frames per minute with 1, 2 and 3 `scancov worker` processes on one PostgreSQL queue (issue 17),
# and the time a killed worker's frame takes to be taken over and finished. `make bench-workers`
# runs it. Each run: a fresh database on the server $SCANCOV_TEST_PG (default: the local one),
# one API node (`serve --workers 0`), N workers, one labelling job of $FRAMES frames of a simulated
# urban sequence (localization, n = $SAMPLES); the clock runs from the submission to the job's end.
set -euo pipefail
cd "$(dirname "$0")/.."
. training/common.sh

SCANCOV=${SCANCOV:-target/release/scancov}
PG=${SCANCOV_TEST_PG:-postgres://root@127.0.0.1:5432}
WORK=${WORK:-out/bench-workers}
FRAMES=${FRAMES:-30}
SAMPLES=${SAMPLES:-20}
LEASE=${LEASE:-5}
WORKERS=${WORKERS:-"1 2 3"}
mkdir -p "$WORK"
if [ ! -f "$WORK/data/urban/poses.txt" ]; then
    stage "simulate urban (60 frames)"
    rm -rf "$WORK/data/urban"
    "$SCANCOV" simulate --world urban --frames 60 --seed 7 --out "$WORK/data/urban" >/dev/null
fi

pids=()
cleanup() { for p in "${pids[@]}"; do kill -TERM "$p" 2>/dev/null || true; done; wait 2>/dev/null || true; }
trap cleanup EXIT

sql() { PGOPTIONS="-c client_min_messages=warning" psql "$PG/$1" -Atqc "$2"; }
fresh_db() {
    sql postgres "DROP DATABASE IF EXISTS $1 WITH (FORCE)"
    sql postgres "CREATE DATABASE $1"
}
# Starts the API node on free ports; sets $http.
start_api() {
    local db=$1 fifo="$WORK/api.out"
    rm -f "$fifo" && mkfifo "$fifo"
    "$SCANCOV" serve --db "$PG/$db" --workers 0 --grpc-addr 127.0.0.1:0 --http-addr 127.0.0.1:0 \
        --data-root "$WORK/data" >"$fifo" 2>"$WORK/api.log" &
    pids+=($!)
    local line
    read -r line <"$fifo"
    http=$(echo "$line" | grep -Eo 'http=[^ ]+' | cut -d= -f2)
}
start_worker() {
    local db=$1
    "$SCANCOV" worker --db "$PG/$db" --lease-seconds "$LEASE" >/dev/null 2>>"$WORK/workers.log" &
    pids+=($!)
    worker_pids+=($!)
}
submit() {
    curl -fsS -XPOST "http://$http/v1/jobs" -H 'content-type: application/json' -d "{\"labelling\":
        {\"sequence\": \"urban\", \"scenario\": \"localization\", \"frame_start\": 10,
         \"frame_end\": $((10 + FRAMES)), \"stride\": 1, \"samples\": $SAMPLES}}" |
        python3 -c 'import json, sys; print(json.load(sys.stdin)["id"])'
}
state() { curl -fsS "http://$http/v1/jobs/$1" | python3 -c 'import json, sys; print(json.load(sys.stdin)["state"])'; }
now() { date +%s.%N; }

echo "| worker processes | frames | seconds | frames per minute |"
echo "|---|---|---|---|"
for n in $WORKERS; do
    db="scancov_bench_workers_$n"
    fresh_db "$db"
    pids=() worker_pids=()
    start_api "$db"
    for _ in $(seq "$n"); do start_worker "$db"; done
    sleep 1
    t0=$(now)
    job=$(submit)
    until [ "$(state "$job")" = succeeded ]; do sleep 0.2; done
    t1=$(now)
    python3 -c "import sys; s = $t1 - $t0; print(f'| $n | $FRAMES | {s:.1f} | {$FRAMES / s * 60:.1f} |')"
    cleanup
    sql postgres "DROP DATABASE IF EXISTS $db WITH (FORCE)"
done

# Recovery: two workers, one killed with -9 while it holds a frame.
db=scancov_bench_workers_kill
fresh_db "$db"
pids=() worker_pids=()
start_api "$db"
start_worker "$db"
start_worker "$db"
sleep 1
job=$(submit)
victim=${worker_pids[0]}
until item=$(sql "$db" "SELECT item FROM work_items WHERE job_id = $job AND state = 'leased'
                        AND lease_owner LIKE '%/$victim/%'") && [ -n "$item" ]; do sleep 0.05; done
kill -KILL "$victim"
t_kill=$(now)
until [ -n "$(sql "$db" "SELECT 1 FROM work_items WHERE job_id = $job AND item = $item
                         AND state = 'leased' AND lease_owner NOT LIKE '%/$victim/%'")" ]; do
    [ "$(sql "$db" "SELECT state FROM work_items WHERE job_id = $job AND item = $item")" = done ] && break
    sleep 0.05
done
t_taken=$(now)
until [ "$(sql "$db" "SELECT state FROM work_items WHERE job_id = $job AND item = $item")" = done ]; do
    sleep 0.05
done
t_done=$(now)
attempts=$(sql "$db" "SELECT attempts FROM work_items WHERE job_id = $job AND item = $item")
python3 -c "print(f'\nkill -9 of a worker holding frame $item (lease ${LEASE} s): taken over after {$t_taken - $t_kill:.1f} s, labelled after {$t_done - $t_kill:.1f} s, attempts $attempts')"
cleanup
sql postgres "DROP DATABASE IF EXISTS $db WITH (FORCE)"

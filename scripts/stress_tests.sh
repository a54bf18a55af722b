#!/usr/bin/env bash
# Run the test suite N times in a row while every core is kept busy by a busy loop (the CI's
# shared machine, made worse on purpose): a test that depends on timing or on every best-effort
# message arriving shows up here. Stops at the first failing pass.
#
#   scripts/stress_tests.sh [N] [pytest arguments...]     (default: 5 passes of `pytest -q test`)
#   e.g. scripts/stress_tests.sh 3 -m "not slow"
#
# Environment: BUSY_LOOPS (default: the number of cores), PYTHON (default: .venv/bin/python).
# The busy loops are this script's children and are killed (by pid) when it exits.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
passes="${1:-5}"
shift || true
args=("$@")
[ ${#args[@]} -eq 0 ] && args=(test)
python="${PYTHON:-.venv/bin/python}"
loops="${BUSY_LOOPS:-$(nproc)}"

pids=()
cleanup() {
    for p in "${pids[@]}"; do kill "$p" 2>/dev/null || true; done
    for p in "${pids[@]}"; do wait "$p" 2>/dev/null || true; done
}
trap cleanup EXIT INT TERM
for _ in $(seq "$loops"); do
    ( while :; do :; done ) &
    pids+=($!)
done
echo "[stress] $loops busy loop(s) running (pids ${pids[*]}); $passes pass(es) of: pytest -q ${args[*]}"

for i in $(seq "$passes"); do
    start=$(date +%s)
    if "$python" -m pytest -q -rs "${args[@]}"; then
        echo "[stress] pass $i/$passes ok in $(( $(date +%s) - start )) s (load: $(cut -d' ' -f1-3 /proc/loadavg))"
    else
        echo "[stress] pass $i/$passes FAILED after $(( $(date +%s) - start )) s"
        exit 1
    fi
done
echo "[stress] all $passes passes ok"

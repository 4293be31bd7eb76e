#!/usr/bin/env bash
# Runs every fuzz target for SECONDS each (default 600), one after another, after seeding
# the corpora (seed-corpus.sh). Logs go to fuzz/logs/TARGET.log; a crash, a timeout (> 10 s
# for one input) or more than 2 GiB RSS stops that target and leaves the input in
# fuzz/artifacts/TARGET/. The last line of each log has libFuzzer's execs and coverage.
# Usage: fuzz/run-all.sh [SECONDS] [TARGET...]
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
secs="${1:-600}"
shift || true
targets=("$@")
[ ${#targets[@]} -gt 0 ] || targets=(las ply tile_file checkpoint manifest signals)
cd "$here"
[ -d corpus/las ] || ./seed-corpus.sh
export RUSTC_BOOTSTRAP=1
cargo fuzz build -O
mkdir -p logs
for t in "${targets[@]}"; do
  echo "== $t for ${secs}s"
  cargo fuzz run -O "$t" "corpus/$t" -- \
    -max_total_time="$secs" -max_len=65536 -timeout=10 -rss_limit_mb=2048 \
    -print_final_stats=1 > "logs/$t.log" 2>&1 || echo "   $t stopped early: see fuzz/logs/$t.log"
  grep -E '^(#[0-9]+|stat::)' "logs/$t.log" | grep -E 'DONE|stat::number_of_executed_units|stat::peak_rss_mb' | tail -3
done

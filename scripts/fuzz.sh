#!/usr/bin/env bash
# Runs the cargo-fuzz targets for a while each (docs/fuzzing.md):
#   scripts/fuzz.sh [SECONDS] [TARGET...]      default: 60 s each, every target
# Builds them once (`cargo +nightly fuzz build`, skipped with FUZZ_NO_BUILD=1), then runs
# each binary as `cargo fuzz run` would, with the limits of docs/fuzzing.md. New corpus
# entries go to $FUZZ_WORK/corpus/<target>/ (default /tmp/iterfx-fuzz); the committed
# seeds in fuzz/corpus/<target>/ are only read. Crashes land in fuzz/artifacts/<target>/.
# One line per target (executions, coverage, result) is appended to $FUZZ_WORK/summary.txt.
set -euo pipefail
cd "$(dirname "$0")/.."
secs=${1:-60}
shift || true
work=${FUZZ_WORK:-/tmp/iterfx-fuzz}
targets=("$@")
if [ ${#targets[@]} -eq 0 ]; then
    mapfile -t targets < <(cargo +nightly fuzz list)
fi
if [ "${FUZZ_NO_BUILD:-0}" != 1 ]; then
    cargo +nightly fuzz build
fi
triple=$(rustc +nightly -vV | sed -n 's/^host: //p')
bin_dir="${CARGO_TARGET_DIR:-fuzz/target}/$triple/release"
mkdir -p "$work"
for t in "${targets[@]}"; do
    mkdir -p "$work/corpus/$t" "fuzz/artifacts/$t"
    log="$work/$t.log"
    start=$(date +%s)
    set +e
    "$bin_dir/$t" -artifact_prefix="fuzz/artifacts/$t/" "$work/corpus/$t" "fuzz/corpus/$t" \
        -max_total_time="$secs" -rss_limit_mb=1024 -malloc_limit_mb=512 -timeout=10 \
        -print_final_stats=1 >"$log" 2>&1
    rc=$?
    set -e
    took=$(($(date +%s) - start))
    execs=$(sed -n 's/^stat::number_of_executed_units: *//p' "$log")
    cov=$(grep -o 'cov: [0-9]* ft: [0-9]*' "$log" | tail -1 || true)
    if [ $rc -eq 0 ]; then result=ok; else result="FAILED (exit $rc, see $log)"; fi
    echo "$t: ${took}s, ${execs:-?} execs, ${cov:-?}, $result" | tee -a "$work/summary.txt"
done

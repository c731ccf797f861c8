#!/usr/bin/env bash
# The project's checks, identical locally and in CI: format, lints, tests, the README demo.
set -euo pipefail
cd "$(dirname "$0")/.."

echo "== cargo fmt --check"
cargo fmt --all -- --check

echo "== cargo clippy -D warnings"
cargo clippy --release --all-targets -- -D warnings

echo "== tests (README's test command)"
# The render-farm tests (tests/integration/farm_slurm.rs) use the Slurm cluster of SLURM_CONF
# (scripts/slurm-local.sh start; eval "$(bash scripts/slurm-local.sh env)"); without one they
# print `skipping:` and pass, unless ITERFX_REQUIRE_SLURM=1 (as .ci/run sets).
echo "   Slurm: SLURM_CONF=${SLURM_CONF:-unset}, ITERFX_REQUIRE_SLURM=${ITERFX_REQUIRE_SLURM:-0}"
# The --vdb tests (tests/integration/smoke_vdb.rs) read the files with OpenVDB's Python module
# (Debian: python3-openvdb); without it they print `skipping:` and pass, unless
# ITERFX_REQUIRE_OPENVDB=1 (as .ci/run sets).
echo "   OpenVDB: ITERFX_REQUIRE_OPENVDB=${ITERFX_REQUIRE_OPENVDB:-0}"
cargo test --release

echo "== README demo"
tmp=$(mktemp -d)
cargo run --release -- demo --output "$tmp/demo"
test -f "$tmp/demo/decompose/display_0.png"
rm -rf "$tmp"

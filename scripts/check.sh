#!/usr/bin/env bash
# The project's checks, identical locally and in CI: format, lints, tests, the README demo.
set -euo pipefail
cd "$(dirname "$0")/.."

echo "== cargo fmt --check"
cargo fmt --all -- --check

echo "== cargo clippy -D warnings"
cargo clippy --release --all-targets -- -D warnings

echo "== tests (README's test command)"
cargo test --release

echo "== README demo"
tmp=$(mktemp -d)
cargo run --release -- demo --output "$tmp/demo"
test -f "$tmp/demo/decompose/display_0.png"
rm -rf "$tmp"

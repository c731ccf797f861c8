#!/usr/bin/env bash
# Writes the seed corpus of every cargo-fuzz target to fuzz/corpus/<target>/ (the
# repository's fixtures and the small generated files of tests/integration/mutation.rs,
# the same seeds the mutation tests start from). See docs/fuzzing.md.
set -euo pipefail
cd "$(dirname "$0")/.."
out=${1:-fuzz/corpus}
mkdir -p "$out"
ITERFX_SEED_DIR="$(cd "$out" && pwd)" \
    cargo test --release --test integration mutation::write_seed_corpus -- --ignored --exact
du -sh "$out"

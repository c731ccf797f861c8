#![no_main]
//! cargo-fuzz target `depth`: the parser and its checks are `depth` in
//! tests/integration/parsers.rs (docs/fuzzing.md).

#[path = "../../tests/integration/parsers.rs"]
mod parsers;

libfuzzer_sys::fuzz_target!(|data: &[u8]| parsers::fuzz("depth", data));

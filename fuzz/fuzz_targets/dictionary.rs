#![no_main]
//! cargo-fuzz target `dictionary`: the parser and its checks are `dictionary` in
//! tests/integration/parsers.rs (docs/fuzzing.md).

#[path = "../../tests/integration/parsers.rs"]
mod parsers;

libfuzzer_sys::fuzz_target!(|data: &[u8]| parsers::fuzz("dictionary", data));

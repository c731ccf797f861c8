#![no_main]
//! cargo-fuzz target `stack_json`: the parser and its checks are `stack_json` in
//! tests/integration/parsers.rs (docs/fuzzing.md).

#[path = "../../tests/integration/parsers.rs"]
mod parsers;

libfuzzer_sys::fuzz_target!(|data: &[u8]| parsers::fuzz("stack_json", data));

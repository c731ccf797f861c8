#![no_main]
//! cargo-fuzz target `config`: the parser and its checks are `config` in
//! tests/integration/parsers.rs (docs/fuzzing.md).

#[path = "../../tests/integration/parsers.rs"]
mod parsers;

libfuzzer_sys::fuzz_target!(|data: &[u8]| parsers::fuzz("config", data));

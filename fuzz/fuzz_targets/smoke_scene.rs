#![no_main]
//! cargo-fuzz target `smoke_scene`: the parser and its checks are `smoke_scene` in
//! tests/integration/parsers.rs (docs/fuzzing.md).

#[path = "../../tests/integration/parsers.rs"]
mod parsers;

libfuzzer_sys::fuzz_target!(|data: &[u8]| parsers::fuzz("smoke_scene", data));

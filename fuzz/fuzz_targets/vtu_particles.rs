#![no_main]
//! cargo-fuzz target `vtu_particles`: the parser and its checks are `vtu_particles` in
//! tests/integration/parsers.rs (docs/fuzzing.md).

#[path = "../../tests/integration/parsers.rs"]
mod parsers;

libfuzzer_sys::fuzz_target!(|data: &[u8]| parsers::fuzz("vtu_particles", data));

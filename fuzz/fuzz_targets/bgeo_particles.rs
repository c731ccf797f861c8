#![no_main]
//! cargo-fuzz target `bgeo_particles`: the parser and its checks are `bgeo_particles` in
//! tests/integration/parsers.rs (docs/fuzzing.md).

#[path = "../../tests/integration/parsers.rs"]
mod parsers;

libfuzzer_sys::fuzz_target!(|data: &[u8]| parsers::fuzz("bgeo_particles", data));

#![no_main]
//! cargo-fuzz target `obj_mesh`: the parser and its checks are `obj_mesh` in
//! tests/integration/parsers.rs (docs/fuzzing.md).

#[path = "../../tests/integration/parsers.rs"]
mod parsers;

libfuzzer_sys::fuzz_target!(|data: &[u8]| parsers::fuzz("obj_mesh", data));

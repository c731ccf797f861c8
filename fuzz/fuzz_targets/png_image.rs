#![no_main]
//! cargo-fuzz target `png_image`: the parser and its checks are `png_image` in
//! tests/integration/parsers.rs (docs/fuzzing.md).

#[path = "../../tests/integration/parsers.rs"]
mod parsers;

libfuzzer_sys::fuzz_target!(|data: &[u8]| parsers::fuzz("png_image", data));

#![no_main]
//! cargo-fuzz target `gaze_track`: the parser and its checks are `gaze_track` in
//! tests/integration/parsers.rs (docs/fuzzing.md).

#[path = "../../tests/integration/parsers.rs"]
mod parsers;

libfuzzer_sys::fuzz_target!(|data: &[u8]| parsers::fuzz("gaze_track", data));

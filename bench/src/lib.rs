//! `iterfx-bench`: benchmarks of the iterfx solvers whose results (with the machine and
//! commit) go into `docs/BENCHMARKS.md`. Each benchmark is a function returning a
//! serialisable report and writing its CSV / JSON / PNG files; [`cli`] only parses flags
//! and prints. The crate uses only iterfx's public API, so the `iterfx` binary carries none
//! of this code.

// Index loops over small fixed dimensions (displays, channels) read like the equations.
#![allow(clippy::needless_range_loop)]

pub mod cli;
pub mod common;
pub mod decompose;
pub mod plot;
pub mod smoke;
pub mod smoke3;
pub mod upres;
pub mod upres_reference;

//! iterfx: iterative solvers for physics-based simulations and displays
//! (O. Mercier, 2018) as batch frame processors.
//!
//! The binary `iterfx` forwards its arguments to [`cli::main`]. The solver cores
//! (`upres`, `smoke`, `decompose`) are in-memory and never touch files;
//! `pipeline` and `io` wrap them with frame sequences, reports and atomic outputs.

// Index loops over small fixed dimensions (displays, channels) read like the equations.
#![allow(clippy::needless_range_loop)]

pub mod cli;
pub mod decompose;
pub mod diff;
pub mod fft2;
pub mod geom;
pub mod io;
pub mod math;
pub mod pipeline;
pub mod raster;
pub mod smoke;
pub mod spatial;
pub mod upres;

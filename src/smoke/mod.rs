//! `iterfx smoke`: model-reduced smoke with local divergence-free bases, thesis chapter 3.
//! Three phases, one folder each:
//!
//! 1. [`basis`]: the basis templates of §3.4 and Appendix 3.9, built once for every scene
//!    (constraint system, its roots, tabulation, measured properties);
//! 2. [`model`]: the reduced velocity model of §3.5 over a lattice of those bases, in 2D
//!    and 3D behind one trait (interaction coefficients, force projection, transport,
//!    energy cascade, deformed bases);
//! 3. [`sim`]: the simulation of §3.5–3.7 that drives a model: the scene description,
//!    the time loop, coverage strategies, particles, forces, obstacle coupling,
//!    diagnostics and the voxel volume written with `--vdb`.

pub mod basis;
pub mod model;
pub mod sim;

//! `iterfx decompose`: optimal multifocal decomposition, thesis chapter 4.
//!
//! Files by section: [`geometry`] and [`kernels`] (§4.3.2, Eq. 4.5), [`system`]
//! (Eqs. 4.3–4.7), [`jacobi`] (Eqs. 4.8–4.9, blur gradient Eqs. 4.12–4.15),
//! [`gaze`] (§4.4.1, Eqs. 4.10–4.11), [`linear`] and [`narain`] (the baselines of
//! §4.6), [`admm`] (beyond the paper), [`synth`] (focal stacks from RGB-D),
//! [`solve`] (Algorithm 4.1 for any solver), [`metrics`] (§4.6.1 RMSE).

pub mod admm;
pub mod conv;
pub mod gaze;
pub mod geometry;
pub mod jacobi;
pub mod kernels;
pub mod linear;
pub mod metrics;
pub mod narain;
pub mod params;
pub mod scene;
pub mod solve;
pub mod solve_log;
pub mod synth;
pub mod system;

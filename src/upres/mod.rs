//! `iterfx upres`: surface turbulence for particle liquids, thesis chapter 2.
//!
//! One file per stage of Figure 2.2: [`init`] (§2.3.2), [`advect`] (Eq. 2.4), [`band`]
//! (Eqs. 2.5–2.9), [`normals`] (Algorithm 2.1), [`regularise`] (Eqs. 2.10–2.12),
//! [`maintain`] (insertion/deletion), [`ghost`] (§2.3.5), [`curvature`] (Eq. 2.13,
//! Appendix 2.7), [`laplacian`] (Eq. 2.15 and variants), [`wave`] (Algorithm 2.2) and
//! [`wrinkle`] (§2.C); [`surface`] runs the maintenance loop and [`sim`] a whole frame on
//! owned, checkpointable state. No file here touches paths: `cli::upres` does the IO.

pub mod advect;
pub mod band;
pub mod compare;
pub mod correspondence;
pub mod curvature;
pub mod ghost;
pub mod init;
pub mod kernel;
pub mod laplacian;
pub mod maintain;
pub mod mantaflow;
pub mod normals;
pub mod params;
pub mod preview;
pub mod regularise;
pub mod sim;
pub mod surface;
#[cfg(test)]
pub(crate) mod testpts;
pub mod wave;
pub mod wrinkle;

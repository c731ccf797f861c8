//! `iterfx upres`: surface turbulence for particle liquids, thesis chapter 2 (issue 3).
//!
//! Landed so far: [`correspondence`] (coarse-particle displacements between frames, the
//! input of the advection of §2.3.1, Eq. 2.4). The surface, maintenance and wave
//! stages are not implemented yet.

pub mod advect;
pub mod band;
pub mod correspondence;
pub mod curvature;
pub mod ghost;
pub mod init;
pub mod kernel;
pub mod laplacian;
pub mod maintain;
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

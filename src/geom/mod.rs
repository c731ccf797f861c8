//! Geometry shared by the particle solvers: vectors, and (later) obstacle shapes.

pub mod vec3;

pub use vec3::V3;

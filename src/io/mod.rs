//! Files in and out: typed errors that name the path, atomic writes, PNG and EXR images,
//! particle frames (PLY, legacy and XML VTK, classic BGEO, XYZ text), obstacle meshes (OBJ, PLY), point-set PLY
//! output, OpenVDB volume output and checkpoints.
//!
//! Every fallible function here returns [`IoError`], whose message is one line that starts
//! with the file's path. Outputs go through [`atomic::write_atomic`], so a file that exists
//! under its final name is complete (what `--resume` relies on).

pub mod atomic;
pub mod bgeo;
pub mod checkpoint;
pub mod error;
pub(crate) mod guard;
pub mod hash;
pub mod image;
pub mod json;
pub mod mesh;
pub mod particles;
pub mod ply;
pub mod ply_out;
pub mod stack;
pub mod vdb;
pub mod vtk;
pub mod vtu;

pub use error::IoError;

//! Geometry shared by the particle solvers: vectors, obstacle shapes (spheres, boxes,
//! triangle meshes) with signed distances and closest points, and the domain walls.

pub mod mesh;
pub mod sdf;
pub mod shape;
pub mod vec3;

pub use mesh::{MeshError, TriMesh};
pub use shape::{mirror, Aabb, Closest, PlacedShape, Shape, Side, Transform, Wall, Walls};
pub use vec3::V3;

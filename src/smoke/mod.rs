//! `iterfx smoke`: model-reduced smoke with local divergence-free bases, thesis chapter 3
//! (issue 4). So far the basis construction of §3.4 and Appendix 3.9: the constraint
//! system and its solver ([`constraints`], [`homotopy`]), the analytic templates and their
//! scaling ([`basis`]), the tabulated templates with fast C¹ evaluation and quadrature
//! ([`template`]), and the measured properties that `iterfx smoke basis` prints
//! ([`measure`]). The 2D dynamics of §3.5 build on them: the basis lattice ([`lattice`]),
//! the interaction dictionary and per-basis cache ([`dictionary`]; 3D: [`interact3`]; the
//! file format of both: [`dictfile`]), force projection by
//! multicolour Gauss–Seidel ([`project`]), rigid transport ([`transport`]) and the energy
//! cascade ([`cascade`]). Read `notes/smoke-basis.md` for the errata of the text applied
//! here.

pub mod basis;
pub mod build;
pub mod cascade;
pub mod constraints;
pub mod coupling;
pub mod dictfile;
pub mod dictionary;
pub mod fields;
pub mod homotopy;
pub mod interact3;
pub mod lattice;
pub mod lattice3;
pub mod measure;
pub mod model;
pub mod model2;
pub mod model3;
pub mod particles;
pub mod project;
pub mod scene;
pub mod sim;
pub mod template;
pub mod transport;
pub mod volume;
pub mod warp;

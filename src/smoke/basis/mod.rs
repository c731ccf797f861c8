//! Phase 1 of `iterfx smoke`, the basis construction of thesis §3.4 and Appendix 3.9,
//! done once and independent of any scene: the constraint system of the 2D templates and
//! its solver ([`constraints`], by total-degree homotopy continuation: [`homotopy`]), the
//! analytic templates, their scaling and the 3D extrusion ([`analytic`]), the templates
//! tabulated for fast C¹ evaluation and quadrature ([`tabulated`]), and the measured
//! properties that `iterfx smoke basis` prints ([`measure`]).

pub mod analytic;
pub mod constraints;
pub mod homotopy;
pub mod measure;
pub mod tabulated;

//! The reduced velocity model as the smoke simulation sees it: one trait over the 2D
//! lattice of §3.4–3.5 and the 3D lattice of collocated x-, y-, z-aligned triplets
//! (§3.4.6), so the time loop, the scenes, the coverage strategies and the outputs are
//! written once for both dimensions.
//!
//! Conventions shared by every implementation:
//! * Positions and velocities are [`V3`] in scene units (the k = 1 support is one unit);
//!   a 2D model ignores z on input and returns z = 0.
//! * Bases have a fixed flat index `0..len()`: the candidate set never changes during a
//!   run. Coverage strategies (§3.6) switch bases on and off with [`Model::set_active`];
//!   an inactive basis has coefficient 0 and never receives any (projection, transport
//!   and cascade skip it and renormalise over active bases only).
//! * A basis may carry a [`Warp`] (§3.6.1 deformation near curved boundaries): its
//!   velocity at x is then J_M(u) · b(u) with u = M⁻¹(x). Interaction coefficients stay
//!   those of the undeformed basis, as in the thesis.
//! * Every operation gives the same bits at any thread count.
//!
//! Phase 2 of `iterfx smoke`, the reduced model of §3.4.1 and §3.5, lives in this folder:
//! * the lattices of bases: [`lattice_2d`] (anisotropic layers k = (2^a, 2^b)) and
//!   [`lattice_3d`] (isotropic layers of collocated x-, y-, z-aligned triplets);
//! * the interaction coefficients of §3.5.4 (Gram entries, transport and rotation
//!   coefficients): [`interactions_2d`] stores them per basis pair (the dictionary),
//!   [`interactions_3d`] as per-offset stencils of the regular lattice; both save to the
//!   one file format of [`dictionary_file`];
//! * the two implementations of [`Model`]: [`reduced_2d::Model2`] and
//!   [`reduced_3d::Model3`], built for a scene by [`factory`];
//! * the model's dynamics: force projection by Gauss–Seidel or conjugate gradients
//!   ([`projection`], §3.5.1), coefficient transport ([`transport`], §3.5.2), the energy
//!   cascade ([`cascade`], §3.5.3) and bases deformed near curved boundaries ([`warp`],
//!   §3.6.1).

pub mod cascade;
pub mod dictionary_file;
pub mod factory;
pub mod interactions_2d;
pub mod interactions_3d;
pub mod lattice_2d;
pub mod lattice_3d;
pub mod projection;
pub mod reduced_2d;
pub mod reduced_3d;
pub mod split_cg;
pub mod transport;
pub mod warp;

use std::fmt::Debug;
use std::sync::Arc;

use crate::geom::vec3::V3;
use crate::math::Real;
use crate::smoke::model::projection::{GsParams, GsReport};
use crate::smoke::model::transport::MoveReport;

/// A sample of a force field at a point (e.g. buoyancy at one smoke particle): position,
/// force density and quadrature weight (particle volume).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ForceSample {
    pub x: V3,
    pub f: V3,
    pub w: Real,
}

/// A deformation M of one basis support (§3.6.1), from the undeformed axis-aligned
/// support to the deformed one.
pub trait Warp: Send + Sync + Debug {
    /// Axis-aligned bounds (lo, hi) of the deformed support.
    fn bounds(&self) -> (V3, V3);
    /// u = M⁻¹(x) (a point of the undeformed support) and the Jacobian J_M(u) (row-major,
    /// J[r][c] = ∂M_r/∂u_c), or `None` when x is outside the deformed support.
    fn pull(&self, x: V3) -> Option<(V3, [[Real; 3]; 3])>;
}

/// A failure of a model operation (wrong lengths, non-finite values). Messages name the
/// basis or layer involved.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{0}")]
pub struct ModelError(pub String);

/// What one transport step did (Eqs. 3.21–3.24).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct TransportReport {
    /// Translation part (Eq. 3.21, 3.23).
    pub moved: MoveReport,
    /// Σ |coefficient| redistributed by rotation (Eq. 3.24; 0 in 2D).
    pub rotated: Real,
}

/// The reduced velocity field u(x) = Σ_i c_i b_i(x) and its dynamics.
pub trait Model: Send + Sync {
    /// 2 or 3.
    fn dim(&self) -> usize;
    /// Number of candidate bases (active or not).
    fn len(&self) -> usize;
    fn is_empty(&self) -> bool {
        self.len() == 0
    }
    /// Number of frequency layers, coarsest first.
    fn layers(&self) -> usize;
    /// Frequency of layer `l` (2D: k_z = 0). For a 3D layer this is the triplet's
    /// frequency (isotropic layers: all three equal).
    fn layer_k(&self, l: usize) -> [u32; 3];
    /// Layer of basis i.
    fn layer_of(&self, i: usize) -> usize;
    /// Centre of basis i.
    fn centre(&self, i: usize) -> V3;
    /// Half extents of the (undeformed) support of basis i (2D: z = +∞ is not used; 0).
    fn support_half(&self, i: usize) -> V3;
    /// Which bases take part in the dynamics.
    fn active(&self) -> &[bool];
    /// Replace the active set (length `len()`); callers zero the coefficients of bases
    /// they switch off.
    fn set_active(&mut self, active: Vec<bool>) -> Result<(), ModelError>;
    /// Attach (or with `None` remove) the deformation of basis i.
    fn set_warp(&mut self, i: usize, warp: Option<Arc<dyn Warp>>);
    /// u(x) = Σ_i c_i b_i(x) over active bases (Eq. 3.3), warps applied.
    fn velocity(&self, c: &[Real], x: V3) -> V3;
    /// ⟨b_i, f⟩ ≈ Σ_p w_p b_i(x_p) · f_p for every basis (0 for inactive ones), undeformed
    /// bases (the thesis projects without deformation, §3.6.2).
    fn rhs(&self, samples: &[ForceSample]) -> Vec<Real>;
    /// Solve BᵀB c = rhs on the active bases by multicolour Gauss–Seidel (§3.5.1),
    /// warm-started from `c`.
    fn project(&self, rhs: &[Real], c: &mut [Real], gs: GsParams) -> GsReport;
    /// Drops what the projection keeps from solve to solve for an unchanged active set
    /// (copied rows; memory stays allocated), so the next solve pays for the copy as one
    /// after an active-set change does. For benchmarks; no effect on results.
    fn forget_rows(&self) {}
    /// Rigid transport by Δt (Eqs. 3.21, 3.23) and, in 3D, rotation (Eq. 3.24), both with
    /// L¹-normalised redistribution over active bases: the coefficients `c` move in the
    /// flow of their own field.
    fn transport(&self, c: &[Real], dt: Real) -> Result<(Vec<Real>, TransportReport), ModelError> {
        self.transport_by(c, c, dt)
    }
    /// Transport of `c` with the displacements and rotations (the interactions t_ij, r_ij)
    /// taken from the field of `by` instead: §3.6.2 adds the boundary-flow coefficients to
    /// the fluid's when computing the interactions, so `by` = c + c_boundary there.
    fn transport_by(
        &self,
        c: &[Real],
        by: &[Real],
        dt: Real,
    ) -> Result<(Vec<Real>, TransportReport), ModelError>;
    /// One step of the energy cascade (Eqs. 3.25–3.27) over active bases; the finest layer
    /// dissipates.
    fn cascade(&self, c: &[Real]) -> Result<Vec<Real>, ModelError>;
}

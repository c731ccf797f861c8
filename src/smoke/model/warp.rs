//! Basis deformation near curved boundaries (thesis §3.6.1).
//!
//! [`BilinearWarp`] is the map M from a basis' axis-aligned support (centre c, half sizes
//! h) to a deformed support given by its 4 (2D, bilinear) or 8 (3D, trilinear) corners. The
//! model evaluates a warped basis at x as A(u)·b(u) with u = M⁻¹(x), where M⁻¹ is computed
//! by Newton iterations (≤ 5 by default, as in the thesis) and A is what [`Warp::pull`]
//! returns:
//! - [`Scaling::Jacobian`] (default, the thesis' "M(b(M⁻¹(x)))" read as the push-forward of
//!   a vector): A = J_M(u).
//! - [`Scaling::Piola`]: A = J_M(u)/det J_M(u), the contravariant Piola transform. Its
//!   divergence is div_x v = div_u b / det J_M = 0 for *any* M, whereas the plain J_M·b is
//!   divergence-free only when J_M is constant (M affine: div_x = tr(J ∇b J⁻¹) = tr ∇b = 0,
//!   whatever det J). This is the footnote of §3.6.1 made precise: displacing one corner
//!   by squash + stretch is affine and keeps the field divergence-free; a general bilinear
//!   M (corners moved independently) does not, unless the Piola factor is used.
//!
//! [`deform`] builds the deformation of §3.6.1 from the fluid-domain SDF (positive in the
//! fluid, [`crate::geom::sdf::FluidDomain`]). Choices where the thesis is silent:
//! - "1/4 their support" is a quarter of the smallest full support width: a basis is
//!   dropped when SDF(centre) < min_a(2 h_a)/4 (also when the centre is in the solid).
//! - A "corner inside" has SDF < 0; the support is left undeformed when all 2^dim corners
//!   have SDF ≥ 0 (edges or faces crossing a thin obstacle are not detected, as in the text).
//! - "Uniformly squash along the SDF gradient g, opposite corner o fixed" is the affine map
//!   x ↦ x − (1−s)(g·(x−o)) g, with the largest s (smallest squash) that brings the corner
//!   out (sphere tracing then bisection along the corner's straight path; the moved corner
//!   gets SDF ≥ 1e-9 × width, a margin against rounding). s < `min_squash` (default 1/4), a gradient that does not point from o
//!   towards the outside, or no exit → the basis is dropped.
//! - The stretch is perpendicular to g, uniform (factor 1/s in 2D, 1/√s in 3D, so the
//!   area/volume is exactly recovered), about the centroid of the squashed support.
//! - Pass 1 visits the corners inside the solid deepest first (depth measured before the
//!   pass), re-checking each one before squashing it. Pass 2 squashes the corners still
//!   inside without stretching, in index order, repeated up to `second_pass_sweeps` (8)
//!   times (two corners pushing each other back converge geometrically); corners still
//!   inside after that → dropped.
//! - Every step is affine, so the deformed supports are parallelograms (parallelepipeds):
//!   with [`Scaling::Jacobian`] the warped bases stay divergence-free, and their
//!   area/volume is the original one unless pass 2 was needed (then it is smaller).
//! - In 2D the SDF is read in the plane z = centre.z and its gradient projected onto it.
//! - Interaction coefficients stay those of the undeformed basis (the thesis does so).

// `!(a < b)` is deliberate throughout: it also rejects NaN.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

use crate::geom::sdf::Sdf;
use crate::geom::vec3::V3;
use crate::math::Real;
use crate::smoke::model::Warp;

type M3 = [[Real; 3]; 3];

/// Newton settings for M⁻¹.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct NewtonParams {
    /// Plain Newton iterations before the damped fallback (the thesis: ≤ 5).
    pub max_iterations: usize,
    /// Damped-Newton (backtracking) iterations tried when plain Newton has not converged.
    pub fallback_iterations: usize,
    /// Converged when |M(u) − x| ≤ tolerance · max(max h, |c|∞, 1).
    pub tolerance: Real,
}

impl Default for NewtonParams {
    fn default() -> Self {
        NewtonParams {
            max_iterations: 5,
            fallback_iterations: 50,
            tolerance: 1e-14,
        }
    }
}

/// What [`Warp::pull`] returns as the matrix applied to b(u).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum Scaling {
    /// J_M(u): the thesis' mapping (divergence-free for affine M only).
    #[default]
    Jacobian,
    /// J_M(u) / det J_M(u): the Piola transform, divergence-free for every M.
    Piola,
}

/// A failure to build a warp.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum WarpError {
    #[error("warp: need 4 (2D) or 8 (3D) corners, got {0}")]
    CornerCount(usize),
    #[error("warp: non-finite centre, half size or corner")]
    NotFinite,
    #[error("warp: half sizes must be positive on the used axes, got {0:?}")]
    BadHalf([Real; 3]),
    #[error("warp: the deformed support is folded or degenerate (det J = {det} at s = {s:?})")]
    Folded { det: Real, s: [Real; 3] },
}

/// The result of M⁻¹(x).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Inverse {
    /// The point of the undeformed support (may lie outside it, see `inside`).
    pub u: V3,
    /// Newton iterations used (plain ones, plus fallback ones when `damped`).
    pub iterations: usize,
    /// Whether the damped fallback was needed.
    pub damped: bool,
    /// Whether u is in the undeformed support (to 1e-12 of its size).
    pub inside: bool,
}

/// The bilinear (2D) or trilinear (3D) map M from the support [c − h, c + h] to the
/// deformed support with the given corners. Corner k has reference position
/// c + ((bit0(k) ? 1 : −1) h_x, (bit1(k) ? 1 : −1) h_y, (bit2(k) ? 1 : −1) h_z).
/// In 2D z passes through unchanged (J row and column z are those of the identity).
#[derive(Clone, Debug, PartialEq)]
pub struct BilinearWarp {
    dim: usize,
    centre: V3,
    half: V3,
    corners: [V3; 8],
    newton: NewtonParams,
    scaling: Scaling,
    lo: V3,
    hi: V3,
}

/// The reference corner k of the support (2^dim corners).
pub fn reference_corner(centre: V3, half: V3, dim: usize, k: usize) -> V3 {
    let mut p = centre;
    for a in 0..dim.min(3) {
        let sg = if (k >> a) & 1 == 1 { 1.0 } else { -1.0 };
        p.0[a] += sg * half[a];
    }
    p
}

fn det3(m: &M3) -> Real {
    m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1])
        - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
        + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0])
}

/// Solves m·x = b by Cramer's rule; `None` when singular or not finite. Hand-written on
/// purpose, as `upres::normals::solve3`: nalgebra's 3×3 LU costs ~5× as much per call.
fn solve3(m: &M3, b: V3) -> Option<V3> {
    let d = det3(m);
    if d == 0.0 || !d.is_finite() {
        return None;
    }
    let mut x = V3::ZERO;
    for c in 0..3 {
        let mut mc = *m;
        for r in 0..3 {
            mc[r][c] = b[r];
        }
        x.0[c] = det3(&mc) / d;
    }
    x.is_finite().then_some(x)
}

impl BilinearWarp {
    /// A warp of the support (centre, half) onto `corners` (4 → 2D, 8 → 3D). Checks that
    /// everything is finite, the used half sizes are positive, and det J > 0 on the
    /// 3^dim points s ∈ {0, ½, 1}^dim (corners, edge and face midpoints, centre).
    pub fn new(centre: V3, half: V3, corners: &[V3]) -> Result<BilinearWarp, WarpError> {
        let dim = match corners.len() {
            4 => 2,
            8 => 3,
            n => return Err(WarpError::CornerCount(n)),
        };
        if !centre.is_finite() || !half.is_finite() || !corners.iter().all(|c| c.is_finite()) {
            return Err(WarpError::NotFinite);
        }
        if (0..dim).any(|a| half[a] <= 0.0) {
            return Err(WarpError::BadHalf(half.0));
        }
        let mut cs = [V3::ZERO; 8];
        for (k, c) in cs.iter_mut().enumerate() {
            *c = corners[k % corners.len()];
            if dim == 2 {
                c.0[2] = centre[2];
            }
        }
        let mut lo = V3([Real::INFINITY; 3]);
        let mut hi = V3([Real::NEG_INFINITY; 3]);
        for c in &cs[..1 << dim] {
            lo = lo.min(*c);
            hi = hi.max(*c);
        }
        if dim == 2 {
            lo.0[2] = centre[2] - half[2];
            hi.0[2] = centre[2] + half[2];
        }
        let w = BilinearWarp {
            dim,
            centre,
            half,
            corners: cs,
            newton: NewtonParams::default(),
            scaling: Scaling::default(),
            lo,
            hi,
        };
        // det J is the local area/volume ratio (1 for the identity).
        for i in 0..3usize.pow(dim as u32) {
            let s = [
                (i % 3) as Real * 0.5,
                ((i / 3) % 3) as Real * 0.5,
                (i / 9) as Real * 0.5,
            ];
            let det = det3(&w.jacobian(w.unit_to_ref(s)));
            if !(det > 1e-12) {
                return Err(WarpError::Folded { det, s });
            }
        }
        Ok(w)
    }

    /// M = identity on the support.
    pub fn identity(centre: V3, half: V3, dim: usize) -> Result<BilinearWarp, WarpError> {
        let dim = if dim == 2 { 2 } else { 3 };
        let cs: Vec<V3> = (0..1 << dim)
            .map(|k| reference_corner(centre, half, dim, k))
            .collect();
        BilinearWarp::new(centre, half, &cs)
    }

    /// The same warp with other Newton settings.
    pub fn with_newton(mut self, newton: NewtonParams) -> BilinearWarp {
        self.newton = newton;
        self
    }

    /// The same warp with another [`Scaling`].
    pub fn with_scaling(mut self, scaling: Scaling) -> BilinearWarp {
        self.scaling = scaling;
        self
    }

    pub fn dim(&self) -> usize {
        self.dim
    }
    pub fn centre(&self) -> V3 {
        self.centre
    }
    pub fn half(&self) -> V3 {
        self.half
    }
    pub fn scaling(&self) -> Scaling {
        self.scaling
    }
    /// The 2^dim deformed corners.
    pub fn corners(&self) -> &[V3] {
        &self.corners[..1 << self.dim]
    }

    /// Local coordinates s ∈ [0, 1]^dim of a reference point u.
    fn ref_to_unit(&self, u: V3) -> [Real; 3] {
        let mut s = [0.0; 3];
        for (a, sa) in s.iter_mut().enumerate().take(self.dim) {
            *sa = (u[a] - (self.centre[a] - self.half[a])) / (2.0 * self.half[a]);
        }
        s
    }

    fn unit_to_ref(&self, s: [Real; 3]) -> V3 {
        let mut u = self.centre;
        for (a, sa) in s.iter().enumerate().take(self.dim) {
            u.0[a] = self.centre[a] - self.half[a] + 2.0 * self.half[a] * sa;
        }
        u
    }

    fn weight(&self, k: usize, s: &[Real; 3], skip: usize) -> Real {
        let mut w = 1.0;
        for (a, sa) in s.iter().enumerate().take(self.dim) {
            if a != skip {
                w *= if (k >> a) & 1 == 1 { *sa } else { 1.0 - sa };
            }
        }
        w
    }

    /// M(u).
    pub fn forward(&self, u: V3) -> V3 {
        let s = self.ref_to_unit(u);
        let mut p = V3::ZERO;
        for k in 0..1 << self.dim {
            p += self.corners[k] * self.weight(k, &s, usize::MAX);
        }
        if self.dim == 2 {
            p.0[2] = u[2];
        }
        p
    }

    /// J_M(u), row-major: J[r][c] = ∂M_r/∂u_c.
    pub fn jacobian(&self, u: V3) -> M3 {
        let s = self.ref_to_unit(u);
        let mut j = [[0.0; 3]; 3];
        if self.dim == 2 {
            j[2][2] = 1.0;
        }
        for a in 0..self.dim {
            let mut d = V3::ZERO;
            for k in (0..1 << self.dim).filter(|k| (k >> a) & 1 == 0) {
                d += (self.corners[k | (1 << a)] - self.corners[k]) * self.weight(k, &s, a);
            }
            let d = d / (2.0 * self.half[a]);
            for (r, row) in j.iter_mut().enumerate().take(self.dim) {
                row[a] = d[r];
            }
        }
        j
    }

    /// det J_M(u).
    pub fn det(&self, u: V3) -> Real {
        det3(&self.jacobian(u))
    }

    /// The matrix applied to b(u) according to [`Self::scaling`].
    pub fn flow_matrix(&self, u: V3) -> M3 {
        let j = self.jacobian(u);
        match self.scaling {
            Scaling::Jacobian => j,
            Scaling::Piola => {
                let d = det3(&j);
                j.map(|r| r.map(|v| v / d))
            }
        }
    }

    /// Area (2D) / volume (3D) of the deformed support, ∫ det J over the reference support
    /// (2-point Gauss per axis: exact, det J has degree ≤ 2 per axis).
    pub fn volume(&self) -> Real {
        let g = [0.5 - 0.5 / 3f64.sqrt(), 0.5 + 0.5 / 3f64.sqrt()];
        let n = 1usize << self.dim;
        let mut sum = 0.0;
        for i in 0..n {
            let s = [g[i & 1], g[(i >> 1) & 1], g[(i >> 2) & 1]];
            sum += self.det(self.unit_to_ref(s));
        }
        sum / n as Real * self.reference_volume()
    }

    /// Area / volume of the undeformed support, Π 2h_a.
    pub fn reference_volume(&self) -> Real {
        (0..self.dim).map(|a| 2.0 * self.half[a]).product()
    }

    /// Whether M is affine to `tol` (every corner equals corner 0 plus the sum of the edge
    /// vectors along its set bits): the deformed support is a parallelogram/parallelepiped.
    pub fn is_affine(&self, tol: Real) -> bool {
        let c0 = self.corners[0];
        (0..1 << self.dim).all(|k| {
            let mut p = c0;
            for a in 0..self.dim {
                if (k >> a) & 1 == 1 {
                    p += self.corners[1 << a] - c0;
                }
            }
            (p - self.corners[k]).norm() <= tol
        })
    }

    fn residual(&self, u: V3, x: V3) -> V3 {
        let mut f = self.forward(u) - x;
        if self.dim == 2 {
            f.0[2] = 0.0;
        }
        f
    }

    /// u = M⁻¹(x): plain Newton from the support centre (≤ `max_iterations`), then damped
    /// Newton with backtracking. `None` when x is not finite, J is singular along the way, or
    /// neither converges.
    pub fn invert(&self, x: V3) -> Option<Inverse> {
        if !x.is_finite() {
            return None;
        }
        let scale = (0..self.dim)
            .map(|a| self.half[a].max(self.centre[a].abs()))
            .fold(1.0, Real::max);
        let tol = self.newton.tolerance * scale;
        let mut u = self.centre;
        if self.dim == 2 {
            u.0[2] = x[2];
        }
        let mut iterations = 0;
        let mut f = self.residual(u, x);
        while iterations < self.newton.max_iterations && f.norm() > tol {
            let Some(d) = solve3(&self.jacobian(u), f) else {
                break;
            };
            u -= d;
            iterations += 1;
            f = self.residual(u, x);
        }
        let mut damped = false;
        if !(f.norm() <= tol) {
            damped = true;
            if !u.is_finite() || !f.is_finite() {
                u = self.centre;
                if self.dim == 2 {
                    u.0[2] = x[2];
                }
                f = self.residual(u, x);
            }
            let mut k = 0;
            while f.norm() > tol {
                if k == self.newton.fallback_iterations {
                    return None;
                }
                let d = solve3(&self.jacobian(u), f)?;
                let mut lambda = 1.0;
                loop {
                    let cand = u - d * lambda;
                    let fc = self.residual(cand, x);
                    if fc.norm() < f.norm() {
                        u = cand;
                        f = fc;
                        break;
                    }
                    lambda *= 0.5;
                    if lambda < 1e-10 {
                        return None;
                    }
                }
                k += 1;
                iterations += 1;
            }
        }
        let s = self.ref_to_unit(u);
        let inside = s
            .iter()
            .take(self.dim)
            .all(|&v| (-1e-12..=1.0 + 1e-12).contains(&v));
        Some(Inverse {
            u,
            iterations,
            damped,
            inside,
        })
    }
}

impl Warp for BilinearWarp {
    fn bounds(&self) -> (V3, V3) {
        (self.lo, self.hi)
    }

    /// u = M⁻¹(x) and the matrix of [`Self::scaling`] (J_M(u) by default); `None` outside
    /// the deformed support or when the inversion fails.
    fn pull(&self, x: V3) -> Option<(V3, M3)> {
        let slack = 1e-12 * (0..self.dim).map(|a| self.half[a]).fold(1.0, Real::max);
        if (0..self.dim).any(|a| !(x[a] >= self.lo[a] - slack && x[a] <= self.hi[a] + slack)) {
            return None;
        }
        let inv = self.invert(x)?;
        inv.inside.then(|| (inv.u, self.flow_matrix(inv.u)))
    }
}

/// Settings of [`deform_with`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DeformParams {
    /// Drop a basis when SDF(centre) < `drop_fraction` × smallest full support width
    /// (thesis: 1/4).
    pub drop_fraction: Real,
    /// Smallest squash factor s accepted for one corner (default 1/4).
    pub min_squash: Real,
    /// Sweeps of the second (no-stretch) pass (default 8).
    pub second_pass_sweeps: usize,
    /// A squashed corner is brought to SDF ≥ `exit_margin` × smallest support width
    /// (default 1e-9), so that corners sliding along a face under a later stretch or squash
    /// do not re-enter by rounding, and pass 2 terminates.
    pub exit_margin: Real,
    /// Newton settings of the resulting warp.
    pub newton: NewtonParams,
    /// Scaling of the resulting warp.
    pub scaling: Scaling,
}

impl Default for DeformParams {
    fn default() -> Self {
        DeformParams {
            drop_fraction: 0.25,
            min_squash: 0.25,
            second_pass_sweeps: 8,
            exit_margin: 1e-9,
            newton: NewtonParams::default(),
            scaling: Scaling::Jacobian,
        }
    }
}

/// Why [`deform`] dropped a basis.
#[derive(Clone, Debug, PartialEq)]
pub enum DropReason {
    /// SDF(centre) = `distance` < `limit` (a quarter of the support).
    CentreTooClose { distance: Real, limit: Real },
    /// Corner `corner` could not be squashed out (`why`: no exit within `min_squash`, or
    /// the gradient points from the opposite corner into the solid, …).
    Squash { corner: usize, why: &'static str },
    /// Corners still inside the solid after the second pass.
    SecondPass { inside: Vec<usize> },
    /// Non-finite input, non-positive half size, or an invalid resulting warp.
    Invalid(String),
}

/// The outcome of [`deform`].
#[derive(Clone, Debug, PartialEq)]
pub enum Deformation {
    /// All corners are in the fluid: the basis is used as is.
    Undeformed,
    /// The deformed basis.
    Warped(Box<BilinearWarp>),
    /// The basis should be switched off.
    Dropped(DropReason),
}

/// What [`deform_with`] did.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct DeformTrace {
    /// Pass 1: (corner, squash factor s) of each squash + stretch.
    pub stretched: Vec<(usize, Real)>,
    /// Pass 2: (corner, squash factor s) of each squash without stretch.
    pub squashed: Vec<(usize, Real)>,
}

/// §3.6.1 with the default [`DeformParams`]; `half.z == 0` means a 2D basis (plane
/// z = centre.z). `sdf` is the fluid domain (positive in the fluid).
pub fn deform(centre: V3, half: V3, sdf: &dyn Sdf) -> Deformation {
    deform_with(centre, half, sdf, &DeformParams::default()).0
}

/// One squash of corner k along g about the opposite corner (`stretch`: then the
/// perpendicular stretch). Returns s, or `None` when the corner cannot get out.
fn squash_corner(
    corners: &mut [V3],
    k: usize,
    dim: usize,
    sdf: &dyn Sdf,
    min_squash: Real,
    margin: Real,
    stretch: bool,
) -> Result<Real, &'static str> {
    let n = corners.len();
    let p = corners[k];
    let o = corners[k ^ (n - 1)];
    let mut g = sdf.gradient(p);
    if dim == 2 {
        g.0[2] = 0.0;
    }
    let g = g.normalized();
    if g == V3::ZERO || !g.is_finite() {
        return Err("no SDF gradient at the corner");
    }
    // The corner moves along +g by (1 − s)|a|: needs a = g·(p − o) < 0.
    let a = g.dot(p - o);
    if !(a < 0.0) {
        return Err("the SDF gradient points from the opposite corner into the solid");
    }
    let len = -a;
    let tmax = (1.0 - min_squash) * len;
    let f = |t: Real| sdf.distance(p + g * t);
    // Sphere tracing (|SDF| never exceeds the distance to the exit), then bisection.
    let (mut t_in, mut t_out) = (0.0, None);
    let mut t: Real = 0.0;
    let min_step = tmax / 256.0;
    for _ in 0..1024 {
        let d = f(t);
        if d.is_nan() {
            return Err("SDF is NaN on the corner's path");
        }
        if d >= margin {
            t_out = Some(t);
            break;
        }
        t_in = t;
        if t >= tmax {
            break;
        }
        t = (t + (margin - d).max(min_step)).min(tmax);
    }
    let mut t_out = t_out.ok_or("the corner does not exit within the smallest squash")?;
    for _ in 0..100 {
        let m = 0.5 * (t_in + t_out);
        if m <= t_in || m >= t_out {
            break;
        }
        if f(m) >= margin {
            t_out = m;
        } else {
            t_in = m;
        }
    }
    let s = 1.0 - t_out / len;
    if !(s >= min_squash) || s > 1.0 {
        return Err("the corner does not exit within the smallest squash");
    }
    for c in corners.iter_mut() {
        *c -= g * ((1.0 - s) * g.dot(*c - o));
    }
    // The squash moves corner k onto p + g t_out exactly in exact arithmetic; keep it
    // exactly there so its SDF ≥ 0 holds in floating point too.
    corners[k] = p + g * t_out;
    if stretch {
        let fac = if dim == 2 { 1.0 / s } else { 1.0 / s.sqrt() };
        let m = corners.iter().fold(V3::ZERO, |acc, &c| acc + c) / n as Real;
        for c in corners.iter_mut() {
            let r = *c - m;
            *c += (r - g * g.dot(r)) * (fac - 1.0);
        }
    }
    Ok(s)
}

/// §3.6.1: drop, keep or deform the support (centre, half) against the fluid-domain `sdf`
/// (see the module doc for every choice), with what was done.
pub fn deform_with(
    centre: V3,
    half: V3,
    sdf: &dyn Sdf,
    params: &DeformParams,
) -> (Deformation, DeformTrace) {
    let mut trace = DeformTrace::default();
    let dim = if half[2] == 0.0 { 2 } else { 3 };
    if !centre.is_finite() || !half.is_finite() || (0..dim).any(|a| !(half[a] > 0.0)) {
        let msg = format!("bad support centre {:?} half {:?}", centre.0, half.0);
        return (Deformation::Dropped(DropReason::Invalid(msg)), trace);
    }
    let width = (0..dim)
        .map(|a| 2.0 * half[a])
        .fold(Real::INFINITY, Real::min);
    let limit = params.drop_fraction * width;
    let margin = params.exit_margin * width;
    let dc = sdf.distance(centre);
    if !(dc >= limit) {
        let r = DropReason::CentreTooClose {
            distance: dc,
            limit,
        };
        return (Deformation::Dropped(r), trace);
    }
    let n = 1usize << dim;
    let mut corners: Vec<V3> = (0..n)
        .map(|k| reference_corner(centre, half, dim, k))
        .collect();
    let depth: Vec<Real> = corners.iter().map(|&c| sdf.distance(c)).collect();
    if depth.iter().any(|d| d.is_nan()) {
        let msg = "SDF is NaN at a corner".to_string();
        return (Deformation::Dropped(DropReason::Invalid(msg)), trace);
    }
    if depth.iter().all(|&d| d >= 0.0) {
        return (Deformation::Undeformed, trace);
    }
    // Pass 1: squash + stretch, deepest corner first.
    let mut order: Vec<usize> = (0..n).filter(|&k| depth[k] < 0.0).collect();
    order.sort_by(|&a, &b| depth[a].total_cmp(&depth[b]).then(a.cmp(&b)));
    for k in order {
        if sdf.distance(corners[k]) >= 0.0 {
            continue;
        }
        match squash_corner(&mut corners, k, dim, sdf, params.min_squash, margin, true) {
            Ok(s) => trace.stretched.push((k, s)),
            Err(why) => {
                return (
                    Deformation::Dropped(DropReason::Squash { corner: k, why }),
                    trace,
                )
            }
        }
    }
    // Pass 2: squash without stretch until every corner is in the fluid.
    for _ in 0..params.second_pass_sweeps {
        let mut any = false;
        for k in 0..n {
            if sdf.distance(corners[k]) >= 0.0 {
                continue;
            }
            any = true;
            match squash_corner(&mut corners, k, dim, sdf, params.min_squash, margin, false) {
                Ok(s) => trace.squashed.push((k, s)),
                Err(why) => {
                    let r = DropReason::Squash { corner: k, why };
                    return (Deformation::Dropped(r), trace);
                }
            }
        }
        if !any {
            break;
        }
    }
    let inside: Vec<usize> = (0..n)
        .filter(|&k| !(sdf.distance(corners[k]) >= 0.0))
        .collect();
    if !inside.is_empty() {
        return (
            Deformation::Dropped(DropReason::SecondPass { inside }),
            trace,
        );
    }
    match BilinearWarp::new(centre, half, &corners) {
        Ok(w) => (
            Deformation::Warped(Box::new(
                w.with_newton(params.newton).with_scaling(params.scaling),
            )),
            trace,
        ),
        Err(e) => (
            Deformation::Dropped(DropReason::Invalid(e.to_string())),
            trace,
        ),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geom::sdf::FluidDomain;
    use crate::geom::shape::tests::RandomV3;
    use crate::geom::shape::{PlacedShape, Shape, Transform, Walls};
    use crate::math::SplitMix64;
    use crate::smoke::basis::tabulated::Template2;
    use std::sync::Arc;

    fn mat_close(a: &M3, b: &M3, tol: Real) -> bool {
        (0..3).all(|r| (0..3).all(|c| (a[r][c] - b[r][c]).abs() <= tol))
    }

    const I3: M3 = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];

    fn random_warp(rng: &mut SplitMix64, dim: usize, amount: Real) -> BilinearWarp {
        let centre = rng.v3(-1.0, 1.0);
        let hw = rng.range(0.1, 0.5);
        let mut half = V3::new(hw, hw * rng.range(0.5, 1.0), hw);
        if dim == 2 {
            half.0[2] = 0.0;
        }
        let cs: Vec<V3> = (0..1 << dim)
            .map(|k| {
                let mut d = rng.v3(-amount, amount) * hw;
                if dim == 2 {
                    d.0[2] = 0.0;
                }
                reference_corner(centre, half, dim, k) + d
            })
            .collect();
        BilinearWarp::new(centre, half, &cs).unwrap()
    }

    #[test]
    fn warp_identity_pulls_to_itself() {
        let mut rng = SplitMix64::new(31);
        for dim in [2, 3] {
            let c = V3::new(0.3, -0.2, if dim == 2 { 0.0 } else { 0.1 });
            let h = V3::new(0.25, 0.125, if dim == 2 { 0.0 } else { 0.5 });
            let w = BilinearWarp::identity(c, h, dim).unwrap();
            assert!(w.is_affine(0.0));
            assert!((w.volume() - w.reference_volume()).abs() < 1e-15);
            for _ in 0..200 {
                let mut x = c + rng.v3(-1.0, 1.0) * 0.99;
                for a in 0..dim {
                    x.0[a] = c[a] + (x[a] - c[a]) * h[a];
                }
                assert!((w.forward(x) - x).norm() < 1e-15);
                assert!(mat_close(&w.jacobian(x), &I3, 1e-15));
                let (u, j) = w.pull(x).unwrap();
                assert!((u - x).norm() < 1e-15, "{u:?} {x:?}");
                assert!(mat_close(&j, &I3, 1e-15));
                assert!(w.invert(x).unwrap().iterations <= 1);
            }
            let (lo, hi) = w.bounds();
            assert_eq!(lo[0], c[0] - h[0]);
            assert_eq!(hi[1], c[1] + h[1]);
            assert!(w.pull(c + V3::new(h[0] * 1.01, 0.0, 0.0)).is_none());
            assert!(w.pull(V3([Real::NAN; 3])).is_none());
        }
    }

    #[test]
    fn warp_newton_inverts_mild_deformations_within_5_iterations() {
        let mut rng = SplitMix64::new(32);
        let mut max_iter = [0usize; 2];
        let mut worst: Real = 0.0;
        for (di, dim) in [2usize, 3].into_iter().enumerate() {
            for _ in 0..200 {
                let w = random_warp(&mut rng, dim, 0.2);
                for _ in 0..50 {
                    let mut u = w.centre();
                    for a in 0..dim {
                        u.0[a] += rng.range(-1.0, 1.0) * w.half()[a];
                    }
                    let x = w.forward(u);
                    let inv = w.invert(x).unwrap();
                    assert!(!inv.damped && inv.inside, "{inv:?}");
                    assert!(inv.iterations <= 5);
                    max_iter[di] = max_iter[di].max(inv.iterations);
                    let err = (w.forward(inv.u) - x).norm();
                    worst = worst.max(err);
                    assert!(err < 1e-12, "{err}");
                    assert!((inv.u - u).norm() < 1e-10);
                    let (pu, j) = w.pull(x).unwrap();
                    assert_eq!(pu, inv.u);
                    assert!(mat_close(&j, &w.jacobian(pu), 0.0));
                }
            }
        }
        eprintln!(
            "warp Newton: max iterations 2D {} 3D {}, worst |M(M⁻¹x) − x| {worst:e}",
            max_iter[0], max_iter[1]
        );
        assert!(
            max_iter.iter().all(|&m| (2..=5).contains(&m)),
            "{max_iter:?}"
        );
    }

    #[test]
    fn warp_newton_fallback_and_failures() {
        // A strongly deformed (but valid) quad may need the damped fallback; it still
        // converges, and points outside are rejected.
        let c = V3::ZERO;
        let h = V3::new(0.5, 0.5, 0.0);
        let cs = [
            V3::new(-0.5, -0.5, 0.0),
            V3::new(0.5, -0.5, 0.0),
            V3::new(-0.5, 0.5, 0.0),
            V3::new(1.6, 1.9, 0.0),
        ];
        let w = BilinearWarp::new(c, h, &cs).unwrap();
        let strict = w.clone().with_newton(NewtonParams {
            max_iterations: 1,
            fallback_iterations: 0,
            ..NewtonParams::default()
        });
        let mut rng = SplitMix64::new(33);
        for _ in 0..200 {
            let u = V3::new(rng.range(-0.5, 0.5), rng.range(-0.5, 0.5), 0.0);
            let x = w.forward(u);
            let inv = w.invert(x).unwrap();
            assert!((w.forward(inv.u) - x).norm() < 1e-12);
            assert!((inv.u - u).norm() < 1e-10);
            // One iteration is not enough for a non-affine map: a clear failure.
            if strict.invert(x).is_none() {
                assert!(strict.pull(x).is_none());
            }
        }
        assert!(strict.invert(w.forward(V3::new(0.4, 0.45, 0.0))).is_none());
        // Outside the deformed support (but inside its bounds): None.
        assert!(w.pull(V3::new(1.5, -0.4, 0.0)).is_none());
        // Invalid warps.
        let folded = [cs[0], cs[1], cs[3], cs[2]];
        assert!(matches!(
            BilinearWarp::new(c, h, &folded),
            Err(WarpError::Folded { .. })
        ));
        assert!(BilinearWarp::new(c, h, &cs[..3]).is_err());
        assert!(BilinearWarp::new(c, V3::ZERO, &cs).is_err());
        let mut bad = cs;
        bad[2].0[0] = Real::NAN;
        assert!(BilinearWarp::new(c, h, &bad).is_err());
    }

    #[test]
    fn warp_jacobian_matches_finite_differences() {
        let mut rng = SplitMix64::new(34);
        for dim in [2, 3] {
            for _ in 0..100 {
                let w = random_warp(&mut rng, dim, 0.3);
                let mut u = w.centre();
                for a in 0..dim {
                    u.0[a] += rng.range(-1.0, 1.0) * w.half()[a];
                }
                let j = w.jacobian(u);
                let e = 1e-6;
                for col in 0..3 {
                    let mut d = V3::ZERO;
                    d.0[col] = e;
                    let fd = (w.forward(u + d) - w.forward(u - d)) / (2.0 * e);
                    for r in 0..3 {
                        assert!((fd[r] - j[r][col]).abs() < 1e-8, "{r} {col}");
                    }
                }
                // A valid warp has positive area/volume.
                assert!(w.volume() > 0.0);
            }
        }
        // A parallelogram: area = |det| × reference area.
        let h = V3::new(0.5, 0.25, 0.0);
        let a = [[1.2, 0.3, 0.0], [-0.1, 0.9, 0.0], [0.0, 0.0, 1.0]];
        let cs: Vec<V3> = (0..4)
            .map(|k| {
                let r = reference_corner(V3::ZERO, h, 2, k);
                V3::new(
                    a[0][0] * r[0] + a[0][1] * r[1],
                    a[1][0] * r[0] + a[1][1] * r[1],
                    0.0,
                )
            })
            .collect();
        let w = BilinearWarp::new(V3::ZERO, h, &cs).unwrap();
        assert!(w.is_affine(1e-15));
        assert!((w.volume() - det3(&a) * 0.5).abs() < 1e-14);
    }

    /// ∂v/∂x of v(x) = A(u) b(u), u = M⁻¹(x), A = the warp's flow matrix, b a 2D template
    /// centred at the support centre: chain rule with the template's exact Jacobian and a
    /// central difference of A (a polynomial / rational function of u).
    fn warped_grad(w: &BilinearWarp, t: &Template2, x: V3) -> [[Real; 2]; 2] {
        let (u, a) = w.pull(x).unwrap();
        let c = w.centre();
        let lu = [u[0] - c[0], u[1] - c[1]];
        let b = t.velocity(lu);
        let jb = t.jacobian(lu);
        let e = 1e-6;
        // ∂(A b)_r/∂u_d
        let mut g = [[0.0; 2]; 2];
        for d in 0..2 {
            let mut du = V3::ZERO;
            du.0[d] = e;
            let ap = w.flow_matrix(u + du);
            let am = w.flow_matrix(u - du);
            for r in 0..2 {
                let mut s = 0.0;
                for k in 0..2 {
                    s += (ap[r][k] - am[r][k]) / (2.0 * e) * b[k] + a[r][k] * jb[k][d];
                }
                g[r][d] = s;
            }
        }
        // × J⁻¹ (2×2).
        let j = w.jacobian(u);
        let det = j[0][0] * j[1][1] - j[0][1] * j[1][0];
        let ji = [
            [j[1][1] / det, -j[0][1] / det],
            [-j[1][0] / det, j[0][0] / det],
        ];
        let mut out = [[0.0; 2]; 2];
        for r in 0..2 {
            for cc in 0..2 {
                out[r][cc] = g[r][0] * ji[0][cc] + g[r][1] * ji[1][cc];
            }
        }
        out
    }

    fn warped_velocity(w: &BilinearWarp, t: &Template2, x: V3) -> [Real; 2] {
        let (u, a) = w.pull(x).unwrap();
        let c = w.centre();
        let b = t.velocity([u[0] - c[0], u[1] - c[1]]);
        [
            a[0][0] * b[0] + a[0][1] * b[1],
            a[1][0] * b[0] + a[1][1] * b[1],
        ]
    }

    /// Max |div| of the warped template over interior points, and the max |∂v/∂x| seen, with
    /// a finite-difference check of the chain rule at every point.
    fn divergence_stats(w: &BilinearWarp, t: &Template2) -> (Real, Real) {
        let (mut div_max, mut grad_max): (Real, Real) = (0.0, 0.0);
        let c = w.centre();
        let h = w.half();
        for i in 1..10 {
            for j in 1..10 {
                let u = V3::new(
                    c[0] + h[0] * (i as Real / 5.0 - 1.0),
                    c[1] + h[1] * (j as Real / 5.0 - 1.0),
                    0.0,
                );
                let x = w.forward(u);
                let g = warped_grad(w, t, x);
                div_max = div_max.max((g[0][0] + g[1][1]).abs());
                grad_max = grad_max.max(g.iter().flatten().fold(0.0, |m: Real, v| m.max(v.abs())));
                let e = 1e-5;
                for cc in 0..2 {
                    let mut d = V3::ZERO;
                    d.0[cc] = e;
                    let vp = warped_velocity(w, t, x + d);
                    let vm = warped_velocity(w, t, x - d);
                    for r in 0..2 {
                        let fd = (vp[r] - vm[r]) / (2.0 * e);
                        assert!(
                            (fd - g[r][cc]).abs() < 1e-3 * (1.0 + g[r][cc].abs()),
                            "{fd} {g:?}"
                        );
                    }
                }
            }
        }
        (div_max, grad_max)
    }

    #[test]
    fn warp_divergence_footnote_affine_vs_bilinear_and_piola() {
        let t = Template2::derive([1, 1], 32).unwrap();
        let hw = t.support_half();
        let c = V3::new(0.2, -0.1, 0.0);
        let h = V3::new(hw[0], hw[1], 0.0);
        // (a) One corner squashed along g and the support stretched back (area kept): an
        // affine map, J·b is divergence-free (and so for any det: test a det ≠ 1 one too).
        let g = V3::new(0.6, 0.8, 0.0);
        let mut cs: Vec<V3> = (0..4).map(|k| reference_corner(c, h, 2, k)).collect();
        let (s, o) = (0.8, cs[3]);
        for p in cs.iter_mut() {
            *p -= g * ((1.0 - s) * g.dot(*p - o));
        }
        let m = cs.iter().fold(V3::ZERO, |a, &p| a + p) / 4.0;
        for p in cs.iter_mut() {
            let r = *p - m;
            *p += (r - g * g.dot(r)) * (1.0 / s - 1.0);
        }
        let affine = BilinearWarp::new(c, h, &cs).unwrap();
        assert!(affine.is_affine(1e-14));
        assert!((affine.volume() - affine.reference_volume()).abs() < 1e-14);
        let (div, grad) = divergence_stats(&affine, &t);
        assert!(
            div < 1e-7 * grad,
            "affine area-preserving: div {div} vs |∇v| {grad}"
        );
        let squashed: Vec<V3> = (0..4)
            .map(|k| {
                let r = reference_corner(c, h, 2, k) - c;
                c + V3::new(0.9 * r[0] + 0.2 * r[1], 0.7 * r[1], 0.0)
            })
            .collect();
        let affine2 = BilinearWarp::new(c, h, &squashed).unwrap();
        let (div2, grad2) = divergence_stats(&affine2, &t);
        assert!(div2 < 1e-7 * grad2, "affine det 0.63: {div2} vs {grad2}");
        // (b) One corner displaced alone: bilinear, not affine; J·b has divergence O(shift),
        // and the Piola factor 1/det J removes it.
        let mut one: Vec<V3> = (0..4).map(|k| reference_corner(c, h, 2, k)).collect();
        one[3] += V3::new(-0.12, -0.08, 0.0);
        let bil = BilinearWarp::new(c, h, &one).unwrap();
        assert!(!bil.is_affine(1e-3));
        let (div_j, grad_j) = divergence_stats(&bil, &t);
        let piola = bil.clone().with_scaling(Scaling::Piola);
        let (div_p, grad_p) = divergence_stats(&piola, &t);
        eprintln!(
            "divergence / max|∇v|: affine {:.1e}, affine det≠1 {:.1e}, bilinear J {:.1e}, bilinear Piola {:.1e}",
            div / grad, div2 / grad2, div_j / grad_j, div_p / grad_p
        );
        assert!(div_j > 5e-3 * grad_j, "bilinear J·b: {div_j} vs {grad_j}");
        assert!(div_p < 1e-6 * grad_p, "Piola: {div_p} vs {grad_p}");
    }

    fn sphere_domain(c: V3, r: Real, dims: usize) -> FluidDomain {
        let s = PlacedShape::new(
            Shape::sphere(V3::ZERO, r).unwrap(),
            Transform::from_translation(c),
        );
        FluidDomain::new(None, vec![Arc::new(s)], dims)
    }

    #[test]
    fn deform_against_sphere() {
        let mut rng = SplitMix64::new(35);
        let mut counts = [0usize; 5]; // undeformed, warped one-pass, warped two-pass, dropped close, dropped other
        for dims in [2usize, 3] {
            let sc = V3::ZERO;
            let r = 0.3;
            let dom = sphere_domain(sc, r, dims);
            for _ in 0..600 {
                let hw = rng.range(0.05, 0.25);
                let mut half = V3::new(hw, hw, hw);
                let mut centre = rng.v3(-0.7, 0.7);
                if dims == 2 {
                    half.0[2] = 0.0;
                    centre.0[2] = 0.0;
                }
                let (d, trace) = deform_with(centre, half, &dom, &DeformParams::default());
                let dc = dom.distance(centre);
                let n = 1 << dims;
                let corners: Vec<V3> = (0..n)
                    .map(|k| reference_corner(centre, half, dims, k))
                    .collect();
                match d {
                    Deformation::Undeformed => {
                        assert!(corners.iter().all(|&p| dom.distance(p) >= 0.0));
                        assert!(dc >= 0.5 * hw);
                        counts[0] += 1;
                    }
                    Deformation::Warped(w) => {
                        assert!(dc >= 0.5 * hw);
                        assert!(corners.iter().any(|&p| dom.distance(p) < 0.0));
                        assert!(w.corners().iter().all(|&p| dom.distance(p) >= 0.0), "{w:?}");
                        assert!(w.is_affine(1e-12));
                        assert!(!trace.stretched.is_empty());
                        let rel = (w.volume() - w.reference_volume()) / w.reference_volume();
                        if trace.squashed.is_empty() {
                            assert!(rel.abs() < 1e-9, "{rel}");
                            counts[1] += 1;
                        } else {
                            assert!(rel < 1e-9);
                            counts[2] += 1;
                        }
                        // The warp inverts at its own corners' centroid.
                        let m = w.corners().iter().fold(V3::ZERO, |a, &p| a + p) / n as Real;
                        let (u, _) = w.pull(m).unwrap();
                        assert!((w.forward(u) - m).norm() < 1e-12);
                    }
                    Deformation::Dropped(DropReason::CentreTooClose { distance, limit }) => {
                        assert!(distance < limit);
                        assert!((limit - 0.5 * hw).abs() < 1e-15);
                        counts[3] += 1;
                    }
                    Deformation::Dropped(_) => counts[4] += 1,
                }
            }
        }
        eprintln!("deform: undeformed {}, warped one-pass {}, warped two-pass {}, dropped (centre) {}, dropped (other) {}", counts[0], counts[1], counts[2], counts[3], counts[4]);
        assert!(
            counts[0] > 50 && counts[1] > 20 && counts[3] > 50,
            "{counts:?}"
        );
    }

    #[test]
    fn deform_one_corner_exact_case() {
        // A 2D basis whose lower-left corner alone dips into a circle: one squash along the
        // gradient at that corner, then one stretch; exactly area-preserving and affine.
        let r = 0.3;
        let dom = sphere_domain(V3::ZERO, r, 2);
        let half = V3::new(0.2, 0.2, 0.0);
        let centre = V3::new(0.33, 0.33, 0.0);
        let (d, trace) = deform_with(centre, half, &dom, &DeformParams::default());
        let Deformation::Warped(w) = d else {
            panic!("{d:?}");
        };
        assert_eq!(trace.stretched.len(), 1);
        assert_eq!(trace.stretched[0].0, 0);
        assert!(trace.squashed.is_empty());
        let s = trace.stretched[0].1;
        assert!(s > 0.25 && s < 1.0);
        // The moved corner sits on the circle (to the bisection's precision).
        let c0 = w.corners()[0];
        let dc0 = dom.distance(c0);
        assert!((4e-10..1e-9).contains(&dc0), "{dc0}");
        assert!((w.volume() - 0.16).abs() < 1e-12);
        assert!((w.det(centre) - 1.0).abs() < 1e-12);
        // A basis centred too close is dropped; a far one is untouched.
        assert!(matches!(
            deform(V3::new(0.35, 0.0, 0.0), half, &dom),
            Deformation::Dropped(DropReason::CentreTooClose { .. })
        ));
        assert_eq!(
            deform(V3::new(0.8, 0.8, 0.0), half, &dom),
            Deformation::Undeformed
        );
        assert!(matches!(
            deform(V3([Real::NAN; 3]), half, &dom),
            Deformation::Dropped(DropReason::Invalid(_))
        ));
    }

    #[test]
    fn deform_second_pass_near_a_domain_corner() {
        // Near the corner of the walls the perpendicular stretch of pass 1 pushes corners
        // through the other wall; pass 2 squashes them back without stretching.
        let walls = Walls::new(V3::ZERO, V3::new(1.0, 1.0, 1.0)).unwrap();
        let mut found = 0;
        for dims in [2usize, 3] {
            let dom = FluidDomain::new(Some(walls), vec![], dims);
            for i in 0..40 {
                let hw = 0.2;
                let off = 0.1 + 0.005 * i as Real;
                let mut centre = V3::new(off, 0.1 + 0.3 * off, 0.5);
                let mut half = V3::new(hw, hw, hw);
                if dims == 2 {
                    centre.0[2] = 0.0;
                    half.0[2] = 0.0;
                }
                let (d, trace) = deform_with(centre, half, &dom, &DeformParams::default());
                if let Deformation::Warped(w) = d {
                    assert!(w.corners().iter().all(|&p| dom.distance(p) >= 0.0));
                    assert!(w.is_affine(1e-12));
                    let rel = w.volume() / w.reference_volume();
                    if trace.squashed.is_empty() {
                        assert!((rel - 1.0).abs() < 1e-9);
                    } else {
                        found += 1;
                        assert!(rel < 1.0 - 1e-6, "{rel}");
                    }
                }
            }
        }
        assert!(found > 5, "{found}");
    }
}

//! Analytic basis templates, thesis §3.4.1–3.4.6: the eigenflows (Eq. 3.6), the template
//! h^k = Σ_a w_a e^{ak} on D^k (Eq. 3.7) with weights derived by [`crate::smoke::basis::constraints`],
//! the centred unit-norm template b^k (Eq. 3.14), the scaling relations (Eqs. 3.15, 3.20),
//! the 3D extrusion (Eq. 3.16) for x-, y- and z-aligned triplets, and the lattice tiling
//! C^k = (φ/k_x)ℤ × (φ/k_y)ℤ with its colour groups (§3.4.1, §3.6).
//!
//! Errata of the text applied here:
//! * Eq. 3.14 sign: b^k(x, y) = h^k(x + 1/(2k_x), y + 1/(2k_y)) / ‖h^k‖, not x − 1/(2k_x)
//!   as printed, so the support is S^k = [−1/(2k_x), 1/(2k_x)] × [−1/(2k_y), 1/(2k_y)].
//! * Table 3.1 labels: "(n:1)" is the support aspect x:y, i.e. k = (1, n), the reverse of
//!   §3.4.5's (k_x:k_y); [`Ratio`] parses labels that way. Its ‖b^k̂‖ row is ‖h^k̂‖, the
//!   divisor of Eq. 3.14.
//! * Eq. 3.16 normalisation: the prefactor is √(8k_z/3), not 2k_z, which gives
//!   ‖b_z‖² = 3k_z/2 (Eq. 3.18 integrates the profile instead of its square); with it
//!   Eq. 3.20 holds. The un-normalised extrusion h₃D = 2cos²(k_zπz)(h, 0) has
//!   ‖h₃D‖ = √(3/(2k_z))‖h‖, the ‖b‖ row of Table 3.4, whose columns are (k_x:k_y:k_z),
//!   unlike Table 3.1.
//! * φ = 1/4 tiling needs 4 colour groups per frequency layer (parity of the lattice index:
//!   only neighbours at even offsets are orthogonal), φ = 1/2 one.

use crate::math::Real;
use crate::smoke::basis::constraints::{self, ConstraintError, Solution, HARMONICS};
use std::f64::consts::PI;
use std::fmt;
use std::str::FromStr;

/// Largest side of a ratio label accepted on the command line.
pub const MAX_RATIO_SIDE: u32 = 64;

/// An anisotropy ratio label of Table 3.1, read as the support aspect x:y (with rows
/// (a_x, a_y), the reading that reproduces the table): "2:1" is a support twice as wide as
/// tall, k̂ = (1, 2).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct Ratio {
    /// Support width (x), reduced.
    pub x: u32,
    /// Support height (y), reduced.
    pub y: u32,
}

impl Ratio {
    /// The reduced frequency k̂ = (k_x, k_y) = (y, x) of this aspect ratio.
    pub fn k_hat(self) -> [u32; 2] {
        [self.y, self.x]
    }
    /// The ratio of a frequency k (support aspect x:y = k_y:k_x), reduced.
    pub fn of_frequency(k: [u32; 2]) -> Option<Ratio> {
        if k[0] == 0 || k[1] == 0 {
            return None;
        }
        let g = gcd(k[0], k[1]);
        Some(Ratio {
            x: k[1] / g,
            y: k[0] / g,
        })
    }
}

impl fmt::Display for Ratio {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}:{}", self.x, self.y)
    }
}

impl FromStr for Ratio {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        let bad = || {
            format!(
                "anisotropy ratio must be X:Y with integers 1..={MAX_RATIO_SIDE} (support \
                 aspect x:y, e.g. 1:1, 2:1, 4:1), got {s:?}"
            )
        };
        let (a, b) = s.split_once(':').ok_or_else(bad)?;
        let a: u32 = a.trim().parse().map_err(|_| bad())?;
        let b: u32 = b.trim().parse().map_err(|_| bad())?;
        if a == 0 || b == 0 || a > MAX_RATIO_SIDE || b > MAX_RATIO_SIDE {
            return Err(bad());
        }
        let g = gcd(a, b);
        Ok(Ratio { x: a / g, y: b / g })
    }
}

/// Greatest common divisor.
pub fn gcd(mut a: u32, mut b: u32) -> u32 {
    while b != 0 {
        (a, b) = (b, a % b);
    }
    a
}

/// Split a frequency into its reduced ratio k̂ and multiplier m, k = m·k̂ (§3.4.5; the
/// thesis uses m = min(k), the same for power-of-two layers).
pub fn split_frequency(k: [u32; 2]) -> Option<([u32; 2], u32)> {
    if k[0] == 0 || k[1] == 0 {
        return None;
    }
    let m = gcd(k[0], k[1]);
    Some(([k[0] / m, k[1] / m], m))
}

/// Amplitude factor of the 2D scaling relation Eq. 3.15: b^{m k̂}(x) = m · b^{k̂}(m x).
pub fn scale_factor_2d(m: Real) -> Real {
    m
}

/// Amplitude factor of the 3D scaling relation Eq. 3.20: b^{m k̂}(x) = m^{3/2} · b^{k̂}(m x).
pub fn scale_factor_3d(m: Real) -> Real {
    m * m.sqrt()
}

/// The 9 harmonic weights, W[i][j] = w_(A*[i], A*[j]) = w_(a_x, a_y): rows a_x.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Weights(pub [[Real; 3]; 3]);

impl Weights {
    pub fn from_flat(w: &[Real; 9]) -> Self {
        Weights(std::array::from_fn(|i| {
            std::array::from_fn(|j| w[3 * i + j])
        }))
    }
    pub fn flat(&self) -> [Real; 9] {
        std::array::from_fn(|n| self.0[n / 3][n % 3])
    }
    /// w_(a_x, a_y), if both are in A*.
    pub fn get(&self, ax: u32, ay: u32) -> Option<Real> {
        let i = HARMONICS.iter().position(|&a| a == ax)?;
        let j = HARMONICS.iter().position(|&a| a == ay)?;
        Some(self.0[i][j])
    }
    pub fn transpose(&self) -> Self {
        Weights(std::array::from_fn(|i| {
            std::array::from_fn(|j| self.0[j][i])
        }))
    }
    /// ((a_x, a_y), w) in Table 3.1 row order.
    pub fn entries(&self) -> impl Iterator<Item = ((u32, u32), Real)> + '_ {
        (0..9).map(|n| ((HARMONICS[n / 3], HARMONICS[n % 3]), self.0[n / 3][n % 3]))
    }
}

/// (sin aθ, cos aθ) for a = 1, 3, 5, from one sin/cos by complex multiplication.
#[inline]
fn harmonics(theta: Real) -> ([Real; 3], [Real; 3]) {
    let (s1, c1) = theta.sin_cos();
    let (s2, c2) = (2.0 * s1 * c1, c1 * c1 - s1 * s1);
    let (s3, c3) = (s1 * c2 + c1 * s2, c1 * c2 - s1 * s2);
    let (s5, c5) = (s3 * c2 + c3 * s2, c3 * c2 - s3 * s2);
    ([s1, s3, s5], [c1, c3, c5])
}

/// A 2D basis template b^k (Eq. 3.14), evaluated analytically from its weights.
#[derive(Clone, Debug, PartialEq)]
pub struct Basis2 {
    k: [u32; 2],
    weights: Weights,
    norm_h: Real,
}

impl Basis2 {
    /// Derive b^k: solve the constraints for k̂ = k/m (all 8 roots, min-norm real one),
    /// then scale by m (Eq. 3.15).
    pub fn derive(k: [u32; 2]) -> Result<Basis2, ConstraintError> {
        Self::derive_all(k).map(|(b, _)| b)
    }

    /// [`Basis2::derive`], also returning every root of the constraints for k̂.
    pub fn derive_all(k: [u32; 2]) -> Result<(Basis2, Vec<Solution>), ConstraintError> {
        let (kh, m) = split_frequency(k).ok_or(ConstraintError::BadFrequency(k[0], k[1]))?;
        let sols = constraints::solve(kh)?;
        let (w, norm_h) = constraints::min_norm_real(kh, &sols)?;
        let b = Basis2 {
            k: kh,
            weights: Weights::from_flat(&w),
            norm_h,
        };
        Ok((b.scaled(m), sols))
    }

    /// The template of a Table 3.1 ratio.
    pub fn from_ratio(r: Ratio) -> Result<Basis2, ConstraintError> {
        Self::derive(r.k_hat())
    }

    /// A template from given weights for frequency k (normalised by its own ‖h^k‖).
    pub fn from_weights(k: [u32; 2], weights: Weights) -> Result<Basis2, ConstraintError> {
        if k[0] == 0 || k[1] == 0 {
            return Err(ConstraintError::BadFrequency(k[0], k[1]));
        }
        let norm_h = constraints::norm_h_sq(k, &weights.flat()).sqrt();
        Ok(Basis2 { k, weights, norm_h })
    }

    /// Eq. 3.15: the template of frequency m·k, b^{mk}(x) = m b^k(m x). The weights and
    /// ‖h‖ are unchanged.
    pub fn scaled(&self, m: u32) -> Basis2 {
        Basis2 {
            k: [self.k[0] * m.max(1), self.k[1] * m.max(1)],
            ..self.clone()
        }
    }

    pub fn k(&self) -> [u32; 2] {
        self.k
    }
    pub fn weights(&self) -> &Weights {
        &self.weights
    }
    /// ‖h^k‖ over D^k, the divisor of Eq. 3.14 (the "‖b^k̂‖" row of Table 3.1).
    pub fn norm_h(&self) -> Real {
        self.norm_h
    }
    /// Half-extents of the support S^k: (1/(2k_x), 1/(2k_y)).
    pub fn support_half(&self) -> [Real; 2] {
        [0.5 / self.k[0] as Real, 0.5 / self.k[1] as Real]
    }
    /// Whether a local (centred) point lies in the closed support S^k.
    pub fn contains(&self, p: [Real; 2]) -> bool {
        let hw = self.support_half();
        p[0].abs() <= hw[0] && p[1].abs() <= hw[1]
    }

    /// Trig tables at a local point: (sin, cos) of a·k_xπX and a·k_yπY, X = x + 1/(2k_x).
    #[inline]
    fn trig(&self, p: [Real; 2]) -> [([Real; 3], [Real; 3]); 2] {
        let hw = self.support_half();
        [
            harmonics(self.k[0] as Real * PI * (p[0] + hw[0])),
            harmonics(self.k[1] as Real * PI * (p[1] + hw[1])),
        ]
    }

    /// The un-normalised template h^k at a point of D^k = [0, 1/k_x] × [0, 1/k_y] (Eq. 3.7).
    pub fn h(&self, d: [Real; 2]) -> [Real; 2] {
        let hw = self.support_half();
        let v = self.velocity([d[0] - hw[0], d[1] - hw[1]]);
        [v[0] * self.norm_h, v[1] * self.norm_h]
    }

    /// b^k at a local point (centred on the basis), zero outside S^k.
    pub fn velocity(&self, p: [Real; 2]) -> [Real; 2] {
        if !self.contains(p) {
            return [0.0, 0.0];
        }
        let [(sx, cx), (sy, cy)] = self.trig(p);
        let (kx, ky) = (self.k[0] as Real, self.k[1] as Real);
        let w = &self.weights.0;
        let (mut vx, mut vy) = (0.0, 0.0);
        for i in 0..3 {
            let ax = HARMONICS[i] as Real * kx;
            for j in 0..3 {
                let ay = HARMONICS[j] as Real * ky;
                vx += w[i][j] * ay * sx[i] * cy[j];
                vy -= w[i][j] * ax * cx[i] * sy[j];
            }
        }
        [vx / self.norm_h, vy / self.norm_h]
    }

    /// ∂b_c/∂x_d at a local point (row c, column d), zero outside S^k.
    pub fn jacobian(&self, p: [Real; 2]) -> [[Real; 2]; 2] {
        if !self.contains(p) {
            return [[0.0; 2]; 2];
        }
        let [(sx, cx), (sy, cy)] = self.trig(p);
        let (kx, ky) = (self.k[0] as Real, self.k[1] as Real);
        let w = &self.weights.0;
        let mut j = [[0.0; 2]; 2];
        for i in 0..3 {
            let ax = HARMONICS[i] as Real * kx;
            for jj in 0..3 {
                let ay = HARMONICS[jj] as Real * ky;
                let wv = w[i][jj] * PI;
                j[0][0] += wv * ay * ax * cx[i] * cy[jj];
                j[0][1] -= wv * ay * ay * sx[i] * sy[jj];
                j[1][0] += wv * ax * ax * sx[i] * sy[jj];
                j[1][1] -= wv * ax * ay * cx[i] * cy[jj];
            }
        }
        j.map(|r| r.map(|v| v / self.norm_h))
    }

    /// Derivatives ∂x^i ∂y^j ψ (i, j ≤ 2) of the stream function of b^k, with
    /// b = (∂ψ/∂y, −∂ψ/∂x) and ψ = Σ_a w_a sin(K_xπX) sin(K_yπY) / (π‖h‖); zero outside.
    pub fn stream_derivs(&self, p: [Real; 2]) -> [[Real; 3]; 3] {
        if !self.contains(p) {
            return [[0.0; 3]; 3];
        }
        let [(sx, cx), (sy, cy)] = self.trig(p);
        let (kx, ky) = (self.k[0] as Real, self.k[1] as Real);
        let w = &self.weights.0;
        let mut d = [[0.0; 3]; 3];
        for i in 0..3 {
            let ox = HARMONICS[i] as Real * kx * PI;
            let dx = [sx[i], ox * cx[i], -ox * ox * sx[i]];
            for j in 0..3 {
                let oy = HARMONICS[j] as Real * ky * PI;
                let dy = [sy[j], oy * cy[j], -oy * oy * sy[j]];
                for a in 0..3 {
                    for b in 0..3 {
                        d[a][b] += w[i][j] * dx[a] * dy[b];
                    }
                }
            }
        }
        let s = 1.0 / (PI * self.norm_h);
        d.map(|r| r.map(|v| v * s))
    }

    /// ⟨b^k_0, b^k_c⟩ in closed form for a centre offset c = (s_x/k_x, s_y/k_y), `s` in
    /// units of the support size (O_s / ‖h‖², O_s of [`constraints::overlap_form`]).
    pub fn overlap_closed_form(&self, s: [Real; 2]) -> Real {
        let q = constraints::overlap_form(self.k, s);
        constraints::quad_form(&q, &self.weights.flat()) / (self.norm_h * self.norm_h)
    }
}

/// Axis of a 3D basis (§3.4.6): the z-aligned template swirls around z; x- and y-aligned
/// ones are its rotations by the cyclic permutation x → y → z → x.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Axis {
    X,
    Y,
    Z,
}

impl Axis {
    pub const ALL: [Axis; 3] = [Axis::X, Axis::Y, Axis::Z];

    /// Coordinate index of the axis.
    pub fn index(self) -> usize {
        match self {
            Axis::X => 0,
            Axis::Y => 1,
            Axis::Z => 2,
        }
    }
    /// The in-plane coordinates (p0, p1) carrying the 2D template, cyclic: z: (x, y),
    /// x: (y, z), y: (z, x).
    pub fn plane(self) -> [usize; 2] {
        match self {
            Axis::Z => [0, 1],
            Axis::X => [1, 2],
            Axis::Y => [2, 0],
        }
    }
    pub fn name(self) -> &'static str {
        match self {
            Axis::X => "x",
            Axis::Y => "y",
            Axis::Z => "z",
        }
    }
    /// The in-plane frequency (k[p0], k[p1]) of a 3D frequency.
    pub fn plane_frequency(self, k: [u32; 3]) -> [u32; 2] {
        let [p0, p1] = self.plane();
        [k[p0], k[p1]]
    }
}

/// The corrected Eq. 3.16 prefactor √(8k/3): the text's 2k gives ‖b‖² = 3k/2, since
/// Eq. 3.18 integrates g instead of g².
pub fn extrusion_prefactor(k_axis: u32) -> Real {
    (8.0 * k_axis as Real / 3.0).sqrt()
}

/// The extrusion profile g(s) = √(8k/3) cos²(kπs) on |s| ≤ 1/(2k), and g′.
#[inline]
pub fn extrusion_profile(k_axis: u32, s: Real) -> (Real, Real) {
    let k = k_axis as Real;
    if s.abs() > 0.5 / k {
        return (0.0, 0.0);
    }
    let c = extrusion_prefactor(k_axis);
    let (sn, cs) = (k * PI * s).sin_cos();
    (c * cs * cs, -c * 2.0 * k * PI * sn * cs)
}

/// Extruded velocity (Eq. 3.16, corrected) from a plane field: v[p] = g(s)·b2(x_p0, x_p1),
/// v[axis] = 0.
#[inline]
pub fn extrude_velocity(
    axis: Axis,
    k_axis: u32,
    p: [Real; 3],
    plane: impl Fn([Real; 2]) -> [Real; 2],
) -> [Real; 3] {
    let [p0, p1] = axis.plane();
    let (g, _) = extrusion_profile(k_axis, p[axis.index()]);
    let mut v = [0.0; 3];
    if g != 0.0 {
        let b = plane([p[p0], p[p1]]);
        v[p0] = g * b[0];
        v[p1] = g * b[1];
    }
    v
}

/// Jacobian ∂v_c/∂x_d of the extruded field from the plane field and its Jacobian.
#[inline]
pub fn extrude_jacobian(
    axis: Axis,
    k_axis: u32,
    p: [Real; 3],
    plane: impl Fn([Real; 2]) -> [Real; 2],
    plane_jac: impl Fn([Real; 2]) -> [[Real; 2]; 2],
) -> [[Real; 3]; 3] {
    let [p0, p1] = axis.plane();
    let a = axis.index();
    let (g, dg) = extrusion_profile(k_axis, p[a]);
    let mut j = [[0.0; 3]; 3];
    if g == 0.0 && dg == 0.0 {
        return j;
    }
    let q = [p[p0], p[p1]];
    let b = plane(q);
    let jb = plane_jac(q);
    let pl = [p0, p1];
    for c in 0..2 {
        for d in 0..2 {
            j[pl[c]][pl[d]] = g * jb[c][d];
        }
        j[pl[c]][a] = dg * b[c];
    }
    j
}

/// A 3D basis template b_axis^k (Eq. 3.16 with the corrected prefactor), analytic.
#[derive(Clone, Debug, PartialEq)]
pub struct Basis3 {
    axis: Axis,
    k: [u32; 3],
    plane: Basis2,
}

impl Basis3 {
    /// Derive b_axis^k: the plane template of frequency (k[p0], k[p1]) extruded along the
    /// axis with frequency k[axis].
    pub fn derive(axis: Axis, k: [u32; 3]) -> Result<Basis3, ConstraintError> {
        if k.contains(&0) {
            return Err(ConstraintError::BadFrequency(k[0], k[1]));
        }
        let plane = Basis2::derive(axis.plane_frequency(k))?;
        Ok(Basis3 { axis, k, plane })
    }
    /// Extrude a given plane template along `axis` with frequency `k_axis`.
    pub fn from_plane(axis: Axis, plane: Basis2, k_axis: u32) -> Basis3 {
        let [p0, p1] = axis.plane();
        let mut k = [0; 3];
        k[p0] = plane.k()[0];
        k[p1] = plane.k()[1];
        k[axis.index()] = k_axis.max(1);
        Basis3 { axis, k, plane }
    }
    /// Eq. 3.20: frequency m·k, b^{mk}(x) = m^{3/2} b^k(m x).
    pub fn scaled(&self, m: u32) -> Basis3 {
        Basis3::from_plane(self.axis, self.plane.scaled(m), self.k_axis() * m.max(1))
    }
    pub fn axis(&self) -> Axis {
        self.axis
    }
    pub fn k(&self) -> [u32; 3] {
        self.k
    }
    pub fn k_axis(&self) -> u32 {
        self.k[self.axis.index()]
    }
    pub fn plane(&self) -> &Basis2 {
        &self.plane
    }
    pub fn support_half(&self) -> [Real; 3] {
        [
            0.5 / self.k[0] as Real,
            0.5 / self.k[1] as Real,
            0.5 / self.k[2] as Real,
        ]
    }
    /// ‖h₃D‖ of the un-normalised extrusion 2cos²(kπs)(h, 0): √(3/(2k_axis))·‖h‖, the ‖b‖
    /// row of Table 3.4 (to 1e-8).
    pub fn norm_h3(&self) -> Real {
        (1.5 / self.k_axis() as Real).sqrt() * self.plane.norm_h()
    }
    pub fn velocity(&self, p: [Real; 3]) -> [Real; 3] {
        extrude_velocity(self.axis, self.k_axis(), p, |q| self.plane.velocity(q))
    }
    pub fn jacobian(&self, p: [Real; 3]) -> [[Real; 3]; 3] {
        extrude_jacobian(
            self.axis,
            self.k_axis(),
            p,
            |q| self.plane.velocity(q),
            |q| self.plane.jacobian(q),
        )
    }
}

/// Tiling density φ of a frequency layer (§3.4.1, §3.6): centres on (φ/k_x)ℤ × (φ/k_y)ℤ.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Tiling {
    /// φ = 1/2: every same-frequency neighbour is orthogonal (one group).
    Half,
    /// φ = 1/4: 4 orthogonal groups by lattice-index parity (only even offsets are
    /// orthogonal).
    Quarter,
}

impl Tiling {
    pub fn phi(self) -> Real {
        match self {
            Tiling::Half => 0.5,
            Tiling::Quarter => 0.25,
        }
    }
    /// Number of mutually orthogonal groups of one layer (colours of the multicolour
    /// Gauss–Seidel sweep, §3.5.1).
    pub fn colours(self) -> usize {
        match self {
            Tiling::Half => 1,
            Tiling::Quarter => 4,
        }
    }
    /// Colour of the basis at lattice index (i, j).
    pub fn colour(self, idx: [i64; 2]) -> usize {
        match self {
            Tiling::Half => 0,
            Tiling::Quarter => (idx[0].rem_euclid(2) + 2 * idx[1].rem_euclid(2)) as usize,
        }
    }
    /// Centre of the basis at lattice index (i, j) of frequency k.
    pub fn centre(self, k: [u32; 2], idx: [i64; 2]) -> [Real; 2] {
        let phi = self.phi();
        [
            idx[0] as Real * phi / k[0] as Real,
            idx[1] as Real * phi / k[1] as Real,
        ]
    }
}

// Reference values are typed digit for digit from the thesis and from an independent
// verification of its construction (exact solves, quadrature).
#[cfg(test)]
#[allow(clippy::excessive_precision)]
pub(crate) mod tests {
    use super::*;
    use crate::smoke::basis::tabulated::gauss_legendre;

    /// Table 3.1 as printed (columns (1:1), (2:1), (4:1); rows (1,1), (1,3), …, (5,5)).
    pub(crate) const TABLE_3_1: [[Real; 9]; 3] = [
        [
            1.0,
            -0.1107231463,
            -0.1335661122,
            -0.1107231463,
            0.1262767635,
            -0.0536214289,
            -0.1335661122,
            -0.0536214289,
            0.0588860798,
        ],
        [
            1.0,
            0.0277351959,
            -0.2166411175,
            -0.4866818264,
            0.0543786840,
            0.0647091549,
            0.0920090959,
            -0.0381742496,
            0.0045027306,
        ],
        [
            1.0,
            0.0336558844,
            -0.2201935306,
            -0.5578126029,
            -0.0036701213,
            0.1137645934,
            0.1346875617,
            -0.0045291041,
            -0.0242200499,
        ],
    ];
    /// Table 3.1's ‖b^k̂‖ row as printed.
    pub(crate) const TABLE_3_1_NORM: [Real; 3] = [0.9783644776, 1.3121697019, 1.7797075185];
    /// Exact ‖h^k̂‖ to 20 digits (Gröbner basis over ℚ, eigenvectors at 50 digits).
    pub(crate) const EXACT_NORM_H: [Real; 3] = [
        0.97836448329323115834,
        1.3121697018842731634,
        1.7797071427876720293,
    ];
    pub(crate) const RATIOS: [&str; 3] = ["1:1", "2:1", "4:1"];

    pub(crate) fn basis(col: usize) -> Basis2 {
        Basis2::from_ratio(RATIOS[col].parse().unwrap()).unwrap()
    }

    /// ∫ over a box of f, tensor Gauss–Legendre with `n` points per axis and `sub` panels.
    pub(crate) fn quad2(
        lo: [Real; 2],
        hi: [Real; 2],
        n: usize,
        sub: usize,
        f: impl Fn([Real; 2]) -> Real,
    ) -> Real {
        let g = gauss_legendre(n);
        let mut s = 0.0;
        for px in 0..sub {
            for py in 0..sub {
                let (x0, x1) = (
                    lo[0] + (hi[0] - lo[0]) * px as Real / sub as Real,
                    lo[0] + (hi[0] - lo[0]) * (px + 1) as Real / sub as Real,
                );
                let (y0, y1) = (
                    lo[1] + (hi[1] - lo[1]) * py as Real / sub as Real,
                    lo[1] + (hi[1] - lo[1]) * (py + 1) as Real / sub as Real,
                );
                let (mx, rx, my, ry) = (
                    0.5 * (x0 + x1),
                    0.5 * (x1 - x0),
                    0.5 * (y0 + y1),
                    0.5 * (y1 - y0),
                );
                for (gx, wx) in &g {
                    for (gy, wy) in &g {
                        s += wx * wy * rx * ry * f([mx + rx * gx, my + ry * gy]);
                    }
                }
            }
        }
        s
    }

    /// 4th-order central difference of f along unit vector e at p with step d.
    pub(crate) fn fd4<const N: usize>(
        f: &impl Fn([Real; N]) -> [Real; N],
        p: [Real; N],
        axis: usize,
        d: Real,
    ) -> [Real; N] {
        let at = |s: Real| {
            let mut q = p;
            q[axis] += s;
            f(q)
        };
        let (a, b, c, e) = (at(-2.0 * d), at(-d), at(d), at(2.0 * d));
        std::array::from_fn(|i| (a[i] - 8.0 * b[i] + 8.0 * c[i] - e[i]) / (12.0 * d))
    }

    #[test]
    fn ratio_labels_read_as_support_aspect() {
        let r: Ratio = "2:1".parse().unwrap();
        assert_eq!(r.k_hat(), [1, 2]);
        assert_eq!(r.to_string(), "2:1");
        assert_eq!("4:1".parse::<Ratio>().unwrap().k_hat(), [1, 4]);
        assert_eq!("2:2".parse::<Ratio>().unwrap().k_hat(), [1, 1]);
        assert_eq!("1:2".parse::<Ratio>().unwrap().k_hat(), [2, 1]);
        for bad in ["", "2", "0:1", "a:b", "2:-1", "100:1", "1:1:1"] {
            assert!(bad.parse::<Ratio>().is_err(), "{bad:?}");
        }
        assert_eq!(Ratio::of_frequency([2, 8]).unwrap().to_string(), "4:1");
        assert_eq!(split_frequency([4, 8]), Some(([1, 2], 4)));
    }

    #[test]
    fn derived_weights_match_table_3_1_and_exact_norms() {
        for col in 0..3 {
            let b = basis(col);
            let w = b.weights().flat();
            for i in 0..9 {
                assert!(
                    (w[i] - TABLE_3_1[col][i]).abs() < 1e-9,
                    "{} w[{i}] = {} vs Table 3.1 {}",
                    RATIOS[col],
                    w[i],
                    TABLE_3_1[col][i]
                );
            }
            assert!(
                (b.norm_h() - EXACT_NORM_H[col]).abs() < 1e-13,
                "{}",
                b.norm_h()
            );
            // The printed norms carry the paper's numerical noise (−5.7e-9 at (1:1),
            // +3.8e-7 at (4:1)).
            assert!((b.norm_h() - TABLE_3_1_NORM[col]).abs() < 5e-7 * TABLE_3_1_NORM[col]);
        }
    }

    #[test]
    fn derived_weights_match_the_exact_solve_to_25_digits() {
        // Min-norm weights to 25 digits from the exact solve, (2:1) and (4:1) columns.
        let want: [[Real; 8]; 2] = [
            [
                0.0277351958555150702752537,
                -0.2166411175133090421651522,
                -0.4866818264236233979138242,
                0.05437868400363691781749846,
                0.06470915488254252889226576,
                0.09200909585417403874829452,
                -0.03817424957328516474554982,
                0.004502730573136291097670986,
            ],
            [
                0.03365588438312419645775795,
                -0.2201935306298745178746548,
                -0.5578126028758331753172647,
                -0.003670121342095868133816086,
                0.1137645933804241559437426,
                0.1346875617254999051903588,
                -0.004529104071367318411261937,
                -0.0242200499022795899913146,
            ],
        ];
        for (c, wv) in want.iter().enumerate() {
            let w = basis(c + 1).weights().flat();
            for i in 0..8 {
                assert!((w[i + 1] - wv[i]).abs() < 1e-13, "{} {i}", w[i + 1]);
            }
        }
        let w = *basis(0).weights();
        assert!((w.get(1, 3).unwrap() - -0.1107231462697128088900132).abs() < 1e-13);
        assert!((w.get(5, 5).unwrap() - 0.05888607976485678661937315).abs() < 1e-13);
        let (a, b) = (w.get(1, 3).unwrap(), w.get(3, 1).unwrap());
        assert!((a - b).abs() < 1e-14, "(1:1) is symmetric");
    }

    #[test]
    fn transposed_orientation_gives_transposed_weights() {
        // k = (n, 1) is the diagonal mirror of k = (1, n) (up to sign): min-norm weights
        // Wᵀ, same norm.
        for n in [2, 4] {
            let a = Basis2::derive([1, n]).unwrap();
            let b = Basis2::derive([n, 1]).unwrap();
            let (wa, wb) = (a.weights().transpose().flat(), b.weights().flat());
            for i in 0..9 {
                assert!((wa[i] - wb[i]).abs() < 1e-12);
            }
            assert!((a.norm_h() - b.norm_h()).abs() < 1e-12);
        }
    }

    #[test]
    fn divergence_free_by_finite_differences_of_the_analytic_field() {
        for col in 0..3 {
            let b = basis(col);
            let hw = b.support_half();
            let f = |p: [Real; 2]| b.velocity(p);
            let (mut worst, mut scale) = (0.0f64, 0.0f64);
            let n = 41;
            for ix in 0..n {
                for iy in 0..n {
                    // Cell-centred samples stay ≥ 2 FD steps away from ∂S (not C² there).
                    let p = [
                        hw[0] * (2.0 * (ix as Real + 0.5) / n as Real - 1.0),
                        hw[1] * (2.0 * (iy as Real + 0.5) / n as Real - 1.0),
                    ];
                    let dx = fd4(&f, p, 0, 1e-4 * hw[0]);
                    let dy = fd4(&f, p, 1, 1e-4 * hw[1]);
                    worst = worst.max((dx[0] + dy[1]).abs());
                    scale = scale.max(dx[0].abs().max(dy[1].abs()));
                    // The analytic Jacobian agrees with the differences.
                    let j = b.jacobian(p);
                    for c in 0..2 {
                        assert!((j[c][0] - dx[c]).abs() < 1e-6 * (1.0 + scale));
                        assert!((j[c][1] - dy[c]).abs() < 1e-6 * (1.0 + scale));
                    }
                }
            }
            assert!(
                worst < 1e-8 * scale,
                "{}: div {worst:e}, scale {scale:e}",
                RATIOS[col]
            );
        }
    }

    #[test]
    fn zero_and_c1_on_the_support_boundary() {
        for col in 0..3 {
            let b = basis(col);
            let hw = b.support_half();
            let mut vmax = 0.0f64;
            let mut jmax = 0.0f64;
            let mut jin = 0.0f64;
            for i in 0..=200 {
                let u = -1.0 + 2.0 * i as Real / 200.0;
                for p in [
                    [hw[0] * u, -hw[1]],
                    [hw[0] * u, hw[1]],
                    [-hw[0], hw[1] * u],
                    [hw[0], hw[1] * u],
                ] {
                    let v = b.velocity(p);
                    vmax = vmax.max(v[0].abs()).max(v[1].abs());
                    for r in b.jacobian(p) {
                        jmax = jmax.max(r[0].abs()).max(r[1].abs());
                    }
                    for r in b.jacobian([p[0] * 0.5, p[1] * 0.5]) {
                        jin = jin.max(r[0].abs()).max(r[1].abs());
                    }
                }
            }
            assert!(vmax < 1e-14, "{}: |b| on ∂S {vmax:e}", RATIOS[col]);
            // First derivatives vanish on ∂S (so b, zero outside, is C¹ across it).
            assert!(
                jmax < 1e-12 * jin,
                "{}: |∇b| on ∂S {jmax:e} (interior {jin:e})",
                RATIOS[col]
            );
            // And one FD step outside the support everything is zero.
            assert_eq!(b.velocity([hw[0] * 1.000001, 0.0]), [0.0, 0.0]);
        }
    }

    #[test]
    fn unit_norm_and_orthogonal_to_phi_half_neighbours_by_quadrature() {
        for col in 0..3 {
            let b = basis(col);
            let hw = b.support_half();
            let n2 = quad2([-hw[0], -hw[1]], hw, 24, 2, |p| {
                let v = b.velocity(p);
                v[0] * v[0] + v[1] * v[1]
            });
            assert!((n2 - 1.0).abs() < 1e-13, "{}: ‖b‖² = {n2}", RATIOS[col]);
            assert!((b.overlap_closed_form([0.0, 0.0]) - 1.0).abs() < 1e-13);
            for i in -1..=1i64 {
                for j in -1..=1i64 {
                    if i == 0 && j == 0 {
                        continue;
                    }
                    let c = Tiling::Half.centre(b.k(), [i, j]);
                    let lo = [(c[0] - hw[0]).max(-hw[0]), (c[1] - hw[1]).max(-hw[1])];
                    let hi = [(c[0] + hw[0]).min(hw[0]), (c[1] + hw[1]).min(hw[1])];
                    let o = quad2(lo, hi, 24, 1, |p| {
                        let (u, v) = (b.velocity(p), b.velocity([p[0] - c[0], p[1] - c[1]]));
                        u[0] * v[0] + u[1] * v[1]
                    });
                    assert!(o.abs() < 1e-13, "{} ({i},{j}): {o:e}", RATIOS[col]);
                    let s = [i as Real * 0.5, j as Real * 0.5];
                    assert!(b.overlap_closed_form(s).abs() < 1e-13);
                }
            }
        }
    }

    #[test]
    fn phi_quarter_overlaps_match_the_exact_table_and_need_four_colours() {
        // ⟨b₀, b_(i,j)⟩ at φ = 1/4, computed independently (i = x offset, j = y offset, in
        // quarter supports).
        let want: [[[Real; 4]; 4]; 3] = [
            [
                [1.0, 0.17678, 0.0, -0.07145],
                [0.17678, 0.09936, -0.14884, -0.04807],
                [0.0, -0.14884, 0.0, -0.02471],
                [-0.07145, -0.04807, -0.02471, -0.00182],
            ],
            [
                [1.0, 0.29548, 0.0, -0.00037],
                [0.00178, -0.16654, -0.06954, -0.00069],
                [0.0, 0.00874, 0.0, -0.00034],
                [-0.14581, -0.07841, -0.01025, -0.00014],
            ],
            [
                [1.0, 0.31454, 0.0, 0.00010],
                [-0.17976, -0.12606, -0.01398, 0.00006],
                [0.0, -0.00307, 0.0, 0.00002],
                [-0.18489, -0.07105, -0.00235, 0.000003],
            ],
        ];
        for col in 0..3 {
            let b = basis(col);
            for i in -4..=4i64 {
                for j in -4..=4i64 {
                    let o = b.overlap_closed_form([i as Real / 4.0, j as Real / 4.0]);
                    if i.abs() < 4 && j.abs() < 4 {
                        let w = want[col][j.unsigned_abs() as usize][i.unsigned_abs() as usize];
                        assert!(
                            (o - w).abs() < 6e-6,
                            "{} ({i},{j}): {o} vs {w}",
                            RATIOS[col]
                        );
                        let even = i % 2 == 0 && j % 2 == 0 && (i, j) != (0, 0);
                        if (i, j) != (0, 0) {
                            assert_eq!(o.abs() < 1e-12, even, "{} ({i},{j}) {o:e}", RATIOS[col]);
                        }
                    } else {
                        assert!(o.abs() < 1e-15, "offset ±4 only touches");
                    }
                    // Same colour ⇒ orthogonal (or disjoint): the parity grouping is enough.
                    if (i, j) != (0, 0) && Tiling::Quarter.colour([i, j]) == 0 {
                        assert!(o.abs() < 1e-12);
                    }
                }
            }
            // And necessary: one of each colour, pairwise non-orthogonal.
            let four = [[0i64, 0], [1, 0], [0, 1], [1, 1]];
            let colours: Vec<usize> = four.iter().map(|&c| Tiling::Quarter.colour(c)).collect();
            assert_eq!(colours, vec![0, 1, 2, 3]);
            for a in 0..4 {
                for c in a + 1..4 {
                    let d = [
                        (four[c][0] - four[a][0]) as Real,
                        (four[c][1] - four[a][1]) as Real,
                    ];
                    assert!(b.overlap_closed_form([d[0] / 4.0, d[1] / 4.0]).abs() > 1e-7);
                }
            }
        }
    }

    #[test]
    fn scaling_relation_eq_3_15() {
        for col in 0..3 {
            let b = basis(col);
            let kh = b.k();
            for m in [2u32, 4] {
                // Solving the constraints directly at m·k̂ gives the same weights and ‖h‖ …
                let sols = constraints::solve([kh[0] * m, kh[1] * m]).unwrap();
                let (w, n) = constraints::min_norm_real([kh[0] * m, kh[1] * m], &sols).unwrap();
                let wh = b.weights().flat();
                for i in 0..9 {
                    assert!((w[i] - wh[i]).abs() < 1e-12);
                }
                assert!((n - b.norm_h()).abs() < 1e-12);
                // … and b^{mk}(x) = m b^k(m x).
                let bm =
                    Basis2::from_weights([kh[0] * m, kh[1] * m], Weights::from_flat(&w)).unwrap();
                assert_eq!(bm.k(), b.scaled(m).k());
                let hw = bm.support_half();
                let mut err = 0.0f64;
                for t in 0..100 {
                    let p = [
                        hw[0] * ((t as Real * 0.37).sin()),
                        hw[1] * ((t as Real * 0.73).cos()),
                    ];
                    let v = bm.velocity(p);
                    let u = b.velocity([m as Real * p[0], m as Real * p[1]]);
                    let s = scale_factor_2d(m as Real);
                    err = err
                        .max((v[0] - s * u[0]).abs())
                        .max((v[1] - s * u[1]).abs());
                    let vs = b.scaled(m).velocity(p);
                    err = err.max((vs[0] - v[0]).abs()).max((vs[1] - v[1]).abs());
                }
                assert!(err < 1e-12, "{err:e}");
            }
        }
    }

    #[test]
    fn stream_function_derivatives_are_consistent() {
        let b = basis(1);
        let hw = b.support_half();
        for t in 0..20 {
            let p = [
                hw[0] * (t as Real * 0.41).sin(),
                hw[1] * (t as Real * 0.29).cos(),
            ];
            let d = b.stream_derivs(p);
            let v = b.velocity(p);
            assert!((d[0][1] - v[0]).abs() < 1e-12 && (d[1][0] + v[1]).abs() < 1e-12);
            let j = b.jacobian(p);
            assert!((d[1][1] - j[0][0]).abs() < 1e-9 * (1.0 + j[0][0].abs()));
            assert!((d[0][2] - j[0][1]).abs() < 1e-9 * (1.0 + j[0][1].abs()));
            assert!((d[2][0] + j[1][0]).abs() < 1e-9 * (1.0 + j[1][0].abs()));
            // d[i][j] is the derivative of d[i-1][j] in x: central difference check.
            let e = 1e-6 * hw[0];
            let (a, c) = (
                b.stream_derivs([p[0] - e, p[1]]),
                b.stream_derivs([p[0] + e, p[1]]),
            );
            for jj in 0..3 {
                for i in 1..3 {
                    let fd = (c[i - 1][jj] - a[i - 1][jj]) / (2.0 * e);
                    assert!((fd - d[i][jj]).abs() < 1e-5 * (1.0 + d[i][jj].abs()));
                }
            }
        }
    }

    /// The 3D eigenflows of Appendix 3.9: e_z (Eq. 3.30) and e_x, e_y by cyclic permutation
    /// x → y → z → x, at frequency K, on D.
    fn eigenflow3(axis: Axis, kk: [Real; 3], p: [Real; 3]) -> [Real; 3] {
        let (sx, cx) = (kk[0] * PI * p[0]).sin_cos();
        let (sy, cy) = (kk[1] * PI * p[1]).sin_cos();
        let (sz, cz) = (kk[2] * PI * p[2]).sin_cos();
        let (scc, csc, ccs) = (sx * cy * cz, cx * sy * cz, cx * cy * sz);
        let [kx, ky, kz] = kk;
        match axis {
            Axis::Z => [-kx * kz * scc, -ky * kz * csc, (kx * kx + ky * ky) * ccs],
            Axis::X => [(ky * ky + kz * kz) * scc, -kx * ky * csc, -kx * kz * ccs],
            Axis::Y => [-kx * ky * scc, (kx * kx + kz * kz) * csc, -ky * kz * ccs],
        }
    }

    #[test]
    fn table_3_4_reproduces_the_corrected_extrusion() {
        // Table 3.4 rows (axis, (a_x, a_y, a_z)) and columns k = (1,1,1), (2,2,1), (1,1,2).
        #[rustfmt::skip]
        let rows: [(Axis, [u32; 3], [Real; 3]); 30] = [
            (Axis::Y, [1,1,0], [1.0, 0.5, 1.0]),
            (Axis::Y, [1,1,2], [-0.333333333, -0.333333333, -0.11111111]),
            (Axis::Z, [1,1,2], [-0.333333333, -0.16666666, -0.22222222]),
            (Axis::Y, [1,3,0], [-0.11072314, -0.05536157, -0.11072314]),
            (Axis::Y, [1,3,2], [0.07908796, 0.05032870, 0.04258582]),
            (Axis::Z, [1,3,2], [0.04745277, 0.01509861, 0.05110299]),
            (Axis::Y, [1,5,0], [-0.13356611, -0.06678305, -0.13356611]),
            (Axis::Y, [1,5,2], [0.11575729, 0.06430960, 0.08268378]),
            (Axis::Z, [1,5,2], [0.04452203, 0.01236723, 0.06360291]),
            (Axis::Y, [3,1,0], [-0.03690771, -0.01845385, -0.03690771]),
            (Axis::Y, [3,1,2], [0.02636265, 0.01677623, 0.01419527]),
            (Axis::Z, [3,1,2], [0.00527253, 0.00167762, 0.00567811]),
            (Axis::Y, [3,3,0], [0.04209225, 0.02104612, 0.04209225]),
            (Axis::Y, [3,3,2], [-0.03443911, -0.01993843, -0.02228413]),
            (Axis::Z, [3,3,2], [-0.01147970, -0.00332307, -0.01485608]),
            (Axis::Y, [3,5,0], [-0.01787380, -0.00893690, -0.01787380]),
            (Axis::Y, [3,5,2], [0.01599235, 0.00868156, 0.01215419]),
            (Axis::Z, [3,5,2], [0.00470363, 0.00127670, 0.00714952]),
            (Axis::Y, [5,1,0], [-0.02671322, -0.01335661, -0.02671322]),
            (Axis::X, [5,1,2], [1.41909610, 1.51847588, 0.40189539]),
            (Axis::Y, [5,1,2], [0.30697067, 0.31655709, 0.09691583]),
            (Axis::Z, [5,1,2], [0.56941932, 0.30418986, 0.32406043]),
            (Axis::Y, [5,3,0], [-0.01072428, -0.00536214, -0.01072428]),
            (Axis::X, [5,3,2], [-0.09040709, -0.05933200, -0.04599034]),
            (Axis::Y, [5,3,2], [-0.04464884, -0.03039026, -0.02030169]),
            (Axis::Z, [5,3,2], [-0.03446953, -0.01140678, -0.03421844]),
            (Axis::Y, [5,5,0], [0.01177721, 0.00588860, 0.01177721]),
            (Axis::X, [5,5,2], [-0.12084482, -0.06721802, -0.08591584]),
            (Axis::Y, [5,5,2], [-0.13174965, -0.07299117, -0.09483797]),
            (Axis::Z, [5,5,2], [-0.05051889, -0.01402092, -0.07230152]),
        ];
        let norm_row = [1.19824688, 1.19824688, 0.84728849];
        for (col, k) in [[1u32, 1, 1], [2, 2, 1], [1, 1, 2]].into_iter().enumerate() {
            let b = Basis3::derive(Axis::Z, k).unwrap();
            assert!(
                (b.norm_h3() - norm_row[col]).abs() < 1e-8,
                "{}",
                b.norm_h3()
            );
            let hw = b.support_half();
            let (mut num, mut den) = (0.0, 0.0);
            let n = 9;
            for ix in 0..n {
                for iy in 0..n {
                    for iz in 0..n {
                        let f = |i: usize| (i as Real + 0.5) / n as Real;
                        // D-coordinates and the matching centred point.
                        let d = [
                            f(ix) * 2.0 * hw[0],
                            f(iy) * 2.0 * hw[1],
                            f(iz) * 2.0 * hw[2],
                        ];
                        let p = [d[0] - hw[0], d[1] - hw[1], d[2] - hw[2]];
                        let mut sum = [0.0; 3];
                        for (axis, a, c) in &rows {
                            let kk = [
                                (a[0] * k[0]) as Real,
                                (a[1] * k[1]) as Real,
                                (a[2] * k[2]) as Real,
                            ];
                            let e = eigenflow3(*axis, kk, d);
                            for q in 0..3 {
                                sum[q] += c[col] * e[q];
                            }
                        }
                        // −h₃D = −‖h₃D‖ b_z (the sign from e_y^{(K,0)} = −K_x (e, 0)).
                        let v = b.velocity(p);
                        for q in 0..3 {
                            let h3 = -b.norm_h3() * v[q];
                            num += (sum[q] - h3).powi(2);
                            den += h3 * h3;
                        }
                    }
                }
            }
            let rel = (num / den).sqrt();
            assert!(rel < 1e-6, "k {k:?}: relative residual {rel:e}");
        }
    }

    #[test]
    fn extrusion_triplets_are_divergence_free_unit_norm_and_zero_on_faces() {
        let g = gauss_legendre(20);
        for (ratio, kz) in [("1:1", 1u32), ("2:1", 1), ("4:1", 2)] {
            let kh = ratio.parse::<Ratio>().unwrap().k_hat();
            let k = [kh[0], kh[1], kz];
            for axis in Axis::ALL {
                let b = Basis3::derive(axis, k).unwrap();
                assert_eq!(b.k(), k);
                let hw = b.support_half();
                // Unit norm, 3D tensor Gauss–Legendre over the support.
                let mut n2 = 0.0;
                for (gx, wx) in &g {
                    for (gy, wy) in &g {
                        for (gz, wz) in &g {
                            let v = b.velocity([hw[0] * gx, hw[1] * gy, hw[2] * gz]);
                            n2 += wx * wy * wz * (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]);
                        }
                    }
                }
                n2 *= hw[0] * hw[1] * hw[2];
                assert!((n2 - 1.0).abs() < 1e-12, "{ratio} {axis:?}: ‖b‖² = {n2}");
                // Divergence by finite differences, and zero on all six faces.
                let f = |p: [Real; 3]| b.velocity(p);
                let (mut div, mut scale, mut face) = (0.0f64, 0.0f64, 0.0f64);
                for t in 0..300 {
                    let u = |s: Real| 0.95 * (s * t as Real).sin();
                    let p = [hw[0] * u(0.37), hw[1] * u(0.71), hw[2] * u(1.13)];
                    let mut d = 0.0;
                    for c in 0..3 {
                        let dc = fd4(&f, p, c, 1e-4 * hw[c])[c];
                        d += dc;
                        scale = scale.max(dc.abs());
                    }
                    div = div.max(d.abs());
                    for c in 0..3 {
                        for sgn in [-1.0, 1.0] {
                            let mut q = p;
                            q[c] = sgn * hw[c];
                            face = face.max(b.velocity(q).iter().fold(0.0, |m, v| m.max(v.abs())));
                        }
                    }
                    // The analytic Jacobian has zero trace.
                    let j = b.jacobian(p);
                    assert!((j[0][0] + j[1][1] + j[2][2]).abs() < 1e-10 * (1.0 + scale));
                }
                assert!(div < 1e-8 * scale, "{ratio} {axis:?}: div {div:e}");
                assert!(face < 1e-14, "{ratio} {axis:?}: face {face:e}");
            }
        }
    }

    #[test]
    fn printed_eq_3_16_prefactor_is_not_unit_norm() {
        // ∫ (2k cos²(kπz))² dz = 3k/2 (Eq. 3.18 integrates g, not g²) vs ∫ g² = 1 with
        // √(8k/3).
        for k in [1u32, 2, 4] {
            let hw = 0.5 / k as Real;
            let g = gauss_legendre(24);
            let (mut printed, mut fixed) = (0.0, 0.0);
            for (x, w) in &g {
                let z = hw * x;
                let c2 = (k as Real * PI * z).cos().powi(2);
                printed += w * hw * (2.0 * k as Real * c2).powi(2);
                fixed += w * hw * extrusion_profile(k, z).0.powi(2);
            }
            assert!((printed - 1.5 * k as Real).abs() < 1e-12);
            assert!((fixed - 1.0).abs() < 1e-13);
        }
    }

    #[test]
    fn scaling_relation_eq_3_20_and_rotation() {
        for ratio in ["1:1", "2:1"] {
            let kh = ratio.parse::<Ratio>().unwrap().k_hat();
            let b = Basis3::derive(Axis::Z, [kh[0], kh[1], 1]).unwrap();
            for m in [2u32, 4] {
                let bm = Basis3::derive(Axis::Z, [kh[0] * m, kh[1] * m, m]).unwrap();
                assert_eq!(bm, b.scaled(m));
                let hw = bm.support_half();
                let mut err = 0.0f64;
                for t in 0..100 {
                    let s = |a: Real| (a * t as Real).sin();
                    let p = [hw[0] * s(0.3), hw[1] * s(0.7), hw[2] * s(1.1)];
                    let v = bm.velocity(p);
                    let mf = m as Real;
                    let u = b.velocity([mf * p[0], mf * p[1], mf * p[2]]);
                    for c in 0..3 {
                        err = err.max((v[c] - scale_factor_3d(mf) * u[c]).abs());
                    }
                }
                assert!(err < 1e-12, "{err:e}");
            }
        }
        // b_x^{(k1,k2,k3)}(x, y, z) is b_z^{(k2,k3,k1)}(y, z, x) rotated back.
        let k = [1u32, 2, 4];
        let bx = Basis3::derive(Axis::X, k).unwrap();
        let bz = Basis3::derive(Axis::Z, [k[1], k[2], k[0]]).unwrap();
        let by = Basis3::derive(Axis::Y, k).unwrap();
        let bz2 = Basis3::derive(Axis::Z, [k[2], k[0], k[1]]).unwrap();
        for t in 0..50 {
            let s = |a: Real| 0.1 * (a * t as Real).sin();
            let p = [s(0.3), s(0.7), s(1.1)];
            let (vx, vz) = (bx.velocity(p), bz.velocity([p[1], p[2], p[0]]));
            assert_eq!([vx[1], vx[2], vx[0]], vz);
            let (vy, vz2) = (by.velocity(p), bz2.velocity([p[2], p[0], p[1]]));
            assert_eq!([vy[2], vy[0], vy[1]], vz2);
        }
    }
}

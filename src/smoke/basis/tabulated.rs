//! Tabulated basis templates, thesis §3.4.5 ("the few remaining basis templates … are stored
//! on a fine grid, and we evaluate these basis templates with tabulation"), with the
//! scaling relations Eqs. 3.15 and 3.20 applied on lookup, the 3D extrusion of Eq. 3.16
//! (corrected prefactor √(8k/3): the text's 2k gives ‖b‖² = 3k/2, since Eq. 3.18 integrates
//! the profile instead of its square), and overlap integrals ⟨b_i, b_j⟩ by quadrature on the
//! tabulated grid (the entries of BᵀB, §3.5.1).
//!
//! What is tabulated is the stream function ψ of b = (∂ψ/∂y, −∂ψ/∂x), with its exact
//! derivatives ∂x^i ∂y^j ψ (i, j ≤ 2) at the grid nodes, interpolated by tensor-product
//! quintic Hermite polynomials. ψ is then C² and the velocity C¹ everywhere, and the
//! interpolated velocity is exactly divergence-free (∂x∂yψ − ∂y∂xψ = 0 in every cell). All
//! nine nodal values vanish on ∂S (the constraints Eq. 3.11 zero ψ and all its first and
//! second derivatives there), so the table is C¹ across the support boundary too, like the
//! analytic template. Interpolation error is O(h⁵) in the velocity.

use crate::math::Real;
use crate::smoke::basis::analytic::{
    extrude_jacobian, extrude_velocity, extrusion_profile, scale_factor_2d, scale_factor_3d,
    split_frequency, Axis, Basis2,
};
use crate::smoke::basis::constraints::ConstraintError;
use std::f64::consts::PI;
use std::sync::OnceLock;

/// Default number of grid cells per axis of a tabulated template.
pub const DEFAULT_CELLS: usize = 128;
/// Largest accepted grid (cells per axis). Memory per template: (cells + 1)² × 72 bytes
/// of nodes (19 MB at 512) plus, once lattice overlaps are asked for, cells² × 576 bytes
/// of cached Gauss-point velocities (151 MB at 512, 9.4 MB at the default 128).
pub const MAX_CELLS: usize = 512;

/// Gauss–Legendre points used per cell and axis in the grid quadrature: exact for the
/// product of two interpolated velocities (degree ≤ 10 per axis) on aligned grids.
const GAUSS_POINTS: usize = 6;

/// Problems building a tabulated template.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum TemplateError {
    #[error("grid must have a multiple of 4 cells per axis in 8..={MAX_CELLS}, got {0}")]
    BadGrid(usize),
    #[error(transparent)]
    Constraints(#[from] ConstraintError),
}

/// Gauss–Legendre nodes and weights on [−1, 1] (Newton iteration on P_n).
pub fn gauss_legendre(n: usize) -> Vec<(Real, Real)> {
    (0..n)
        .map(|i| {
            let mut x = (PI * (i as Real + 0.75) / (n as Real + 0.5)).cos();
            let mut dp = 1.0;
            for _ in 0..100 {
                let (mut p0, mut p1) = (1.0, x);
                for k in 2..=n {
                    let p2 = ((2 * k - 1) as Real * x * p1 - (k - 1) as Real * p0) / k as Real;
                    p0 = p1;
                    p1 = p2;
                }
                dp = n as Real * (x * p1 - p0) / (x * x - 1.0);
                let dx = p1 / dp;
                x -= dx;
                if dx.abs() < 1e-16 {
                    break;
                }
            }
            (x, 2.0 / ((1.0 - x * x) * dp * dp))
        })
        .collect()
}

/// Quintic Hermite basis on one cell of width h at t ∈ [0, 1]: for node e ∈ {0, 1} and
/// derivative order i ∈ {0, 1, 2}, index 3e + i, the basis function (already × hⁱ) and its
/// first and second derivatives in x.
#[inline]
fn hermite5(t: Real, h: Real) -> ([Real; 6], [Real; 6], [Real; 6]) {
    let (t2, t3) = (t * t, t * t * t);
    let (t4, t5) = (t3 * t, t3 * t2);
    let v = [
        1.0 - 10.0 * t3 + 15.0 * t4 - 6.0 * t5,
        t - 6.0 * t3 + 8.0 * t4 - 3.0 * t5,
        0.5 * (t2 - 3.0 * t3 + 3.0 * t4 - t5),
        10.0 * t3 - 15.0 * t4 + 6.0 * t5,
        -4.0 * t3 + 7.0 * t4 - 3.0 * t5,
        0.5 * (t3 - 2.0 * t4 + t5),
    ];
    let d = [
        -30.0 * t2 + 60.0 * t3 - 30.0 * t4,
        1.0 - 18.0 * t2 + 32.0 * t3 - 15.0 * t4,
        0.5 * (2.0 * t - 9.0 * t2 + 12.0 * t3 - 5.0 * t4),
        30.0 * t2 - 60.0 * t3 + 30.0 * t4,
        -12.0 * t2 + 28.0 * t3 - 15.0 * t4,
        0.5 * (3.0 * t2 - 8.0 * t3 + 5.0 * t4),
    ];
    let dd = [
        -60.0 * t + 180.0 * t2 - 120.0 * t3,
        -36.0 * t + 96.0 * t2 - 60.0 * t3,
        0.5 * (2.0 - 18.0 * t + 36.0 * t2 - 20.0 * t3),
        60.0 * t - 180.0 * t2 + 120.0 * t3,
        -24.0 * t + 84.0 * t2 - 60.0 * t3,
        0.5 * (6.0 * t - 24.0 * t2 + 20.0 * t3),
    ];
    let hp = [1.0, h, h * h, 1.0, h, h * h];
    (
        std::array::from_fn(|n| v[n] * hp[n]),
        std::array::from_fn(|n| d[n] * hp[n] / h),
        std::array::from_fn(|n| dd[n] * hp[n] / (h * h)),
    )
}

/// A 2D template b^k̂ tabulated on a fine grid over its support S^k̂.
#[derive(Clone, Debug)]
pub struct Template2 {
    basis: Basis2,
    cells: usize,
    lo: [Real; 2],
    h: [Real; 2],
    /// (cells + 1)² nodes, row-major in y; ∂x^i ∂y^j ψ at index 3i + j.
    nodes: Vec<[Real; 9]>,
    /// Velocities at the Gauss points of every cell (filled on the first lattice overlap).
    gauss: OnceLock<Vec<[Real; 2]>>,
}

impl Template2 {
    /// Tabulate `basis` with `cells` × `cells` cells over its support.
    pub fn new(basis: Basis2, cells: usize) -> Result<Template2, TemplateError> {
        if !(8..=MAX_CELLS).contains(&cells) || !cells.is_multiple_of(4) {
            return Err(TemplateError::BadGrid(cells));
        }
        let hw = basis.support_half();
        let lo = [-hw[0], -hw[1]];
        let h = [2.0 * hw[0] / cells as Real, 2.0 * hw[1] / cells as Real];
        let n = cells + 1;
        let mut nodes = Vec::with_capacity(n * n);
        for iy in 0..n {
            for ix in 0..n {
                // Nodes on ∂S are placed exactly there, where every value is (≈) zero.
                let p = [
                    if ix == cells {
                        hw[0]
                    } else {
                        lo[0] + ix as Real * h[0]
                    },
                    if iy == cells {
                        hw[1]
                    } else {
                        lo[1] + iy as Real * h[1]
                    },
                ];
                let d = basis.stream_derivs(p);
                nodes.push(std::array::from_fn(|m| d[m / 3][m % 3]));
            }
        }
        Ok(Template2 {
            basis,
            cells,
            lo,
            h,
            nodes,
            gauss: OnceLock::new(),
        })
    }

    /// Derive and tabulate the template of frequency k̂ (any k: reduced to k̂ first).
    pub fn derive(k: [u32; 2], cells: usize) -> Result<Template2, TemplateError> {
        let (kh, _) = split_frequency(k).ok_or(ConstraintError::BadFrequency(k[0], k[1]))?;
        Template2::new(Basis2::derive(kh)?, cells)
    }

    /// The analytic template behind the table.
    pub fn basis(&self) -> &Basis2 {
        &self.basis
    }
    /// Its wavenumber k̂.
    pub fn k(&self) -> [u32; 2] {
        self.basis.k()
    }
    pub fn cells(&self) -> usize {
        self.cells
    }
    pub fn support_half(&self) -> [Real; 2] {
        self.basis.support_half()
    }

    /// Cell index and local coordinate along one axis; `None` outside the support.
    #[inline]
    fn locate(&self, x: Real, axis: usize) -> Option<(usize, Real)> {
        let u = (x - self.lo[axis]) / self.h[axis];
        let n = self.cells as Real;
        if !(0.0..=n).contains(&u) {
            return None;
        }
        let i = (u.floor() as usize).min(self.cells - 1);
        Some((i, u - i as Real))
    }

    /// Σ over the 4 corners and 9 nodal values of D · X_a(x) · Y_b(y) for the requested
    /// (a, b) derivative orders (a, b ∈ {0, 1, 2}).
    #[inline]
    fn eval<const N: usize>(&self, p: [Real; 2], orders: [(usize, usize); N]) -> [Real; N] {
        let (Some((ix, tx)), Some((iy, ty))) = (self.locate(p[0], 0), self.locate(p[1], 1)) else {
            return [0.0; N];
        };
        self.eval_cell(ix, iy, tx, ty, orders)
    }

    #[inline]
    fn eval_cell<const N: usize>(
        &self,
        ix: usize,
        iy: usize,
        tx: Real,
        ty: Real,
        orders: [(usize, usize); N],
    ) -> [Real; N] {
        let bx = hermite5(tx, self.h[0]);
        let by = hermite5(ty, self.h[1]);
        let pick = |b: &([Real; 6], [Real; 6], [Real; 6]), o: usize| match o {
            0 => b.0,
            1 => b.1,
            _ => b.2,
        };
        let stride = self.cells + 1;
        let mut out = [0.0; N];
        for (r, &(a, b)) in orders.iter().enumerate() {
            let (xs, ys) = (pick(&bx, a), pick(&by, b));
            let mut s = 0.0;
            for ey in 0..2 {
                for ex in 0..2 {
                    let node = &self.nodes[(iy + ey) * stride + ix + ex];
                    for i in 0..3 {
                        let xi = xs[3 * ex + i];
                        let mut row = 0.0;
                        for j in 0..3 {
                            row += node[3 * i + j] * ys[3 * ey + j];
                        }
                        s += xi * row;
                    }
                }
            }
            out[r] = s;
        }
        out
    }

    /// Tabulated b^k̂ at a local (centred) point; zero outside S^k̂.
    #[inline]
    pub fn velocity(&self, p: [Real; 2]) -> [Real; 2] {
        let [vy_, vx_] = self.eval(p, [(1, 0), (0, 1)]);
        [vx_, -vy_]
    }

    /// Tabulated stream function ψ (b = (∂ψ/∂y, −∂ψ/∂x)).
    pub fn stream(&self, p: [Real; 2]) -> Real {
        self.eval(p, [(0, 0)])[0]
    }

    /// ∂b_c/∂x_d of the interpolant (row c, column d). Its trace is exactly zero.
    pub fn jacobian(&self, p: [Real; 2]) -> [[Real; 2]; 2] {
        let [xy, yy, xx] = self.eval(p, [(1, 1), (0, 2), (2, 0)]);
        [[xy, yy], [-xx, -xy]]
    }

    /// Eq. 3.15 on lookup: b^{m k̂}(p) = m b^k̂(m p).
    #[inline]
    pub fn velocity_scaled(&self, m: Real, p: [Real; 2]) -> [Real; 2] {
        let v = self.velocity([m * p[0], m * p[1]]);
        let s = scale_factor_2d(m);
        [s * v[0], s * v[1]]
    }

    /// Jacobian of the scaled template, m² J(m p).
    pub fn jacobian_scaled(&self, m: Real, p: [Real; 2]) -> [[Real; 2]; 2] {
        let j = self.jacobian([m * p[0], m * p[1]]);
        j.map(|r| r.map(|v| v * m * m))
    }

    fn gauss_samples(&self) -> &[[Real; 2]] {
        self.gauss.get_or_init(|| {
            let g = gauss_legendre(GAUSS_POINTS);
            let n = self.cells;
            let mut out = Vec::with_capacity(n * n * GAUSS_POINTS * GAUSS_POINTS);
            for cy in 0..n {
                for cx in 0..n {
                    for (gy, _) in &g {
                        for (gx, _) in &g {
                            let [a, b] = self.eval_cell(
                                cx,
                                cy,
                                0.5 * (gx + 1.0),
                                0.5 * (gy + 1.0),
                                [(1, 0), (0, 1)],
                            );
                            out.push([b, -a]);
                        }
                    }
                }
            }
            out
        })
    }

    /// ⟨b^k̂_0, b^k̂_c⟩ for a centre offset c = (s_x/k_x, s_y/k_y), `s` in units of the
    /// support size, by quadrature on the tabulated grid. When `s · cells` is integral
    /// (lattice offsets φ = 1/2, 1/4 on a grid of 4n cells) the two grids align and cached
    /// Gauss-point velocities are reused; otherwise see [`overlap`].
    pub fn lattice_overlap(&self, s: [Real; 2]) -> Real {
        let n = self.cells as i64;
        let d = [s[0] * n as Real, s[1] * n as Real];
        let aligned = d.iter().all(|v| (v - v.round()).abs() < 1e-9);
        if !aligned {
            let hw = self.support_half();
            let c = [2.0 * hw[0] * s[0], 2.0 * hw[1] * s[1]];
            return overlap(
                &Placed2::new(self, 1.0, [0.0, 0.0]),
                &Placed2::new(self, 1.0, c),
            );
        }
        let (dx, dy) = (d[0].round() as i64, d[1].round() as i64);
        if dx.abs() >= n || dy.abs() >= n {
            return 0.0;
        }
        let g = gauss_legendre(GAUSS_POINTS);
        let wts: Vec<Real> = g
            .iter()
            .flat_map(|(_, wy)| g.iter().map(move |(_, wx)| wx * wy))
            .collect();
        let samples = self.gauss_samples();
        let per = GAUSS_POINTS * GAUSS_POINTS;
        let mut sum = 0.0;
        for cy in dy.max(0)..(n + dy).min(n) {
            for cx in dx.max(0)..(n + dx).min(n) {
                let a = &samples[((cy * n + cx) as usize) * per..][..per];
                let b = &samples[(((cy - dy) * n + cx - dx) as usize) * per..][..per];
                let mut cell = 0.0;
                for q in 0..per {
                    cell += wts[q] * (a[q][0] * b[q][0] + a[q][1] * b[q][1]);
                }
                sum += cell;
            }
        }
        sum * 0.25 * self.h[0] * self.h[1]
    }

    /// ‖b‖² by quadrature on the grid.
    pub fn norm_sq(&self) -> Real {
        self.lattice_overlap([0.0, 0.0])
    }
}

/// One basis of a layer: a tabulated template scaled by m (Eq. 3.15) and centred at c,
/// b(x) = m · t(m (x − c)).
#[derive(Clone, Copy, Debug)]
pub struct Placed2<'a> {
    pub template: &'a Template2,
    pub scale: Real,
    pub centre: [Real; 2],
}

impl<'a> Placed2<'a> {
    pub fn new(template: &'a Template2, scale: Real, centre: [Real; 2]) -> Self {
        Placed2 {
            template,
            scale,
            centre,
        }
    }
    pub fn velocity(&self, x: [Real; 2]) -> [Real; 2] {
        self.template
            .velocity_scaled(self.scale, [x[0] - self.centre[0], x[1] - self.centre[1]])
    }
    /// Support box [lo, hi] per axis.
    pub fn support(&self, axis: usize) -> (Real, Real) {
        let hw = self.template.support_half()[axis] / self.scale;
        (self.centre[axis] - hw, self.centre[axis] + hw)
    }
    /// The physical positions of its grid lines along an axis.
    fn grid_lines(&self, axis: usize) -> impl Iterator<Item = Real> + '_ {
        let (lo, hi) = self.support(axis);
        let n = self.template.cells;
        (0..=n).map(move |i| lo + (hi - lo) * i as Real / n as Real)
    }
}

/// ⟨a, b⟩ over the intersection of the supports, by Gauss–Legendre quadrature on every
/// sub-rectangle of the union of both grids (where the integrand is one polynomial), so
/// bases of different scales or at off-lattice offsets are integrated as accurately as
/// aligned ones.
pub fn overlap(a: &Placed2, b: &Placed2) -> Real {
    let mut breaks: [Vec<Real>; 2] = [Vec::new(), Vec::new()];
    for axis in 0..2 {
        let (alo, ahi) = a.support(axis);
        let (blo, bhi) = b.support(axis);
        let (lo, hi) = (alo.max(blo), ahi.min(bhi));
        if hi <= lo {
            return 0.0;
        }
        let tol = 1e-12 * (hi - lo).max(ahi - alo);
        let mut v: Vec<Real> = a
            .grid_lines(axis)
            .chain(b.grid_lines(axis))
            .filter(|&x| x > lo + tol && x < hi - tol)
            .collect();
        v.push(lo);
        v.push(hi);
        v.sort_by(Real::total_cmp);
        v.dedup_by(|x, y| (*x - *y).abs() <= tol);
        breaks[axis] = v;
    }
    let g = gauss_legendre(GAUSS_POINTS);
    let mut sum = 0.0;
    for wy in breaks[1].windows(2) {
        let (my, ry) = (0.5 * (wy[0] + wy[1]), 0.5 * (wy[1] - wy[0]));
        for wx in breaks[0].windows(2) {
            let (mx, rx) = (0.5 * (wx[0] + wx[1]), 0.5 * (wx[1] - wx[0]));
            let mut cell = 0.0;
            for (gy, wgy) in &g {
                for (gx, wgx) in &g {
                    let p = [mx + rx * gx, my + ry * gy];
                    let (u, v) = (a.velocity(p), b.velocity(p));
                    cell += wgx * wgy * (u[0] * v[0] + u[1] * v[1]);
                }
            }
            sum += cell * rx * ry;
        }
    }
    sum
}

/// A 3D template b_axis^k (Eq. 3.16, corrected prefactor): a tabulated plane template of
/// frequency k̂_p (scaled by m_p, Eq. 3.15) extruded along the axis with frequency k_axis.
#[derive(Clone, Debug)]
pub struct Template3 {
    axis: Axis,
    k: [u32; 3],
    plane_scale: u32,
    plane: Template2,
}

impl Template3 {
    /// Derive and tabulate b_axis^k for any positive k.
    pub fn derive(axis: Axis, k: [u32; 3], cells: usize) -> Result<Template3, TemplateError> {
        if k.contains(&0) {
            return Err(ConstraintError::BadFrequency(k[0], k[1]).into());
        }
        let kp = axis.plane_frequency(k);
        let (kh, m) = split_frequency(kp).ok_or(ConstraintError::BadFrequency(kp[0], kp[1]))?;
        Ok(Template3 {
            axis,
            k,
            plane_scale: m,
            plane: Template2::new(Basis2::derive(kh)?, cells)?,
        })
    }
    pub fn axis(&self) -> Axis {
        self.axis
    }
    /// Its wavenumber k = (k_x, k_y, k_z).
    pub fn k(&self) -> [u32; 3] {
        self.k
    }
    pub fn k_axis(&self) -> u32 {
        self.k[self.axis.index()]
    }
    /// The tabulated plane template (frequency k̂_p) and its scale m_p.
    pub fn plane(&self) -> (&Template2, u32) {
        (&self.plane, self.plane_scale)
    }
    pub fn support_half(&self) -> [Real; 3] {
        self.k.map(|v| 0.5 / v as Real)
    }
    /// Tabulated b_axis^k at a local (centred) point; zero outside its support.
    #[inline]
    pub fn velocity(&self, p: [Real; 3]) -> [Real; 3] {
        let m = self.plane_scale as Real;
        extrude_velocity(self.axis, self.k_axis(), p, |q| {
            self.plane.velocity_scaled(m, q)
        })
    }
    pub fn jacobian(&self, p: [Real; 3]) -> [[Real; 3]; 3] {
        let m = self.plane_scale as Real;
        extrude_jacobian(
            self.axis,
            self.k_axis(),
            p,
            |q| self.plane.velocity_scaled(m, q),
            |q| self.plane.jacobian_scaled(m, q),
        )
    }
    /// Eq. 3.20 on lookup: b^{m k}(p) = m^{3/2} b^k(m p).
    pub fn velocity_scaled(&self, m: Real, p: [Real; 3]) -> [Real; 3] {
        let v = self.velocity(p.map(|c| m * c));
        let s = scale_factor_3d(m);
        v.map(|c| s * c)
    }
    /// ‖b‖²: the profile integral ∫ g² (24-point Gauss–Legendre) times the plane
    /// template's grid quadrature (the template is separable).
    pub fn norm_sq(&self) -> Real {
        let k = self.k_axis();
        let hw = 0.5 / k as Real;
        let prof: Real = gauss_legendre(24)
            .iter()
            .map(|(x, w)| w * hw * extrusion_profile(k, hw * x).0.powi(2))
            .sum();
        prof * self.plane.norm_sq()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::smoke::basis::analytic::tests::{basis, fd4, RATIOS};
    use crate::smoke::basis::analytic::{Basis3, Tiling};

    const CELLS: usize = 64;

    fn table(col: usize) -> Template2 {
        Template2::new(basis(col), CELLS).unwrap()
    }

    #[test]
    fn gauss_legendre_integrates_polynomials() {
        let g = gauss_legendre(6);
        assert!((g.iter().map(|p| p.1).sum::<Real>() - 2.0).abs() < 1e-15);
        for d in 0..12 {
            let s: Real = g.iter().map(|(x, w)| w * x.powi(d)).sum();
            let want = if d % 2 == 0 {
                2.0 / (d + 1) as Real
            } else {
                0.0
            };
            assert!((s - want).abs() < 1e-14, "degree {d}");
        }
    }

    #[test]
    fn hermite_reproduces_quintics() {
        // f(x) = Σ c_n xⁿ on [0.3, 0.3 + h] from its values and derivatives at both ends.
        let c = [0.7, -1.3, 2.1, 0.4, -0.9, 1.7];
        let f = |x: Real, o: usize| -> Real {
            (o..6)
                .map(|n| {
                    let fall: Real = (0..o).map(|j| (n - j) as Real).product();
                    c[n] * fall * x.powi((n - o) as i32)
                })
                .sum()
        };
        let (x0, h) = (0.3, 0.8);
        for t in [0.0, 0.13, 0.5, 0.77, 1.0] {
            let (v, d, dd) = hermite5(t, h);
            let (mut s0, mut s1, mut s2) = (0.0, 0.0, 0.0);
            for e in 0..2 {
                for i in 0..3 {
                    let fv = f(x0 + e as Real * h, i);
                    s0 += fv * v[3 * e + i];
                    s1 += fv * d[3 * e + i];
                    s2 += fv * dd[3 * e + i];
                }
            }
            let x = x0 + t * h;
            assert!((s0 - f(x, 0)).abs() < 1e-12);
            assert!((s1 - f(x, 1)).abs() < 1e-11);
            assert!((s2 - f(x, 2)).abs() < 1e-10);
        }
    }

    #[test]
    fn bad_grids_are_refused() {
        for cells in [0, 4, 30, 516, 2048] {
            assert_eq!(
                Template2::new(basis(0), cells).unwrap_err(),
                TemplateError::BadGrid(cells)
            );
        }
    }

    #[test]
    fn tabulated_matches_analytic_and_is_c1() {
        for col in 0..3 {
            let t = table(col);
            let b = t.basis();
            let hw = t.support_half();
            let (mut err, mut vmax, mut jerr, mut jmax) = (0.0f64, 0.0f64, 0.0f64, 0.0f64);
            for i in 0..997 {
                let p = [
                    hw[0] * (i as Real * 0.613).sin(),
                    hw[1] * (i as Real * 0.377).cos(),
                ];
                let (u, v) = (t.velocity(p), b.velocity(p));
                vmax = vmax.max(v[0].abs()).max(v[1].abs());
                err = err.max((u[0] - v[0]).abs()).max((u[1] - v[1]).abs());
                let (ju, jv) = (t.jacobian(p), b.jacobian(p));
                for c in 0..2 {
                    for d in 0..2 {
                        jmax = jmax.max(jv[c][d].abs());
                        jerr = jerr.max((ju[c][d] - jv[c][d]).abs());
                    }
                }
                // The interpolant's own divergence is exactly zero.
                assert_eq!(ju[0][0] + ju[1][1], 0.0);
            }
            assert!(
                err < 1e-7 * vmax,
                "{}: velocity error {err:e} of {vmax}",
                RATIOS[col]
            );
            // Eq. 3.15 on lookup: the table at k̂ serves the layer m·k̂.
            let fine = b.scaled(4);
            for i in 0..50 {
                let p = [
                    0.2 * hw[0] * (i as Real).sin(),
                    0.2 * hw[1] * (i as Real * 1.3).cos(),
                ];
                let (u, v) = (t.velocity_scaled(4.0, p), fine.velocity(p));
                assert!((u[0] - v[0]).abs().max((u[1] - v[1]).abs()) < 4e-7 * vmax);
            }
            assert!(
                jerr < 1e-5 * jmax,
                "{}: jacobian error {jerr:e} of {jmax}",
                RATIOS[col]
            );
            // C¹ across cell edges: the Jacobian from both sides of a grid line agrees.
            let xe = -hw[0] + 17.0 * 2.0 * hw[0] / CELLS as Real;
            let ye = -hw[1] + 41.0 * 2.0 * hw[1] / CELLS as Real;
            for p in [[xe, 0.1 * hw[1]], [0.3 * hw[0], ye]] {
                let e = 1e-12;
                let (a, c) = (
                    t.jacobian([p[0] - e, p[1] - e]),
                    t.jacobian([p[0] + e, p[1] + e]),
                );
                for r in 0..2 {
                    for s in 0..2 {
                        assert!((a[r][s] - c[r][s]).abs() < 1e-6 * jmax);
                    }
                }
            }
        }
    }

    #[test]
    fn tabulated_is_divergence_free_zero_and_c1_on_the_boundary() {
        for col in 0..3 {
            let t = table(col);
            let hw = t.support_half();
            let f = |p: [Real; 2]| t.velocity(p);
            let (mut div, mut scale) = (0.0f64, 0.0f64);
            let n = 37;
            for ix in 0..n {
                for iy in 0..n {
                    let p = [
                        hw[0] * (2.0 * (ix as Real + 0.5) / n as Real - 1.0),
                        hw[1] * (2.0 * (iy as Real + 0.5) / n as Real - 1.0),
                    ];
                    let dx = fd4(&f, p, 0, 1e-4 * hw[0]);
                    let dy = fd4(&f, p, 1, 1e-4 * hw[1]);
                    div = div.max((dx[0] + dy[1]).abs());
                    scale = scale.max(dx[0].abs()).max(dy[1].abs());
                }
            }
            assert!(
                div < 1e-8 * scale,
                "{}: FD div {div:e} of {scale:e}",
                RATIOS[col]
            );
            let (mut vb, mut jb) = (0.0f64, 0.0f64);
            for i in 0..=500 {
                let u = -1.0 + 2.0 * i as Real / 500.0;
                for p in [
                    [hw[0] * u, -hw[1]],
                    [hw[0] * u, hw[1]],
                    [-hw[0], hw[1] * u],
                    [hw[0], hw[1] * u],
                ] {
                    vb = vb.max(t.velocity(p).iter().fold(0.0, |m, v| m.max(v.abs())));
                    for r in t.jacobian(p) {
                        jb = jb.max(r[0].abs()).max(r[1].abs());
                    }
                }
            }
            assert!(vb < 1e-13, "{}: |b| on ∂S {vb:e}", RATIOS[col]);
            assert!(jb < 1e-10 * scale, "{}: |∇b| on ∂S {jb:e}", RATIOS[col]);
            assert_eq!(t.velocity([hw[0] * 1.01, 0.0]), [0.0, 0.0]);
        }
    }

    #[test]
    fn grid_quadrature_unit_norm_and_lattice_overlaps() {
        for col in 0..3 {
            let t = table(col);
            let b = t.basis();
            // Quintic Hermite at 64 cells: ‖b‖² ≈ 1 − 2e-9 (1 − 4e-11 at 128).
            assert!(
                (t.norm_sq() - 1.0).abs() < 5e-9,
                "{}: {}",
                RATIOS[col],
                t.norm_sq()
            );
            for i in -4..=4i64 {
                for j in -4..=4i64 {
                    let s = [i as Real / 4.0, j as Real / 4.0];
                    let (q, exact) = (t.lattice_overlap(s), b.overlap_closed_form(s));
                    assert!(
                        (q - exact).abs() < 5e-9,
                        "{} ({i},{j}): {q} vs {exact}",
                        RATIOS[col]
                    );
                    if (i, j) != (0, 0) && Tiling::Quarter.colour([i, j]) == 0 {
                        assert!(q.abs() < 5e-9, "same colour ⇒ orthogonal");
                    }
                }
            }
        }
    }

    #[test]
    fn general_overlap_agrees_with_aligned_path_and_other_scales() {
        let t = table(1);
        let b = t.basis();
        // Aligned offset, through the general path.
        let hw = t.support_half();
        let c = [2.0 * hw[0] * 0.25, 2.0 * hw[1] * -0.5];
        let g = overlap(
            &Placed2::new(&t, 1.0, [0.0, 0.0]),
            &Placed2::new(&t, 1.0, c),
        );
        assert!((g - t.lattice_overlap([0.25, -0.5])).abs() < 1e-12);
        // Off-lattice offset.
        let s = [0.1234, 0.377];
        assert!((t.lattice_overlap(s) - b.overlap_closed_form(s)).abs() < 5e-9);
        // A finer layer (m = 2) against the analytic field at m·k̂.
        let fine = b.scaled(2);
        let cf = [0.07, -0.05];
        let q = overlap(
            &Placed2::new(&t, 1.0, [0.0, 0.0]),
            &Placed2::new(&t, 2.0, cf),
        );
        // Over the fine support only, where both analytic fields are smooth.
        let fw = fine.support_half();
        let (lo, hi) = (
            [cf[0] - fw[0], cf[1] - fw[1]],
            [cf[0] + fw[0], cf[1] + fw[1]],
        );
        let exact = crate::smoke::basis::analytic::tests::quad2(lo, hi, 24, 2, |p| {
            let (u, v) = (b.velocity(p), fine.velocity([p[0] - cf[0], p[1] - cf[1]]));
            u[0] * v[0] + u[1] * v[1]
        });
        assert!((q - exact).abs() < 1e-8, "{q} vs {exact}");
        assert!(q.abs() > 1e-3, "different layers are not orthogonal");
    }

    #[test]
    fn tabulated_3d_triplets_match_analytic_and_unit_norm() {
        for (ratio, kz) in [("1:1", 1u32), ("4:1", 2)] {
            let kh = ratio
                .parse::<crate::smoke::basis::analytic::Ratio>()
                .unwrap()
                .k_hat();
            let k = [kh[0], kh[1], kz];
            for axis in Axis::ALL {
                let t = Template3::derive(axis, k, CELLS).unwrap();
                let b = Basis3::derive(axis, k).unwrap();
                assert!(
                    (t.norm_sq() - 1.0).abs() < 5e-9,
                    "{ratio} {axis:?} {}",
                    t.norm_sq()
                );
                let hw = t.support_half();
                let f = |p: [Real; 3]| t.velocity(p);
                let (mut err, mut vmax, mut div, mut scale) = (0.0f64, 0.0f64, 0.0f64, 0.0f64);
                for i in 0..400 {
                    let s = |a: Real| 0.97 * (a * i as Real).sin();
                    let p = [hw[0] * s(0.31), hw[1] * s(0.67), hw[2] * s(1.19)];
                    let (u, v) = (t.velocity(p), b.velocity(p));
                    for c in 0..3 {
                        vmax = vmax.max(v[c].abs());
                        err = err.max((u[c] - v[c]).abs());
                    }
                    let j = t.jacobian(p);
                    assert!((j[0][0] + j[1][1] + j[2][2]).abs() < 1e-9 * (1.0 + vmax));
                    let mut d = 0.0;
                    for c in 0..3 {
                        let dc = fd4(&f, p, c, 1e-4 * hw[c])[c];
                        d += dc;
                        scale = scale.max(dc.abs());
                    }
                    div = div.max(d.abs());
                }
                assert!(err < 1e-7 * vmax, "{ratio} {axis:?}: {err:e}");
                assert!(div < 1e-8 * scale, "{ratio} {axis:?}: div {div:e}");
                // Eq. 3.20 on lookup.
                let p = [0.1 * hw[0], -0.2 * hw[1], 0.3 * hw[2]];
                let t2 = Template3::derive(axis, [2 * k[0], 2 * k[1], 2 * k[2]], CELLS).unwrap();
                let (a, c) = (t2.velocity(p), t.velocity_scaled(2.0, p));
                for q in 0..3 {
                    assert!((a[q] - c[q]).abs() < 1e-12 * (1.0 + a[q].abs()));
                }
            }
        }
    }
}

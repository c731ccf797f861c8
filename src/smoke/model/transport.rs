//! Rigid transport of basis coefficients, thesis §3.5.2, Eqs. 3.21–3.23: each basis moves
//! by Δt Σ_j ũ_j t_ij (Eq. 3.21) and its coefficient is redistributed onto the lattice.
//!
//! * [`Method::Linear`], Eq. 3.23 with the node weights corrected so they sum to 1 (as printed they do not):
//!   corner (i, j) of the lattice cell containing the new centre gets
//!   (1 − |i − α/φ|)(1 − |j − β/φ|), L¹-normalised over the corners that exist (a basis
//!   moving towards the domain wall keeps its coefficient). Moving a lone basis anywhere
//!   and each corner back to the start restores the coefficient (§3.5.2's L¹ property).
//! * [`Method::Trig`], the corrected Eq. 3.22 weights sin(π(φ − |iφ − α|))/sin(πφ) per
//!   axis, unnormalised as printed: exact for the fundamental eigenflow, but they inflate
//!   the coefficient (Σ w up to 1.17 in 2D at φ = 1/4), shown for comparison.
//! * [`Method::Accurate`] (beyond the paper): the L² projection of the shifted basis onto
//!   every same-layer basis whose support overlaps it (up to 8 × 8 at φ = 1/4), with the
//!   overlap integrals in closed form (1D sine and cosine integrals over the intersection
//!   of the two supports) — lattice offsets tabulated per layer, shifted ones from per-axis
//!   tables of the 1D integrals — and the small SPD system solved by Cholesky. At φ = 1/4
//!   the 4-corner move of the actual basis has 0.63 relative L² error at half a spacing
//!   along one axis (0.77 at the cell centre), even with optimal weights; [`shift_quality`]
//!   measures both.

use crate::math::Real;
use crate::smoke::basis::analytic::{Basis2, Tiling};
use crate::smoke::basis::constraints::{i_cos, i_sin, HARMONICS};
use crate::smoke::model::interactions_2d::Interactions;
use crate::smoke::model::lattice_2d::Lattice;
use rayon::prelude::*;
use std::f64::consts::PI;

/// Fractional lattice coordinates closer than this to a node snap onto it.
const SNAP: Real = 1e-9;

/// How a moved coefficient is put back on the lattice.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Method {
    /// Eq. 3.23, corrected bilinear weights, L¹-normalised (the thesis' method).
    Linear,
    /// Eq. 3.22, corrected trigonometric weights (comparison only).
    Trig,
    /// Projection onto all overlapping same-layer bases (closed-form overlaps).
    Accurate,
}

/// Problems of a transport step.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum TransportError {
    #[error("expected {want} {what}, got {got}")]
    Length {
        what: &'static str,
        want: usize,
        got: usize,
    },
    #[error("displacement of basis {basis} is not finite: {d:?}")]
    NonFinite { basis: usize, d: [Real; 2] },
}

/// What a move did.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct MoveReport {
    /// Bases whose centre left its lattice node.
    pub moved: usize,
    /// Σ |coefficient| that found no lattice node (moved out of the domain).
    pub lost: Real,
    /// Accurate moves that fell back to the linear weights (singular local system).
    pub fallback: usize,
}

/// Closed-form overlaps ⟨b_0, b_s⟩ of one template for any offset s (support units).
#[derive(Clone, Debug)]
pub struct OverlapTable {
    w: [[Real; 3]; 3],
    k: [Real; 2],
    inv_norm2: Real,
    phi: Real,
    /// Overlaps at lattice offsets −R..=R per axis (R = 1/φ − 1), row-major in y.
    lattice: Vec<Real>,
    reach: i64,
}

impl OverlapTable {
    pub fn new(basis: &Basis2, tiling: Tiling) -> OverlapTable {
        let phi = tiling.phi();
        let reach = (1.0 / phi).round() as i64 - 1;
        let k = basis.k();
        let mut t = OverlapTable {
            w: basis.weights().0,
            k: [k[0] as Real, k[1] as Real],
            inv_norm2: 1.0 / (basis.norm_h() * basis.norm_h()),
            phi,
            lattice: Vec::new(),
            reach,
        };
        let side: Vec<Real> = (-reach..=reach).map(|d| d as Real * phi).collect();
        t.lattice = t.grid(&side, &side);
        t
    }

    /// Per-axis 1D integrals (I_S, I_C)[a][b] at shift s.
    fn axis(s: Real) -> ([[Real; 3]; 3], [[Real; 3]; 3]) {
        let mut is = [[0.0; 3]; 3];
        let mut ic = [[0.0; 3]; 3];
        for (ia, &a) in HARMONICS.iter().enumerate() {
            for (ib, &b) in HARMONICS.iter().enumerate() {
                is[ia][ib] = i_sin(a, b, s);
                ic[ia][ib] = i_cos(a, b, s);
            }
        }
        (is, ic)
    }

    fn combine(
        &self,
        x: &([[Real; 3]; 3], [[Real; 3]; 3]),
        y: &([[Real; 3]; 3], [[Real; 3]; 3]),
    ) -> Real {
        let (kx, ky) = (self.k[0], self.k[1]);
        let h = HARMONICS.map(|v| v as Real);
        let mut sum = 0.0;
        for ia in 0..3 {
            for ja in 0..3 {
                let wa = self.w[ia][ja];
                for ib in 0..3 {
                    for jb in 0..3 {
                        let xc = h[ja] * h[jb] * ky * ky * x.0[ia][ib] * y.1[ja][jb];
                        let yc = h[ia] * h[ib] * kx * kx * x.1[ia][ib] * y.0[ja][jb];
                        sum += wa * self.w[ib][jb] * (xc + yc);
                    }
                }
            }
        }
        sum * self.inv_norm2 / (kx * ky)
    }

    /// ⟨b_0, b_s⟩ for every (s_x, s_y) of the grid, row-major in y.
    pub fn grid(&self, sx: &[Real], sy: &[Real]) -> Vec<Real> {
        let ax: Vec<_> = sx.iter().map(|&s| Self::axis(s)).collect();
        let ay: Vec<_> = sy.iter().map(|&s| Self::axis(s)).collect();
        let mut out = Vec::with_capacity(sx.len() * sy.len());
        for y in &ay {
            for x in &ax {
                out.push(self.combine(x, y));
            }
        }
        out
    }

    /// ⟨b_0, b_s⟩ for one offset s in support units.
    pub fn at(&self, s: [Real; 2]) -> Real {
        self.combine(&Self::axis(s[0]), &Self::axis(s[1]))
    }

    /// ⟨b_0, b_d⟩ at a lattice offset d (in spacings).
    pub fn lattice(&self, d: [i64; 2]) -> Real {
        let r = self.reach;
        if d[0].abs() > r || d[1].abs() > r {
            return 0.0;
        }
        self.lattice[((d[1] + r) * (2 * r + 1) + d[0] + r) as usize]
    }
}

/// Snap a lattice coordinate onto a node when within [`SNAP`]; returns (floor, fraction).
fn split(u: Real) -> (i64, Real) {
    let r = u.round();
    if (u - r).abs() < SNAP {
        return (r as i64, 0.0);
    }
    let f = u.floor();
    (f as i64, u - f)
}

/// Weights of a basis whose centre sits at lattice coordinates `u` (in spacings), over
/// the nodes accepted by `avail`; an empty list means the coefficient is lost.
/// Returns (weights, fell back to linear).
pub fn shift_weights(
    method: Method,
    table: Option<&OverlapTable>,
    phi: Real,
    u: [Real; 2],
    avail: impl Fn([i64; 2]) -> bool,
) -> (Vec<([i64; 2], Real)>, bool) {
    let (i0, a) = split(u[0]);
    let (j0, b) = split(u[1]);
    if a == 0.0 && b == 0.0 {
        let n = [i0, j0];
        return (if avail(n) { vec![(n, 1.0)] } else { Vec::new() }, false);
    }
    let lin = |f: Real| [1.0 - f, f];
    let trig = |f: Real| {
        let s = (PI * phi).sin();
        [(PI * phi * (1.0 - f)).sin() / s, (PI * phi * f).sin() / s]
    };
    let corners = |wx: [Real; 2], wy: [Real; 2], normalise: bool| {
        let mut out = Vec::with_capacity(4);
        for (ey, wy) in wy.iter().enumerate() {
            for (ex, wx) in wx.iter().enumerate() {
                let n = [i0 + ex as i64, j0 + ey as i64];
                let w = wx * wy;
                if w != 0.0 && avail(n) {
                    out.push((n, w));
                }
            }
        }
        if normalise {
            let s: Real = out.iter().map(|(_, w)| w.abs()).sum();
            if s > 0.0 {
                out.iter_mut().for_each(|(_, w)| *w /= s);
            }
        }
        out
    };
    match (method, table) {
        (Method::Trig, _) => (corners(trig(a), trig(b), false), false),
        (Method::Accurate, Some(t)) => match accurate(t, u, &avail) {
            Some(w) => (w, false),
            None => (corners(lin(a), lin(b), true), true),
        },
        _ => (corners(lin(a), lin(b), true), false),
    }
}

/// Projection of b at lattice coordinates u onto the overlapping available nodes.
fn accurate(
    t: &OverlapTable,
    u: [Real; 2],
    avail: &impl Fn([i64; 2]) -> bool,
) -> Option<Vec<([i64; 2], Real)>> {
    let r = 1.0 / t.phi;
    let range = |x: Real| ((x - r + SNAP).floor() as i64 + 1)..=((x + r - SNAP).ceil() as i64 - 1);
    let (rx, ry) = (range(u[0]), range(u[1]));
    let sx: Vec<Real> = rx.clone().map(|n| (n as Real - u[0]) * t.phi).collect();
    let sy: Vec<Real> = ry.clone().map(|n| (n as Real - u[1]) * t.phi).collect();
    let rhs_grid = t.grid(&sx, &sy);
    let mut nodes = Vec::new();
    let mut rhs = Vec::new();
    for (jy, j) in ry.enumerate() {
        for (ix, i) in rx.clone().enumerate() {
            if avail([i, j]) {
                nodes.push([i, j]);
                rhs.push(rhs_grid[jy * sx.len() + ix]);
            }
        }
    }
    let n = nodes.len();
    if n == 0 {
        return Some(Vec::new());
    }
    // Cholesky of the local Gram matrix.
    let mut l = vec![0.0; n * n];
    for p in 0..n {
        for q in 0..=p {
            let g = t.lattice([nodes[p][0] - nodes[q][0], nodes[p][1] - nodes[q][1]]);
            let mut s = g;
            for m in 0..q {
                s -= l[p * n + m] * l[q * n + m];
            }
            if p == q {
                if s.is_nan() || s <= 1e-14 {
                    return None;
                }
                l[p * n + p] = s.sqrt();
            } else {
                l[p * n + q] = s / l[q * n + q];
            }
        }
    }
    let mut y = rhs;
    for p in 0..n {
        let mut s = y[p];
        for m in 0..p {
            s -= l[p * n + m] * y[m];
        }
        y[p] = s / l[p * n + p];
    }
    for p in (0..n).rev() {
        let mut s = y[p];
        for m in p + 1..n {
            s -= l[m * n + p] * y[m];
        }
        y[p] = s / l[p * n + p];
    }
    Some(nodes.into_iter().zip(y).collect())
}

/// Where one basis' coefficient goes: (flat index, weight) list, moved, fell back.
type Target = (Vec<(usize, Real)>, bool, bool);

/// Moves coefficients on a lattice with one of the [`Method`]s.
#[derive(Clone, Debug)]
pub struct Transporter {
    method: Method,
    /// One table per lattice template (only for [`Method::Accurate`]).
    tables: Vec<OverlapTable>,
}

impl Transporter {
    pub fn new(lattice: &Lattice, method: Method) -> Transporter {
        let tables = if method == Method::Accurate {
            lattice
                .templates()
                .iter()
                .map(|t| OverlapTable::new(t.basis(), lattice.tiling()))
                .collect()
        } else {
            Vec::new()
        };
        Transporter { method, tables }
    }
    pub fn method(&self) -> Method {
        self.method
    }

    /// Eq. 3.21: displacement Δt Σ_j ũ_j t_ij of every basis.
    pub fn displacements(
        inter: &Interactions,
        coeffs: &[Real],
        dt: Real,
    ) -> Result<Vec<[Real; 2]>, TransportError> {
        if coeffs.len() != inter.rows.len() {
            return Err(TransportError::Length {
                what: "coefficients",
                want: inter.rows.len(),
                got: coeffs.len(),
            });
        }
        Ok(inter
            .rows
            .par_iter()
            .map(|row| {
                let mut d = [0.0, 0.0];
                for e in row {
                    d[0] += coeffs[e.j] * e.c.t[0];
                    d[1] += coeffs[e.j] * e.c.t[1];
                }
                [d[0] * dt, d[1] * dt]
            })
            .collect())
    }

    /// Move basis i by `disp[i]` and redistribute its coefficient (weights computed in
    /// parallel, scattered in basis order, so the result is thread-count independent).
    pub fn move_coefficients(
        &self,
        lattice: &Lattice,
        coeffs: &[Real],
        disp: &[[Real; 2]],
    ) -> Result<(Vec<Real>, MoveReport), TransportError> {
        self.move_coefficients_active(lattice, coeffs, disp, None)
    }

    /// [`Transporter::move_coefficients`] onto active bases only (`active[i]`; all when
    /// `None`): a moved coefficient is redistributed over the active nodes among its
    /// targets (L¹-normalised for the linear weights), exactly as over the nodes that
    /// exist at a domain wall.
    pub fn move_coefficients_active(
        &self,
        lattice: &Lattice,
        coeffs: &[Real],
        disp: &[[Real; 2]],
        active: Option<&[bool]>,
    ) -> Result<(Vec<Real>, MoveReport), TransportError> {
        let n = lattice.len();
        for (what, got) in [
            ("coefficients", coeffs.len()),
            ("displacements", disp.len()),
            ("active flags", active.map_or(n, |a| a.len())),
        ] {
            if got != n {
                return Err(TransportError::Length { what, want: n, got });
            }
        }
        if let Some(i) = disp
            .iter()
            .position(|d| !(d[0].is_finite() && d[1].is_finite()))
        {
            return Err(TransportError::NonFinite {
                basis: i,
                d: disp[i],
            });
        }
        let phi = lattice.tiling().phi();
        let targets: Vec<Option<Target>> = (0..n)
            .into_par_iter()
            .map(|i| {
                if coeffs[i] == 0.0 {
                    return None;
                }
                let (l, idx) = lattice.locate(i);
                let layer = &lattice.layers()[l];
                let u = [
                    idx[0] as Real + disp[i][0] / layer.spacing[0],
                    idx[1] as Real + disp[i][1] / layer.spacing[1],
                ];
                let moved = split(u[0]).1 != 0.0
                    || split(u[1]).1 != 0.0
                    || split(u[0]).0 != idx[0]
                    || split(u[1]).0 != idx[1];
                let table = self.tables.get(layer.template);
                let avail = |q| layer.flat(q).is_some_and(|f| active.is_none_or(|a| a[f]));
                let (w, fb) = shift_weights(self.method, table, phi, u, avail);
                let w = w
                    .into_iter()
                    .filter_map(|(q, w)| layer.flat(q).map(|f| (f, w)))
                    .collect();
                Some((w, moved, fb))
            })
            .collect();
        let mut out = vec![0.0; n];
        let mut rep = MoveReport::default();
        for (i, t) in targets.into_iter().enumerate() {
            let Some((w, moved, fb)) = t else { continue };
            rep.moved += moved as usize;
            rep.fallback += fb as usize;
            if w.is_empty() {
                rep.lost += coeffs[i].abs();
            }
            for (f, w) in w {
                out[f] += coeffs[i] * w;
            }
        }
        Ok((out, rep))
    }

    /// One transport step: Eq. 3.21 displacements from the current coefficients, then
    /// the move.
    pub fn step(
        &self,
        lattice: &Lattice,
        inter: &Interactions,
        coeffs: &[Real],
        dt: Real,
    ) -> Result<(Vec<Real>, MoveReport), TransportError> {
        let d = Self::displacements(inter, coeffs, dt)?;
        self.move_coefficients(lattice, coeffs, &d)
    }
}

/// How well a method represents one unit basis shifted by `shift` lattice spacings, on an
/// unbounded lattice of the same layer, measured with closed-form overlaps.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ShiftQuality {
    /// ‖b_shift − Σ w_n b_n‖ / ‖b_shift‖.
    pub rel_l2: Real,
    /// ‖Σ w_n b_n‖² / ‖b_shift‖².
    pub energy: Real,
    /// Σ w_n (the L¹ quantity the linear weights preserve).
    pub coeff_sum: Real,
    /// Number of lattice bases used.
    pub nodes: usize,
}

/// Measure [`ShiftQuality`] of `method` for `basis` on `tiling`.
pub fn shift_quality(
    basis: &Basis2,
    tiling: Tiling,
    shift: [Real; 2],
    method: Method,
) -> ShiftQuality {
    let t = OverlapTable::new(basis, tiling);
    let (w, _) = shift_weights(method, Some(&t), tiling.phi(), shift, |_| true);
    let phi = tiling.phi();
    let norm2 = t.at([0.0, 0.0]);
    let mut cross = 0.0;
    let mut energy = 0.0;
    for &(n, wn) in &w {
        cross += wn
            * t.at([
                (n[0] as Real - shift[0]) * phi,
                (n[1] as Real - shift[1]) * phi,
            ]);
        for &(m, wm) in &w {
            energy += wn * wm * t.lattice([n[0] - m[0], n[1] - m[1]]);
        }
    }
    let err2 = (norm2 - 2.0 * cross + energy).max(0.0);
    ShiftQuality {
        rel_l2: (err2 / norm2).sqrt(),
        energy: energy / norm2,
        coeff_sum: w.iter().map(|(_, w)| w).sum(),
        nodes: w.len(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::smoke::model::interactions_2d::fixture;

    #[test]
    fn smoke_transport_round_trip_restores_coefficient_exactly() {
        let (lat, _, inter) = fixture();
        let tr = Transporter::new(lat, Method::Linear);
        let l1 = &lat.layers()[1];
        let start = [l1.lo[0] + 2, l1.lo[1] + 2];
        let s = l1.flat(start).unwrap();
        let mut worst: Real = 0.0;
        // Dyadic shifts (exact arithmetic) and arbitrary ones, across several cells.
        let shifts = [
            [3.375, 2.625],
            [0.5, 0.0],
            [4.123456789, 1.987654321],
            [0.3, 0.7],
        ];
        for (n, d) in shifts.iter().enumerate() {
            let mut c = vec![0.0; lat.len()];
            c[s] = 1.25;
            let mut disp = vec![[0.0, 0.0]; lat.len()];
            disp[s] = [d[0] * l1.spacing[0], d[1] * l1.spacing[1]];
            let (moved, rep) = tr.move_coefficients(lat, &c, &disp).unwrap();
            assert_eq!(rep.moved, 1);
            let nz: Vec<usize> = (0..lat.len()).filter(|&i| moved[i] != 0.0).collect();
            assert_eq!(nz.len(), if d[1] == 0.0 { 2 } else { 4 });
            // Every corner moves back to the start node.
            let mut back = vec![[0.0, 0.0]; lat.len()];
            for &i in &nz {
                let (_, idx) = lat.locate(i);
                back[i] = [
                    (start[0] - idx[0]) as Real * l1.spacing[0],
                    (start[1] - idx[1]) as Real * l1.spacing[1],
                ];
            }
            let (home, _) = tr.move_coefficients(lat, &moved, &back).unwrap();
            let rest: Real = home
                .iter()
                .enumerate()
                .filter(|&(i, _)| i != s)
                .map(|(_, v)| v.abs())
                .sum();
            assert_eq!(rest, 0.0);
            if n < 2 {
                assert_eq!(home[s], 1.25, "dyadic shift {d:?}");
            }
            worst = worst.max((home[s] - 1.25).abs());
            // Trig weights inflate the coefficient on the same round trip.
            let trig = Transporter::new(lat, Method::Trig);
            let (m2, _) = trig.move_coefficients(lat, &c, &disp).unwrap();
            let (h2, _) = trig.move_coefficients(lat, &m2, &back).unwrap();
            if n == 2 {
                eprintln!(
                    "round trip {d:?}: linear {:.17}, trig {:.6}",
                    home[s], h2[s]
                );
            }
            assert!(h2[s] > 1.25 * 1.01);
        }
        assert!(worst <= 4.0 * Real::EPSILON, "round trip error {worst:e}");
        // Eq. 3.21 displacements: zero coefficients do not move; a unit basis moves its
        // neighbours and not itself (t_ii = 0 because ψ vanishes on ∂S).
        let mut c = vec![0.0; lat.len()];
        c[s] = 1.0;
        let d = Transporter::displacements(inter, &c, 0.1).unwrap();
        assert!(d[s][0].abs() < 1e-12 && d[s][1].abs() < 1e-12, "{:?}", d[s]);
        assert!(d.iter().any(|v| v[0].abs() > 1e-4));
        // Non-finite displacements are errors.
        let mut bad = vec![[0.0, 0.0]; lat.len()];
        bad[3] = [Real::NAN, 0.0];
        assert!(tr.move_coefficients(lat, &c, &bad).is_err());
    }

    #[test]
    fn smoke_transport_shift_quality_four_neighbour_vs_accurate() {
        let b = Basis2::derive([1, 1]).unwrap();
        let t = OverlapTable::new(&b, Tiling::Quarter);
        for s in [[0.25, 0.0], [0.3, 0.55], [0.75, 0.75]] {
            let want = b.overlap_closed_form(s);
            assert!(
                (t.at(s) - want).abs() < 1e-13,
                "{s:?}: {} vs {want}",
                t.at(s)
            );
        }
        let half = shift_quality(&b, Tiling::Quarter, [0.5, 0.0], Method::Linear);
        let centre = shift_quality(&b, Tiling::Quarter, [0.5, 0.5], Method::Linear);
        let acc = shift_quality(&b, Tiling::Quarter, [0.5, 0.0], Method::Accurate);
        let acc_c = shift_quality(&b, Tiling::Quarter, [0.5, 0.5], Method::Accurate);
        eprintln!("half-spacing x: linear {half:?}\n accurate {acc:?}");
        eprintln!("cell centre: linear {centre:?}\n accurate {acc_c:?}");
        // Computed independently: 0.628 (linear, (0.5, 0)) and 0.769 (cell centre).
        assert!((half.rel_l2 - 0.628).abs() < 1e-3, "{}", half.rel_l2);
        assert!((centre.rel_l2 - 0.769).abs() < 1e-3, "{}", centre.rel_l2);
        assert_eq!(half.coeff_sum, 1.0);
        // The projection is optimal over the same-layer span, so it beats the 4 corners,
        // but the φ = 1/4 lattice cannot shift the 3rd and 5th harmonics (≈ 48 % of ‖h‖²):
        // measured 0.546 and 0.645.
        assert!(acc.rel_l2 < 0.9 * half.rel_l2 && acc_c.rel_l2 < 0.9 * centre.rel_l2);
        assert!(acc.energy > half.energy && acc.energy <= 1.0 + 1e-12);
        let err2 = acc.rel_l2 * acc.rel_l2;
        assert!(
            (err2 + acc.energy - 1.0).abs() < 1e-9,
            "projection: error² + energy = 1"
        );
        // No move: every method returns the basis itself.
        for m in [Method::Linear, Method::Trig, Method::Accurate] {
            let q = shift_quality(&b, Tiling::Quarter, [0.0, 0.0], m);
            assert!(q.rel_l2 < 1e-7 && q.nodes == 1);
        }
        // On a lattice: the accurate move keeps a static field and is deterministic.
        let (lat, _, _) = fixture();
        let tr = Transporter::new(lat, Method::Accurate);
        let c: Vec<Real> = (0..lat.len()).map(|i| (i % 5) as Real - 2.0).collect();
        let zero = vec![[0.0, 0.0]; lat.len()];
        let (same, _) = tr.move_coefficients(lat, &c, &zero).unwrap();
        assert!(same == c);
        let disp: Vec<[Real; 2]> = (0..lat.len())
            .map(|i| [0.01 * (i % 3) as Real, -0.02])
            .collect();
        let run = |t: usize| {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(t)
                .build()
                .unwrap();
            pool.install(|| tr.move_coefficients(lat, &c, &disp).unwrap())
        };
        let (a, rep) = run(1);
        assert!(a == run(4).0);
        assert_eq!(rep.fallback, 0);
    }
}

//! The constraint system of the 2D basis templates, thesis §3.4.2–3.4.4: harmonic weights
//! w_a (a ∈ A = A*×A*, A* = {1, 3, 5}) of the eigenflows (Eq. 3.6) that satisfy the
//! normalisation w₁₁ = 1 (Eq. 3.8), the boundary constraints (Eqs. 3.9–3.11), and the three
//! same-frequency orthogonality constraints (Eq. 3.12; Eq. 3.13 is missing from the text),
//! solved for all 8 roots, keeping the real root of least ‖h^k‖ (§3.4.4).
//!
//! Where the text is wrong or incomplete, as applied here:
//! * Eq. 3.11 lists 12 rows, but for odd harmonics the (−1)^a rows repeat the others; the
//!   rows are built as printed and eliminated numerically (rank 5, plus Eq. 3.8: 6), leaving
//!   the free weights p = w₃₅, q = w₅₃, t = w₅₅.
//! * Eq. 3.13 is missing and written out here in closed form: the overlap integral is
//!   over the intersection of the two supports, both copies clamped — the unclamped
//!   periodic reading makes the constraints vacuous.
//! * The solver finds all 8 roots (Bezout bound; 8, 6 and 6 of them real for
//!   k = (1,1), (1,2), (1,4)) by total-degree homotopy
//!   ([`crate::smoke::basis::homotopy`]) instead of Mathematica's `NSolve`.
//! * Frequencies are k = (k_x, k_y) with the *first harmonic index multiplying k_x*; the
//!   Table 3.1 label "(n:1)" is the support aspect x:y, i.e. k = (1, n), the reverse of
//!   §3.4.5's (k_x:k_y) (see [`crate::smoke::basis::analytic::Ratio`]).

use crate::math::Real;
use crate::smoke::basis::homotopy::{self, HomotopyError, QuadPoly, C64};
use std::f64::consts::PI;

/// The harmonic multipliers A* (§3.4.4): A = A* × A*, 9 weights.
pub const HARMONICS: [u32; 3] = [1, 3, 5];

/// Index of w_(A*[i], A*[j]) in the flattened (row-major, rows a_x) weight vector.
pub const fn widx(i: usize, j: usize) -> usize {
    3 * i + j
}

/// The free weights after the linear constraints: p = w₃₅, q = w₅₃, t = w₅₅.
pub const FREE: [usize; 3] = [widx(1, 2), widx(2, 1), widx(2, 2)];

/// Why the constraints could not be solved.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum ConstraintError {
    #[error("frequency must be positive integers, got ({0}, {1})")]
    BadFrequency(u32, u32),
    #[error("the linear constraints (Eqs. 3.8, 3.11) {0}")]
    Linear(String),
    #[error("orthogonality constraints (Eq. 3.12): {0}")]
    Homotopy(#[from] HomotopyError),
    #[error("no real solution of the basis constraints for k = ({0}, {1})")]
    NoRealSolution(u32, u32),
}

/// The 12 rows of Eq. 3.11 as printed (coefficients of the 9 weights), from the boundary
/// values Eq. 3.9: for every a_y, Σ_{a_x} w a_x = 0 and Σ_{a_x} w (−1)^{a_x} a_x = 0; for
/// every a_x, Σ_{a_y} w a_y = 0 and Σ_{a_y} w (−1)^{a_y} a_y = 0.
pub fn boundary_rows() -> Vec<[Real; 9]> {
    let sign = |a: u32| if a.is_multiple_of(2) { 1.0 } else { -1.0 };
    let mut rows = Vec::with_capacity(12);
    for j in 0..3 {
        for alt in [false, true] {
            let mut r = [0.0; 9];
            for (i, &ax) in HARMONICS.iter().enumerate() {
                r[widx(i, j)] = ax as Real * if alt { sign(ax) } else { 1.0 };
            }
            rows.push(r);
        }
    }
    for i in 0..3 {
        for alt in [false, true] {
            let mut r = [0.0; 9];
            for (j, &ay) in HARMONICS.iter().enumerate() {
                r[widx(i, j)] = ay as Real * if alt { sign(ay) } else { 1.0 };
            }
            rows.push(r);
        }
    }
    rows
}

/// Numerical rank of a set of rows (Gaussian elimination, relative tolerance 1e-12).
pub fn rank(rows: &[Vec<Real>]) -> usize {
    let mut m: Vec<Vec<Real>> = rows.to_vec();
    let cols = m.first().map_or(0, |r| r.len());
    let scale = m
        .iter()
        .flatten()
        .map(|v| v.abs())
        .fold(0.0, Real::max)
        .max(Real::MIN_POSITIVE);
    let mut r = 0;
    for c in 0..cols {
        let Some(p) = (r..m.len()).max_by(|&a, &b| m[a][c].abs().total_cmp(&m[b][c].abs())) else {
            break;
        };
        if m[p][c].abs() <= 1e-12 * scale {
            continue;
        }
        m.swap(r, p);
        for i in r + 1..m.len() {
            let f = m[i][c] / m[r][c];
            for j in c..cols {
                let v = m[r][j];
                m[i][j] -= f * v;
            }
        }
        r += 1;
        if r == m.len() {
            break;
        }
    }
    r
}

/// The solution set of the linear constraints: w = w0 + N z, z = (w₃₅, w₅₃, w₅₅).
#[derive(Clone, Debug, PartialEq)]
pub struct Affine {
    pub w0: [Real; 9],
    pub n: [[Real; 3]; 9],
}

impl Affine {
    pub fn weights(&self, z: [Real; 3]) -> [Real; 9] {
        std::array::from_fn(|i| self.w0[i] + (0..3).map(|j| self.n[i][j] * z[j]).sum::<Real>())
    }
    pub fn weights_c(&self, z: [C64; 3]) -> [C64; 9] {
        std::array::from_fn(|i| {
            (0..3).fold(C64::from(self.w0[i]), |s, j| s + z[j].scale(self.n[i][j]))
        })
    }
}

/// Eliminate Eqs. 3.8 (w₁₁ = 1) and 3.11 for the six dependent weights in terms of
/// [`FREE`]. The 13 rows are consistent and of rank 6; anything else is an error.
pub fn linear_parametrisation() -> Result<Affine, ConstraintError> {
    let mut rows: Vec<([Real; 9], Real)> = boundary_rows().into_iter().map(|r| (r, 0.0)).collect();
    let mut norm = [0.0; 9];
    norm[widx(0, 0)] = 1.0;
    rows.push((norm, 1.0));
    let dep: Vec<usize> = (0..9).filter(|i| !FREE.contains(i)).collect();
    // Augmented rows: dependent coefficients | rhs constant | −(free coefficients).
    let mut m: Vec<Vec<Real>> = rows
        .iter()
        .map(|(r, rhs)| {
            let mut v: Vec<Real> = dep.iter().map(|&d| r[d]).collect();
            v.push(*rhs);
            v.extend(FREE.iter().map(|&f| -r[f]));
            v
        })
        .collect();
    let nd = dep.len();
    let width = nd + 4;
    for c in 0..nd {
        let p = (c..m.len())
            .max_by(|&a, &b| m[a][c].abs().total_cmp(&m[b][c].abs()))
            .unwrap_or(c);
        if m[p][c].abs() < 1e-12 {
            return Err(ConstraintError::Linear(format!(
                "leave weight {} undetermined (rank < 6)",
                dep[c]
            )));
        }
        m.swap(c, p);
        let piv = m[c][c];
        for v in m[c].iter_mut() {
            *v /= piv;
        }
        for i in 0..m.len() {
            if i != c {
                let f = m[i][c];
                if f != 0.0 {
                    for j in 0..width {
                        let v = m[c][j];
                        m[i][j] -= f * v;
                    }
                }
            }
        }
    }
    if let Some(bad) = m[nd..]
        .iter()
        .map(|r| r.iter().map(|v| v.abs()).fold(0.0, Real::max))
        .find(|&v| v > 1e-12)
    {
        return Err(ConstraintError::Linear(format!(
            "are inconsistent (residual row of size {bad:e})"
        )));
    }
    let mut w0 = [0.0; 9];
    let mut n = [[0.0; 3]; 9];
    for (c, &d) in dep.iter().enumerate() {
        w0[d] = m[c][nd];
        for j in 0..3 {
            n[d][j] = m[c][nd + 1 + j];
        }
    }
    for (j, &f) in FREE.iter().enumerate() {
        n[f][j] = 1.0;
    }
    Ok(Affine { w0, n })
}

/// ∫ cos(mπu + c) du over [lo, hi].
fn int_cos(m: i64, c: Real, lo: Real, hi: Real) -> Real {
    if m == 0 {
        (hi - lo) * c.cos()
    } else {
        let w = m as Real * PI;
        ((w * hi + c).sin() - (w * lo + c).sin()) / w
    }
}

/// The support intersection [max(0, s), min(1, 1 + s)] of [0, 1] and [s, 1 + s].
fn window(s: Real) -> Option<(Real, Real)> {
    let (lo, hi) = (s.max(0.0), (1.0 + s).min(1.0));
    (hi > lo).then_some((lo, hi))
}

/// I_S(a, b, s) = ∫ sin(aπu) sin(bπ(u − s)) du over the intersection of [0, 1] and
/// [s, 1 + s], for any shift s in support units.
pub fn i_sin(a: u32, b: u32, s: Real) -> Real {
    let Some((lo, hi)) = window(s) else {
        return 0.0;
    };
    let (a, b) = (a as i64, b as i64);
    let c = b as Real * PI * s;
    0.5 * (int_cos(a - b, c, lo, hi) - int_cos(a + b, -c, lo, hi))
}

/// I_C(a, b, s) = ∫ cos(aπu) cos(bπ(u − s)) du over the same intersection.
pub fn i_cos(a: u32, b: u32, s: Real) -> Real {
    let Some((lo, hi)) = window(s) else {
        return 0.0;
    };
    let (a, b) = (a as i64, b as i64);
    let c = b as Real * PI * s;
    0.5 * (int_cos(a - b, c, lo, hi) + int_cos(a + b, -c, lo, hi))
}

/// The symmetric 9 × 9 matrix Q with O_s(w) = wᵀ Q w =
/// ∫ h^k(x, y) · h^k(x − s_x/k_x, y − s_y/k_y) over the support intersection, for a
/// shift `s` in units of the support size (the missing Eq. 3.13).
pub fn overlap_form(k: [u32; 2], s: [Real; 2]) -> [[Real; 9]; 9] {
    let (kx, ky) = (k[0] as Real, k[1] as Real);
    let mut q = [[0.0; 9]; 9];
    for (ia, &ax) in HARMONICS.iter().enumerate() {
        for (ja, &ay) in HARMONICS.iter().enumerate() {
            for (ib, &bx) in HARMONICS.iter().enumerate() {
                for (jb, &by) in HARMONICS.iter().enumerate() {
                    let xcomp =
                        (ay * by) as Real * ky * ky * i_sin(ax, bx, s[0]) * i_cos(ay, by, s[1]);
                    let ycomp =
                        (ax * bx) as Real * kx * kx * i_cos(ax, bx, s[0]) * i_sin(ay, by, s[1]);
                    q[widx(ia, ja)][widx(ib, jb)] = (xcomp + ycomp) / (kx * ky);
                }
            }
        }
    }
    for i in 0..9 {
        for j in 0..i {
            let m = 0.5 * (q[i][j] + q[j][i]);
            q[i][j] = m;
            q[j][i] = m;
        }
    }
    q
}

/// wᵀ Q w.
pub fn quad_form(q: &[[Real; 9]; 9], w: &[Real; 9]) -> Real {
    (0..9)
        .map(|i| w[i] * (0..9).map(|j| q[i][j] * w[j]).sum::<Real>())
        .sum()
}

/// ‖h^k‖² = Σ_a w_a² [(a_x k_x)² + (a_y k_y)²] / (4 k_x k_y): the eigenflows are mutually
/// orthogonal on D^k.
pub fn norm_h_sq(k: [u32; 2], w: &[Real; 9]) -> Real {
    let (kx, ky) = (k[0] as Real, k[1] as Real);
    let mut s = 0.0;
    for (i, &ax) in HARMONICS.iter().enumerate() {
        for (j, &ay) in HARMONICS.iter().enumerate() {
            let (kxx, kyy) = (ax as Real * kx, ay as Real * ky);
            s += w[widx(i, j)].powi(2) * (kxx * kxx + kyy * kyy);
        }
    }
    s / (4.0 * kx * ky)
}

/// The three shifts of Eq. 3.12 in support units, in the order y, diagonal, x.
pub const ORTHO_SHIFTS: [[Real; 2]; 3] = [[0.0, 0.5], [0.5, 0.5], [0.5, 0.0]];

/// The orthogonality constraints (Eq. 3.12) in the free weights (p, q, t), scaled to
/// P_s = π^n (k_x/k_y) O_s (n = 1 for a single-axis shift, 2 for the diagonal), which has
/// rational coefficients. Order: y, diagonal, x.
pub fn reduced_system(k: [u32; 2], lin: &Affine) -> [QuadPoly; 3] {
    std::array::from_fn(|e| {
        let s = ORTHO_SHIFTS[e];
        let nshift = s.iter().filter(|v| **v != 0.0).count() as i32;
        let scale = PI.powi(nshift) * k[0] as Real / k[1] as Real;
        let q = overlap_form(k, s);
        // (w0 + N z)ᵀ Q (w0 + N z) = zᵀ (NᵀQN) z + 2 (w0ᵀQN) z + w0ᵀQw0.
        let qn: Vec<[Real; 3]> = (0..9)
            .map(|i| std::array::from_fn(|c| (0..9).map(|j| q[i][j] * lin.n[j][c]).sum()))
            .collect();
        let qq: Vec<Vec<Real>> = (0..3)
            .map(|a| {
                (0..3)
                    .map(|b| scale * (0..9).map(|i| lin.n[i][a] * qn[i][b]).sum::<Real>())
                    .collect()
            })
            .collect();
        let l: Vec<Real> = (0..3)
            .map(|c| scale * 2.0 * (0..9).map(|i| lin.w0[i] * qn[i][c]).sum::<Real>())
            .collect();
        QuadPoly {
            q: qq,
            l,
            c: scale * quad_form(&q, &lin.w0),
        }
    })
}

/// One root of the constraint system.
#[derive(Clone, Debug, PartialEq)]
pub struct Solution {
    /// (w₃₅, w₅₃, w₅₅).
    pub free: [C64; 3],
    /// All nine weights (complex for a non-real root).
    pub weights_c: [C64; 9],
    /// For a real root: its weights (Newton-polished) and ‖h^k‖.
    pub real: Option<([Real; 9], Real)>,
    /// max |P_s| over the three scaled constraints at the root.
    pub residual: Real,
}

/// All 8 roots of the basis constraints for frequency k: real roots first, by increasing
/// ‖h^k‖, then the complex ones.
pub fn solve(k: [u32; 2]) -> Result<Vec<Solution>, ConstraintError> {
    if k[0] == 0 || k[1] == 0 {
        return Err(ConstraintError::BadFrequency(k[0], k[1]));
    }
    let lin = linear_parametrisation()?;
    let sys = reduced_system(k, &lin);
    let roots = homotopy::solve_all(&sys)?;
    let mut sols: Vec<Solution> = roots
        .iter()
        .map(|z| {
            let free = [z[0], z[1], z[2]];
            let zmax = z.iter().map(|v| v.norm()).fold(0.0, Real::max);
            let imag = z.iter().map(|v| v.im.abs()).fold(0.0, Real::max);
            let real = (imag <= 1e-8 * (1.0 + zmax))
                .then(|| homotopy::newton_real(&sys, &[z[0].re, z[1].re, z[2].re], 8))
                .flatten()
                .map(|zr| {
                    let w = lin.weights([zr[0], zr[1], zr[2]]);
                    (w, norm_h_sq(k, &w).sqrt())
                });
            let (free, weights_c) = match &real {
                Some((w, _)) => {
                    let f = FREE.map(|i| C64::from(w[i]));
                    (f, w.map(C64::from))
                }
                None => (free, lin.weights_c(free)),
            };
            let residual = sys
                .iter()
                .map(|p| p.eval_c(&free).norm())
                .fold(0.0, Real::max);
            Solution {
                free,
                weights_c,
                real,
                residual,
            }
        })
        .collect();
    sols.sort_by(|a, b| match (&a.real, &b.real) {
        (Some((_, na)), Some((_, nb))) => na.total_cmp(nb),
        (Some(_), None) => std::cmp::Ordering::Less,
        (None, Some(_)) => std::cmp::Ordering::Greater,
        (None, None) => {
            let key = |s: &Solution| (s.free[0].re, s.free[0].im);
            key(a)
                .0
                .total_cmp(&key(b).0)
                .then(key(a).1.total_cmp(&key(b).1))
        }
    });
    Ok(sols)
}

/// The real root of least ‖h^k‖ (§3.4.4): its weights and ‖h^k‖.
pub fn min_norm_real(k: [u32; 2], sols: &[Solution]) -> Result<([Real; 9], Real), ConstraintError> {
    sols.iter()
        .filter_map(|s| s.real)
        .min_by(|a, b| a.1.total_cmp(&b.1))
        .ok_or(ConstraintError::NoRealSolution(k[0], k[1]))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::smoke::basis::tabulated::gauss_legendre;

    fn quad1(f: impl Fn(Real) -> Real, lo: Real, hi: Real) -> Real {
        let g = gauss_legendre(40);
        let (m, r) = (0.5 * (lo + hi), 0.5 * (hi - lo));
        g.iter().map(|(x, w)| w * f(m + r * x)).sum::<Real>() * r
    }

    #[test]
    fn eq_3_11_has_rank_5_and_leaves_three_free_weights() {
        let rows: Vec<Vec<Real>> = boundary_rows().iter().map(|r| r.to_vec()).collect();
        assert_eq!(rows.len(), 12);
        assert_eq!(rank(&rows), 5);
        let mut with_norm = rows.clone();
        let mut n = vec![0.0; 9];
        n[0] = 1.0;
        with_norm.push(n);
        assert_eq!(rank(&with_norm), 6);
    }

    #[test]
    fn parametrisation_matches_the_closed_form() {
        // Eqs. 3.8 and 3.11 solved for the other weights in closed form:
        // w33 = (1 − 15p − 15q − 25t)/9, w13 = −(3 w33 + 5q), w15 = −(3p + 5t),
        // w31 = −(3 w33 + 5p), w51 = −(3q + 5t), w11 = 1.
        let lin = linear_parametrisation().unwrap();
        for z in [[0.1, -0.2, 0.3], [1.5, 0.25, -2.0], [0.0, 0.0, 0.0]] {
            let [p, q, t] = z;
            let w = lin.weights(z);
            let w33 = (1.0 - 15.0 * p - 15.0 * q - 25.0 * t) / 9.0;
            let want = [
                1.0,
                -(3.0 * w33 + 5.0 * q),
                -(3.0 * p + 5.0 * t),
                -(3.0 * w33 + 5.0 * p),
                w33,
                p,
                -(3.0 * q + 5.0 * t),
                q,
                t,
            ];
            for i in 0..9 {
                assert!(
                    (w[i] - want[i]).abs() < 1e-14,
                    "w[{i}] {} vs {}",
                    w[i],
                    want[i]
                );
            }
            for r in boundary_rows() {
                let s: Real = (0..9).map(|i| r[i] * w[i]).sum();
                assert!(s.abs() < 1e-13);
            }
        }
    }

    #[test]
    fn one_d_integrals_match_the_exact_table_and_quadrature() {
        // Exact π I_S(·,·,½) and π I_C(·,·,½), rows a, columns b ∈ (1, 3, 5).
        let ps = [
            [0.5, 0.5, 1.0 / 6.0],
            [0.5, -1.0 / 6.0, -0.5],
            [1.0 / 6.0, -0.5, 0.1],
        ];
        let pc = [
            [-0.5, 0.5, -1.0 / 6.0],
            [0.5, 1.0 / 6.0, -0.5],
            [-1.0 / 6.0, -0.5, -0.1],
        ];
        for (i, &a) in HARMONICS.iter().enumerate() {
            for (j, &b) in HARMONICS.iter().enumerate() {
                assert!((PI * i_sin(a, b, 0.5) - ps[i][j]).abs() < 1e-14);
                assert!((PI * i_cos(a, b, 0.5) - pc[i][j]).abs() < 1e-14);
                let d = if a == b { 0.5 } else { 0.0 };
                assert!((i_sin(a, b, 0.0) - d).abs() < 1e-14);
                assert!((i_cos(a, b, 0.0) - d).abs() < 1e-14);
                for s in [-0.75, -0.3, 0.25, 0.6] {
                    let (lo, hi) = (Real::max(0.0, s), Real::min(1.0, 1.0 + s));
                    let (fa, fb) = (a as Real * PI, b as Real * PI);
                    let qs = quad1(|u| (fa * u).sin() * (fb * (u - s)).sin(), lo, hi);
                    let qc = quad1(|u| (fa * u).cos() * (fb * (u - s)).cos(), lo, hi);
                    assert!((i_sin(a, b, s) - qs).abs() < 1e-13);
                    assert!((i_cos(a, b, s) - qc).abs() < 1e-13);
                }
                assert_eq!(i_sin(a, b, 1.0), 0.0);
                assert_eq!(i_cos(a, b, -1.2), 0.0);
            }
        }
    }

    /// Coefficients [p², pq, pt, p, q², qt, q, t², t, 1] of a reduced polynomial.
    fn coeffs(p: &QuadPoly) -> [Real; 10] {
        let q = &p.q;
        [
            q[0][0],
            q[0][1] + q[1][0],
            q[0][2] + q[2][0],
            p.l[0],
            q[1][1],
            q[1][2] + q[2][1],
            p.l[1],
            q[2][2],
            p.l[2],
            p.c,
        ]
    }

    #[test]
    fn reduced_polynomials_match_exact_test_vectors() {
        // P_s = π^n (k_x/k_y) O_s derived independently (checked against brute-force
        // quadrature to 1e-14), order y, xy, x; coefficients of
        // p², pq, pt, p, q², qt, q, t², t, 1.
        #[rustfmt::skip]
        let want: [([u32; 2], [[Real; 10]; 3]); 3] = [
            ([1, 1], [
                [2176./15., -80./3., 3376./9., 32./9., 32./3., 80., 0., 13040./27., 80./27., -16./27.],
                [896./45., 0., 4352./27., -128./27., 896./45., 4352./27., -128./27., 40192./81., -1280./81., -32./81.],
                [32./3., -80./3., 80., 0., 2176./15., 3376./9., 32./9., 13040./27., 80./27., -16./27.],
            ]),
            ([1, 2], [
                [2044./15., -20./3., 3544./9., 8./9., -43./3., -110./3., 5./3., 9005./27., 95./27., -19./27.],
                [1424./45., 0., 5408./27., -32./27., -304./45., 32./27., -128./27., 25120./81., -800./81., -20./81.],
                [83./3., -80./3., 410./3., -5./3., 676./15., 676./9., 32./9., 7295./27., 5./27., -1./27.],
            ]),
            ([1, 4], [
                [2011./15., -5./3., 3586./9., 2./9., -247./12., -395./6., 25./12., 31985./108., 395./108., -79./108.],
                [1556./45., 0., 5672./27., -8./27., -604./45., -1048./27., -128./27., 21352./81., -680./81., -17./81.],
                [383./12., -80./3., 905./6., -25./12., 301./15., 1./9., 32./9., 23435./108., -55./108., 11./108.],
            ]),
        ];
        let lin = linear_parametrisation().unwrap();
        for (k, polys) in want {
            let sys = reduced_system(k, &lin);
            for (e, wp) in polys.iter().enumerate() {
                let got = coeffs(&sys[e]);
                for c in 0..10 {
                    assert!(
                        (got[c] - wp[c]).abs() < 1e-11 * (1.0 + wp[c].abs()),
                        "k {k:?} eq {e} coeff {c}: {} vs {}",
                        got[c],
                        wp[c]
                    );
                }
            }
        }
    }

    #[test]
    fn overlap_form_matches_brute_force_quadrature() {
        // O_s(w) for arbitrary w and shifts, against 2D Gauss–Legendre over the intersection
        // of the two clamped supports, with the eigenflows of Eq. 3.6 evaluated directly.
        let k = [1u32, 2];
        let w: [Real; 9] = [1.0, -0.3, 0.2, 0.15, -0.05, 0.4, -0.25, 0.1, 0.07];
        let h = |x: Real, y: Real| -> [Real; 2] {
            let (lx, ly) = (1.0 / k[0] as Real, 1.0 / k[1] as Real);
            if !(0.0..=lx).contains(&x) || !(0.0..=ly).contains(&y) {
                return [0.0, 0.0];
            }
            let mut v = [0.0, 0.0];
            for (i, &ax) in HARMONICS.iter().enumerate() {
                for (j, &ay) in HARMONICS.iter().enumerate() {
                    let (kx, ky) = ((ax * k[0]) as Real, (ay * k[1]) as Real);
                    let wv = w[widx(i, j)];
                    v[0] += wv * ky * (kx * PI * x).sin() * (ky * PI * y).cos();
                    v[1] -= wv * kx * (kx * PI * x).cos() * (ky * PI * y).sin();
                }
            }
            v
        };
        let g = gauss_legendre(40);
        for s in [
            [0.5, 0.0],
            [0.0, 0.5],
            [0.5, 0.5],
            [0.25, -0.75],
            [-0.3, 0.1],
        ] {
            let (dx, dy) = (s[0] / k[0] as Real, s[1] / k[1] as Real);
            let (x0, x1) = (
                dx.max(0.0),
                (1.0 / k[0] as Real + dx).min(1.0 / k[0] as Real),
            );
            let (y0, y1) = (
                dy.max(0.0),
                (1.0 / k[1] as Real + dy).min(1.0 / k[1] as Real),
            );
            let (mx, rx, my, ry) = (
                0.5 * (x0 + x1),
                0.5 * (x1 - x0),
                0.5 * (y0 + y1),
                0.5 * (y1 - y0),
            );
            let mut sum = 0.0;
            for (gx, wx) in &g {
                for (gy, wy) in &g {
                    let (x, y) = (mx + rx * gx, my + ry * gy);
                    let a = h(x, y);
                    let b = h(x - dx, y - dy);
                    sum += wx * wy * (a[0] * b[0] + a[1] * b[1]);
                }
            }
            sum *= rx * ry;
            let o = quad_form(&overlap_form(k, s), &w);
            assert!((o - sum).abs() < 1e-12, "shift {s:?}: {o} vs {sum}");
        }
        let n = quad_form(&overlap_form(k, [0.0, 0.0]), &w);
        assert!((n - norm_h_sq(k, &w)).abs() < 1e-13);
    }

    #[test]
    fn all_eight_roots_with_8_6_6_real_and_notes_norms() {
        // ‖h‖ of every real root and the number of real roots, from an independent exact
        // solve (Gröbner basis over ℚ, eigenvectors at 50 digits).
        let want: [([u32; 2], &[Real]); 3] = [
            (
                [1, 1],
                &[
                    0.978364483293,
                    1.183195960297,
                    1.253031211456,
                    1.253031211456,
                    1.542932958733,
                    1.542932958733,
                    2.136222265941,
                    2.470325653327,
                ],
            ),
            (
                [1, 2],
                &[
                    1.312169701884,
                    1.408051198778,
                    1.850321523044,
                    2.159736482637,
                    2.723229566159,
                    3.021584152348,
                ],
            ),
            (
                [1, 4],
                &[
                    1.779707142788,
                    1.929850062401,
                    2.655850995616,
                    3.062762587901,
                    4.662806690109,
                    5.453776675868,
                ],
            ),
        ];
        for (k, norms) in want {
            let sols = solve(k).unwrap();
            assert_eq!(sols.len(), 8, "Bezout bound");
            let real: Vec<Real> = sols.iter().filter_map(|s| s.real.map(|r| r.1)).collect();
            assert_eq!(real.len(), norms.len(), "k {k:?}: real roots");
            for (a, b) in real.iter().zip(norms.iter()) {
                assert!((a - b).abs() < 1e-11, "k {k:?}: ‖h‖ {a} vs {b}");
            }
            for s in &sols {
                assert!(s.residual < 1e-11, "residual {}", s.residual);
                assert!((s.weights_c[0].re - 1.0).abs() < 1e-14 && s.weights_c[0].im == 0.0);
            }
            // Complex roots come in a conjugate pair.
            let cplx: Vec<&Solution> = sols.iter().filter(|s| s.real.is_none()).collect();
            if cplx.len() == 2 {
                for i in 0..3 {
                    assert!((cplx[0].free[i].re - cplx[1].free[i].re).abs() < 1e-10);
                    assert!((cplx[0].free[i].im + cplx[1].free[i].im).abs() < 1e-10);
                }
            }
        }
    }

    #[test]
    fn complex_pair_matches_the_exact_solve() {
        // The exact solve's (2:1) complex pair: (w35, w53, w55) = (0.112043 ∓ 0.056125i,
        // −0.056133 ∓ 0.030465i, −0.021422 ± 0.039885i).
        let sols = solve([1, 2]).unwrap();
        let c = sols
            .iter()
            .find(|s| s.real.is_none() && s.free[0].im < 0.0)
            .unwrap();
        let want = [
            (0.112043, -0.056125),
            (-0.056133, -0.030465),
            (-0.021422, 0.039885),
        ];
        for i in 0..3 {
            assert!((c.free[i].re - want[i].0).abs() < 1e-6);
            assert!((c.free[i].im - want[i].1).abs() < 1e-6);
        }
    }

    #[test]
    fn bad_frequency_is_an_error() {
        assert_eq!(solve([0, 1]), Err(ConstraintError::BadFrequency(0, 1)));
    }
}

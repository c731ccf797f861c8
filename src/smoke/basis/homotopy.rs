//! All isolated roots of a square system of quadratics, by total-degree homotopy
//! continuation: the solver behind §3.4.4 ("three quadratic equations of three unknowns …
//! from Bezout's theorem there exist eight solutions"), which the thesis delegates to
//! Mathematica's `NSolve`.
//!
//! The start system G_i(z) = z_i² − 1 has the 2ⁿ roots {±1}ⁿ. Each is tracked along
//! H(z, t) = (1 − t)·γ·G(z) + t·F(z) from t = 0 to t = 1 (the "γ trick": a generic complex γ
//! keeps the paths apart and away from singularities), with an RK4 predictor, a Newton
//! corrector and step-size control, then polished by Newton on F. When F reaches the
//! Bezout bound (every root finite and regular, as for the basis constraints: 8 roots at
//! (1:1), (2:1) and (4:1)) the 2ⁿ endpoints are exactly its roots; the solver checks that
//! they are 2ⁿ distinct roots and retries with another γ otherwise.

use nalgebra::{Complex, ComplexField, DMatrix, DVector};

use crate::math::Real;

/// A complex number (num-complex's, as nalgebra re-exports it).
pub type C64 = Complex<Real>;

/// f(z) = Σ_ij q_ij z_i z_j + Σ_i l_i z_i + c, over n unknowns.
#[derive(Clone, Debug, PartialEq)]
pub struct QuadPoly {
    /// n × n, symmetric (only the symmetric part matters).
    pub q: Vec<Vec<Real>>,
    pub l: Vec<Real>,
    pub c: Real,
}

impl QuadPoly {
    pub fn n(&self) -> usize {
        self.l.len()
    }

    pub fn eval_c(&self, z: &[C64]) -> C64 {
        let n = self.n();
        let mut s = C64::from(self.c);
        for i in 0..n {
            let mut row = C64::from(self.l[i]);
            for j in 0..n {
                row += z[j].scale(self.q[i][j]);
            }
            s += z[i] * row;
        }
        s
    }

    pub fn eval(&self, z: &[Real]) -> Real {
        let n = self.n();
        let mut s = self.c;
        for i in 0..n {
            s += self.l[i] * z[i];
            for j in 0..n {
                s += self.q[i][j] * z[i] * z[j];
            }
        }
        s
    }

    /// ∂f/∂z_k = Σ_j (q_kj + q_jk) z_j + l_k.
    pub fn grad_c(&self, z: &[C64]) -> Vec<C64> {
        let n = self.n();
        (0..n)
            .map(|k| {
                let mut g = C64::from(self.l[k]);
                for j in 0..n {
                    g += z[j].scale(self.q[k][j] + self.q[j][k]);
                }
                g
            })
            .collect()
    }

    pub fn grad(&self, z: &[Real]) -> Vec<Real> {
        let n = self.n();
        (0..n)
            .map(|k| {
                let mut g = self.l[k];
                for j in 0..n {
                    g += (self.q[k][j] + self.q[j][k]) * z[j];
                }
                g
            })
            .collect()
    }
}

/// Why the root finder gave up.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum HomotopyError {
    #[error("the system is not square quadratic ({eqs} equations in {unknowns} unknowns)")]
    NotSquare { eqs: usize, unknowns: usize },
    #[error(
        "homotopy continuation found only {found} distinct roots of the expected {expected} \
         after {tries} tries"
    )]
    Incomplete {
        found: usize,
        expected: usize,
        tries: usize,
    },
}

/// Solve the complex n × n system A x = b by LU with partial pivoting (nalgebra: the pivot
/// is the entry of largest |re| + |im|); `None` if A is numerically singular, i.e. a pivot
/// has modulus ≤ 1e-14 · max |a_ij|.
pub fn solve_c(a: &[Vec<C64>], b: &[C64]) -> Option<Vec<C64>> {
    solve_lu(DMatrix::from_fn(b.len(), b.len(), |r, c| a[r][c]), b)
}

/// Real n × n solve (LU with partial pivoting); `None` if singular, as [`solve_c`].
pub fn solve_r(a: &[Vec<Real>], b: &[Real]) -> Option<Vec<Real>> {
    solve_lu(DMatrix::from_fn(b.len(), b.len(), |r, c| a[r][c]), b)
}

/// The LU solve behind [`solve_c`] and [`solve_r`].
fn solve_lu<T: ComplexField<RealField = Real> + Copy>(m: DMatrix<T>, b: &[T]) -> Option<Vec<T>> {
    let scale = m.iter().map(|v| v.modulus()).fold(0.0, Real::max);
    if scale.is_nan() || scale <= 0.0 || !scale.is_finite() {
        return None;
    }
    let lu = m.lu();
    if (0..b.len()).any(|k| lu.lu_internal()[(k, k)].modulus() <= 1e-14 * scale) {
        return None;
    }
    let x = lu.solve(&DVector::from_column_slice(b))?;
    x.iter()
        .all(|v| v.is_finite())
        .then(|| x.as_slice().to_vec())
}

fn norm_c(z: &[C64]) -> Real {
    z.iter().map(|v| v.norm_sqr()).sum::<Real>().sqrt()
}

fn dist_c(a: &[C64], b: &[C64]) -> Real {
    a.iter()
        .zip(b)
        .map(|(x, y)| (*x - *y).norm_sqr())
        .sum::<Real>()
        .sqrt()
}

struct Homotopy<'a> {
    f: &'a [QuadPoly],
    gamma: C64,
}

impl Homotopy<'_> {
    fn n(&self) -> usize {
        self.f.len()
    }
    /// H(z, t).
    fn h(&self, z: &[C64], t: Real) -> Vec<C64> {
        (0..self.n())
            .map(|i| {
                let g = z[i] * z[i] - C64::ONE;
                (self.gamma * g).scale(1.0 - t) + self.f[i].eval_c(z).scale(t)
            })
            .collect()
    }
    /// ∂H/∂z.
    fn hz(&self, z: &[C64], t: Real) -> Vec<Vec<C64>> {
        let n = self.n();
        (0..n)
            .map(|i| {
                let mut row: Vec<C64> = self.f[i].grad_c(z).iter().map(|g| g.scale(t)).collect();
                row[i] += (self.gamma * z[i].scale(2.0)).scale(1.0 - t);
                row
            })
            .collect()
    }
    /// dz/dt = −H_z⁻¹ H_t along the path, H_t = F − γG.
    fn velocity(&self, z: &[C64], t: Real) -> Option<Vec<C64>> {
        let ht: Vec<C64> = (0..self.n())
            .map(|i| self.f[i].eval_c(z) - self.gamma * (z[i] * z[i] - C64::ONE))
            .collect();
        let neg: Vec<C64> = ht.iter().map(|v| -*v).collect();
        solve_c(&self.hz(z, t), &neg)
    }
    /// Newton on H(·, t) from z: `Some` if it converges within `iters` steps.
    fn correct(&self, mut z: Vec<C64>, t: Real, iters: usize) -> Option<Vec<C64>> {
        let mut last = Real::INFINITY;
        for _ in 0..iters {
            let h = self.h(&z, t);
            let neg: Vec<C64> = h.iter().map(|v| -*v).collect();
            let dz = solve_c(&self.hz(&z, t), &neg)?;
            for (zi, d) in z.iter_mut().zip(&dz) {
                *zi += *d;
            }
            let step = norm_c(&dz);
            if step <= 1e-11 * (1.0 + norm_c(&z)) {
                return Some(z);
            }
            if step > 0.5 * last {
                return None; // not contracting: step too long
            }
            last = step;
        }
        None
    }

    fn track(&self, start: Vec<C64>, max_step: Real) -> Option<Vec<C64>> {
        let mut z = start;
        let mut t = 0.0;
        let mut h = max_step / 4.0;
        let mut good = 0;
        let mut steps = 0usize;
        while t < 1.0 {
            steps += 1;
            if steps > 200_000 || h < 1e-13 {
                return None;
            }
            let dt = h.min(1.0 - t);
            // RK4 predictor.
            let k1 = self.velocity(&z, t);
            let pred = k1.and_then(|k1| {
                let add = |a: &[C64], k: &[C64], s: Real| -> Vec<C64> {
                    a.iter().zip(k).map(|(x, v)| *x + v.scale(s)).collect()
                };
                let k2 = self.velocity(&add(&z, &k1, dt / 2.0), t + dt / 2.0)?;
                let k3 = self.velocity(&add(&z, &k2, dt / 2.0), t + dt / 2.0)?;
                let k4 = self.velocity(&add(&z, &k3, dt), t + dt)?;
                Some(
                    (0..z.len())
                        .map(|i| {
                            z[i] + (k1[i] + k2[i].scale(2.0) + k3[i].scale(2.0) + k4[i])
                                .scale(dt / 6.0)
                        })
                        .collect::<Vec<C64>>(),
                )
            });
            let accepted = pred.and_then(|p| {
                let c = self.correct(p.clone(), t + dt, 4)?;
                // A large correction means the predictor left its path.
                (dist_c(&c, &p) <= 1e-3 * (1.0 + norm_c(&z))).then_some(c)
            });
            match accepted {
                Some(c) => {
                    z = c;
                    t += dt;
                    good += 1;
                    if good >= 3 {
                        h = (h * 2.0).min(max_step);
                        good = 0;
                    }
                }
                None => {
                    h *= 0.5;
                    good = 0;
                }
            }
        }
        // Endgame: Newton on F itself (H(·, 1) = F).
        self.correct(z.clone(), 1.0, 30).or(Some(z))
    }
}

/// Every root of the square quadratic system `f` (n equations, n unknowns), assuming it
/// reaches the Bezout bound 2ⁿ with regular roots. Deterministic: the γ values tried are
/// fixed. Roots are returned in the order of their start points.
pub fn solve_all(f: &[QuadPoly]) -> Result<Vec<Vec<C64>>, HomotopyError> {
    let n = f.len();
    if f.iter()
        .any(|p| p.n() != n || p.q.len() != n || p.q.iter().any(|r| r.len() != n))
    {
        return Err(HomotopyError::NotSquare {
            eqs: n,
            unknowns: f.first().map_or(0, |p| p.n()),
        });
    }
    let expected = 1usize << n;
    // Fixed, "generic" angles for γ; each retry also shortens the longest step.
    let thetas = [0.8_f64, 2.3, -1.7, 4.1, 0.37, 5.5];
    let mut best = 0;
    for (attempt, &theta) in thetas.iter().enumerate() {
        let hom = Homotopy {
            f,
            gamma: C64::cis(theta),
        };
        let max_step = 0.05 / (1 << attempt) as Real;
        let mut roots: Vec<Vec<C64>> = Vec::with_capacity(expected);
        for s in 0..expected {
            let start: Vec<C64> = (0..n)
                .map(|i| C64::from(if s >> i & 1 == 0 { 1.0 } else { -1.0 }))
                .collect();
            if let Some(z) = hom.track(start, max_step) {
                let res = f.iter().map(|p| p.eval_c(&z).norm()).fold(0.0, Real::max);
                let scale = f
                    .iter()
                    .map(|p| {
                        p.c.abs()
                            + p.l.iter().map(|v| v.abs()).sum::<Real>()
                            + p.q.iter().flatten().map(|v| v.abs()).sum::<Real>()
                    })
                    .fold(0.0, Real::max)
                    * (1.0 + norm_c(&z)).powi(2);
                let distinct = roots
                    .iter()
                    .all(|r| dist_c(r, &z) > 1e-7 * (1.0 + norm_c(&z)));
                if res <= 1e-10 * scale && distinct {
                    roots.push(z);
                }
            }
        }
        best = best.max(roots.len());
        if roots.len() == expected {
            return Ok(roots);
        }
    }
    Err(HomotopyError::Incomplete {
        found: best,
        expected,
        tries: thetas.len(),
    })
}

/// Newton on the real system from a real start; `None` if it does not converge.
pub fn newton_real(f: &[QuadPoly], start: &[Real], iters: usize) -> Option<Vec<Real>> {
    let mut z = start.to_vec();
    for _ in 0..iters {
        let r: Vec<Real> = f.iter().map(|p| -p.eval(&z)).collect();
        let j: Vec<Vec<Real>> = f.iter().map(|p| p.grad(&z)).collect();
        let dz = solve_r(&j, &r)?;
        let step: Real = dz.iter().map(|v| v * v).sum::<Real>().sqrt();
        for (zi, d) in z.iter_mut().zip(&dz) {
            *zi += d;
        }
        if step <= 1e-15 * (1.0 + z.iter().map(|v| v * v).sum::<Real>().sqrt()) {
            break;
        }
    }
    z.iter().all(|v| v.is_finite()).then_some(z)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn poly(q: [[Real; 2]; 2], l: [Real; 2], c: Real) -> QuadPoly {
        QuadPoly {
            q: q.iter().map(|r| r.to_vec()).collect(),
            l: l.to_vec(),
            c,
        }
    }

    #[test]
    fn eval_matches_real_and_complex() {
        let p = poly([[1.0, 0.5], [0.5, -2.0]], [3.0, -1.0], 0.25);
        let z = [0.3, -0.7];
        let zc = [C64::from(0.3), C64::from(-0.7)];
        let want = 0.09 + 2.0 * 0.5 * 0.3 * -0.7 - 2.0 * 0.49 + 0.9 + 0.7 + 0.25;
        assert!((p.eval(&z) - want).abs() < 1e-15);
        assert!((p.eval_c(&zc).re - want).abs() < 1e-15);
        assert_eq!(p.eval_c(&zc).im, 0.0);
        let g = p.grad(&z);
        assert!((g[0] - (2.0 * 0.3 + 1.0 * -0.7 + 3.0)).abs() < 1e-15);
        assert!((g[1] - (1.0 * 0.3 - 4.0 * -0.7 - 1.0)).abs() < 1e-15);
    }

    #[test]
    fn circle_and_hyperbola_have_four_roots() {
        // x² + y² = 5, x y = 2: roots (±1, ±2), (±2, ±1) with equal signs: 4 real roots.
        let f = [
            poly([[1.0, 0.0], [0.0, 1.0]], [0.0, 0.0], -5.0),
            poly([[0.0, 0.5], [0.5, 0.0]], [0.0, 0.0], -2.0),
        ];
        let roots = solve_all(&f).unwrap();
        assert_eq!(roots.len(), 4);
        let mut got: Vec<(i64, i64)> = roots
            .iter()
            .map(|r| {
                assert!(r[0].im.abs() < 1e-12 && r[1].im.abs() < 1e-12);
                (r[0].re.round() as i64, r[1].re.round() as i64)
            })
            .collect();
        got.sort();
        assert_eq!(got, vec![(-2, -1), (-1, -2), (1, 2), (2, 1)]);
    }

    #[test]
    fn complex_roots_are_found_too() {
        // x² + 1 = 0, y² − x = 0: x = ±i, y = ±sqrt(x): 4 complex roots.
        let f = [
            poly([[1.0, 0.0], [0.0, 0.0]], [0.0, 0.0], 1.0),
            poly([[0.0, 0.0], [0.0, 1.0]], [-1.0, 0.0], 0.0),
        ];
        let roots = solve_all(&f).unwrap();
        assert_eq!(roots.len(), 4);
        for r in &roots {
            for p in &f {
                assert!(p.eval_c(r).norm() < 1e-12);
            }
            assert!((r[0].norm() - 1.0).abs() < 1e-12);
        }
    }
}

//! Force projection, thesis §3.5.1: f̃ = (BᵀB)⁻¹ Bᵀ f. The right-hand side ⟨b_i, f⟩ comes
//! from a field given as a function (quadrature on a grid of constant axial resolution
//! over each support, 32 in the thesis) or sampled at points (Σ_p w_p b_i(x_p) · f_p, e.g.
//! buoyancy at smoke particles). BᵀB is inverted by multicolour Gauss–Seidel (≤ 10 sweeps
//! by default): groups of mutually orthogonal bases (colour groups of [`Lattice`]) are
//! updated in parallel, which equals the sequential sweep bit for bit because same-group
//! Gram entries are structural zeros in [`Interactions`]. The relative residual
//! ‖f − BᵀB c‖ / ‖f‖ is reported after every sweep.

use super::dictionary::Interactions;
use super::lattice::Lattice;
use super::template::gauss_legendre;
use crate::math::Real;
use rayon::prelude::*;

/// Gauss–Seidel parameters.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GsParams {
    /// Most sweeps (default 10, the thesis' "no more than 10 Gauss–Seidel iterations").
    pub max_sweeps: usize,
    /// Stop when the relative residual falls below this (default 1e-10).
    pub tol: Real,
    /// Update each colour group in parallel (default true); false sweeps sequentially.
    pub parallel: bool,
    /// Sweeps between residual checks (default 1: after every sweep). A check costs about
    /// as much as a sweep; 0 checks only after the last sweep, so `tol` cannot stop early.
    pub residual_every: usize,
}

impl GsParams {
    /// Whether the residual is computed after sweep `k` (1-based) of at most `max_sweeps`.
    pub fn check_after(&self, k: usize) -> bool {
        k >= self.max_sweeps || (self.residual_every > 0 && k.is_multiple_of(self.residual_every))
    }
}

impl Default for GsParams {
    fn default() -> Self {
        GsParams {
            max_sweeps: 10,
            tol: 1e-10,
            parallel: true,
            residual_every: 1,
        }
    }
}

/// Why the sweeps stopped.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Stop {
    Converged,
    MaxSweeps,
    /// The right-hand side is zero (solution zero).
    ZeroRhs,
    /// A residual was not finite (non-finite input).
    NotFinite,
}

/// Residual curve and stop reason of one projection.
#[derive(Clone, Debug, PartialEq)]
pub struct GsReport {
    /// Relative residual before the first sweep and after every checked sweep
    /// ([`GsParams::residual_every`]; the last sweep is always checked).
    pub residuals: Vec<Real>,
    pub sweeps: usize,
    pub stop: Stop,
}

/// ⟨b_i, f⟩ for every basis, f given as a function, by Gauss–Legendre (3 points) on
/// `res` × `res` cells over each support (`res` ≥ 1; 32 in the thesis).
pub fn rhs_from_fn<F>(lattice: &Lattice, f: F, res: usize) -> Vec<Real>
where
    F: Fn([Real; 2]) -> [Real; 2] + Sync,
{
    let res = res.max(1);
    let g = gauss_legendre(3);
    (0..lattice.len())
        .into_par_iter()
        .map(|i| {
            let (l, _) = lattice.locate(i);
            let half = lattice.layers()[l].half;
            let c = lattice.centre(i);
            let h = [2.0 * half[0] / res as Real, 2.0 * half[1] / res as Real];
            let mut sum = 0.0;
            for cy in 0..res {
                for cx in 0..res {
                    let m = [
                        c[0] - half[0] + (cx as Real + 0.5) * h[0],
                        c[1] - half[1] + (cy as Real + 0.5) * h[1],
                    ];
                    let mut cell = 0.0;
                    for (gy, wy) in &g {
                        for (gx, wx) in &g {
                            let x = [m[0] + 0.5 * h[0] * gx, m[1] + 0.5 * h[1] * gy];
                            let b = lattice.basis_velocity(i, x);
                            let v = f(x);
                            cell += wx * wy * (b[0] * v[0] + b[1] * v[1]);
                        }
                    }
                    sum += cell;
                }
            }
            sum * 0.25 * h[0] * h[1]
        })
        .collect()
}

/// A sample of a force field: position, value and quadrature weight (e.g. particle volume).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Sample {
    pub x: [Real; 2],
    pub f: [Real; 2],
    pub w: Real,
}

/// ⟨b_i, f⟩ ≈ Σ_p w_p b_i(x_p) · f_p (sequential over samples, so deterministic).
pub fn rhs_from_samples(lattice: &Lattice, samples: &[Sample]) -> Vec<Real> {
    let mut rhs = vec![0.0; lattice.len()];
    for s in samples {
        if !(s.x.iter().chain(&s.f).all(|v| v.is_finite()) && s.w.is_finite()) {
            continue;
        }
        lattice.for_each_at(s.x, |i, b| {
            rhs[i] += s.w * (b[0] * s.f[0] + b[1] * s.f[1]);
        });
    }
    rhs
}

/// (BᵀB c)_i.
pub fn gram_apply(inter: &Interactions, c: &[Real]) -> Vec<Real> {
    inter
        .rows
        .par_iter()
        .map(|row| row.iter().map(|e| e.c.gram * c[e.j]).sum())
        .collect()
}

fn rel_residual(
    inter: &Interactions,
    rhs: &[Real],
    c: &[Real],
    norm: Real,
    active: Option<&[bool]>,
) -> Real {
    let g = gram_apply(inter, c);
    let on = |i: usize| active.is_none_or(|a| a[i]);
    let r2: Real = rhs
        .iter()
        .zip(&g)
        .enumerate()
        .filter(|&(i, _)| on(i))
        .map(|(_, (f, v))| (f - v) * (f - v))
        .sum();
    r2.sqrt() / norm
}

#[inline]
fn update(inter: &Interactions, rhs: &[Real], c: &[Real], i: usize) -> Real {
    let row = &inter.rows[i];
    let mut s = 0.0;
    for e in row {
        s += e.c.gram * c[e.j];
    }
    c[i] + (rhs[i] - s) / inter.gram_diag(i)
}

/// Solve BᵀB c = rhs by multicolour Gauss–Seidel, starting from `c` (warm start).
/// A wrong-length `rhs` or `c` gives an empty report with [`Stop::NotFinite`].
pub fn gauss_seidel(
    lattice: &Lattice,
    inter: &Interactions,
    rhs: &[Real],
    c: &mut [Real],
    params: GsParams,
) -> GsReport {
    gauss_seidel_active(lattice, inter, rhs, c, params, None)
}

/// [`gauss_seidel`] on the active bases only (`active[i]`; all when `None`): inactive
/// coefficients are set to 0 and their rows are neither updated nor counted in the
/// residual, so the system solved is the active block of BᵀB.
pub fn gauss_seidel_active(
    lattice: &Lattice,
    inter: &Interactions,
    rhs: &[Real],
    c: &mut [Real],
    params: GsParams,
    active: Option<&[bool]>,
) -> GsReport {
    let n = lattice.len();
    let bad = GsReport {
        residuals: Vec::new(),
        sweeps: 0,
        stop: Stop::NotFinite,
    };
    if rhs.len() != n
        || c.len() != n
        || inter.rows.len() != n
        || active.is_some_and(|a| a.len() != n)
    {
        return bad;
    }
    let on = |i: usize| active.is_none_or(|a| a[i]);
    for (i, v) in c.iter_mut().enumerate() {
        if !on(i) {
            *v = 0.0;
        }
    }
    let norm = rhs
        .iter()
        .enumerate()
        .filter(|&(i, _)| on(i))
        .map(|(_, v)| v * v)
        .sum::<Real>()
        .sqrt();
    if !norm.is_finite() {
        return bad;
    }
    if norm == 0.0 {
        c.iter_mut().for_each(|v| *v = 0.0);
        return GsReport {
            residuals: vec![0.0],
            sweeps: 0,
            stop: Stop::ZeroRhs,
        };
    }
    let groups: Vec<Vec<usize>> = lattice
        .colour_groups()
        .into_iter()
        .map(|g| g.into_iter().filter(|&i| on(i)).collect::<Vec<_>>())
        .filter(|g| !g.is_empty())
        .collect();
    let mut residuals = vec![rel_residual(inter, rhs, c, norm, active)];
    let mut stop = Stop::MaxSweeps;
    let mut sweeps = 0;
    if residuals[0] <= params.tol {
        stop = Stop::Converged;
    }
    while stop == Stop::MaxSweeps && sweeps < params.max_sweeps {
        for g in &groups {
            if params.parallel {
                let snapshot: &[Real] = c;
                let new: Vec<Real> = g
                    .par_iter()
                    .map(|&i| update(inter, rhs, snapshot, i))
                    .collect();
                for (&i, v) in g.iter().zip(new) {
                    c[i] = v;
                }
            } else {
                for &i in g {
                    c[i] = update(inter, rhs, c, i);
                }
            }
        }
        sweeps += 1;
        if !params.check_after(sweeps) {
            continue;
        }
        let r = rel_residual(inter, rhs, c, norm, active);
        residuals.push(r);
        if !r.is_finite() {
            stop = Stop::NotFinite;
        } else if r <= params.tol {
            stop = Stop::Converged;
        }
    }
    GsReport {
        residuals,
        sweeps,
        stop,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::smoke::dictionary::fixture;

    fn fmt_res(r: &[Real]) -> String {
        r.iter()
            .map(|v| format!("{v:.2e}"))
            .collect::<Vec<_>>()
            .join(" ")
    }

    fn target(n: usize) -> Vec<Real> {
        (0..n)
            .map(|i| ((i * 7919 % 23) as Real / 11.0 - 1.0) * if i < 15 { 2.0 } else { 1.0 })
            .collect()
    }

    #[test]
    fn smoke_project_single_layer_converges_fast() {
        use crate::smoke::dictionary::Dictionary;
        use crate::smoke::lattice::LatticeSpec;
        let lat = Lattice::new(LatticeSpec {
            lo: [0.0, 0.0],
            hi: [3.0, 3.0],
            levels: 1,
            cells: 16,
            ..LatticeSpec::default()
        })
        .unwrap();
        let mut dict = Dictionary::new(16);
        let inter = Interactions::build(&lat, &mut dict).unwrap();
        let want = target(lat.len());
        let rhs = gram_apply(&inter, &want);
        let mut c = vec![0.0; lat.len()];
        let rep = gauss_seidel(&lat, &inter, &rhs, &mut c, GsParams::default());
        let err = want
            .iter()
            .zip(&c)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, Real::max);
        eprintln!(
            "one layer φ=1/4 ({} bases): residual per sweep {}; max coeff error {err:.2e}",
            lat.len(),
            fmt_res(&rep.residuals)
        );
        assert!(*rep.residuals.last().unwrap() < 1e-3);
        assert!(err < 1e-2);
    }

    #[test]
    fn smoke_project_recovers_combination_parallel_equals_sequential() {
        let (lat, _, inter) = fixture();
        let want = target(lat.len());
        // Exactly consistent right-hand side: BᵀB c*.
        let rhs = gram_apply(inter, &want);
        let params = GsParams {
            max_sweeps: 200,
            tol: 1e-12,
            parallel: true,
            residual_every: 1,
        };
        let mut c_par = vec![0.0; lat.len()];
        let rep = gauss_seidel(lat, inter, &rhs, &mut c_par, params);
        let mut c_seq = vec![0.0; lat.len()];
        let rep_seq = gauss_seidel(
            lat,
            inter,
            &rhs,
            &mut c_seq,
            GsParams {
                parallel: false,
                residual_every: 1,
                ..params
            },
        );
        eprintln!(
            "GS residual per sweep (first 11): {}; sweeps {} stop {:?}",
            fmt_res(&rep.residuals[..11.min(rep.residuals.len())]),
            rep.sweeps,
            rep.stop
        );
        assert!(
            c_par == c_seq,
            "parallel colour groups must equal the sequential sweep"
        );
        assert_eq!(rep.residuals, rep_seq.residuals);
        assert!(rep
            .residuals
            .windows(2)
            .all(|w| w[1] <= w[0] * (1.0 + 1e-9)));
        let err = want
            .iter()
            .zip(&c_par)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, Real::max);
        eprintln!("max coefficient error {err:.3e}");
        // Two φ = 1/4 layers are nearly dependent (layers are not orthogonal), so plain
        // Gauss–Seidel converges slowly: 1.6e-2 after 10 sweeps, ~1e-6 in the
        // coefficients after 200.
        assert!(rep.residuals[10] < 0.05);
        assert!(err < 1e-4);
        // Same result on 1 and 4 threads.
        let run = |t: usize| {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(t)
                .build()
                .unwrap();
            pool.install(|| {
                let mut c = vec![0.0; lat.len()];
                gauss_seidel(lat, inter, &rhs, &mut c, GsParams::default());
                c
            })
        };
        assert!(run(1) == run(4));
        // The field given as a function: the same coefficients to quadrature accuracy.
        let f = |x: [Real; 2]| lat.velocity(&want, x);
        let rhs_f = rhs_from_fn(lat, f, 32);
        let rel = rhs_f
            .iter()
            .zip(&rhs)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, Real::max);
        let mut c_f = vec![0.0; lat.len()];
        let rep_f = gauss_seidel(lat, inter, &rhs_f, &mut c_f, GsParams::default());
        let err_f = want
            .iter()
            .zip(&c_f)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, Real::max);
        eprintln!(
            "function rhs: max |Δrhs| {rel:.2e}; default 10 sweeps residuals {}; max coeff error {err_f:.3e}",
            fmt_res(&rep_f.residuals)
        );
        assert!(rep_f.residuals.len() == 11 || rep_f.stop == Stop::Converged);
        // Samples and malformed input.
        let s = [Sample {
            x: [1.0, 0.75],
            f: [1.0, 0.0],
            w: 0.01,
        }];
        assert!(rhs_from_samples(lat, &s).iter().any(|v| *v != 0.0));
        let mut short = vec![0.0; 3];
        assert_eq!(
            gauss_seidel(lat, inter, &rhs, &mut short, params).stop,
            Stop::NotFinite
        );
    }

    /// Skipping residual checks changes only the report: the iterates are the same bits, the
    /// residual list holds the initial and the final value, and the final one is the same.
    #[test]
    fn smoke_project_residual_checks_do_not_change_the_iterates() {
        let (lat, _, inter) = fixture();
        let want = target(lat.len());
        let rhs = gram_apply(inter, &want);
        let run = |every: usize| {
            let mut c = vec![0.0; lat.len()];
            let p = GsParams {
                max_sweeps: 7,
                residual_every: every,
                ..GsParams::default()
            };
            let rep = gauss_seidel(lat, inter, &rhs, &mut c, p);
            (c, rep)
        };
        let (c1, r1) = run(1);
        let (c0, r0) = run(0);
        let (c3, r3) = run(3);
        assert_eq!(c1, c0);
        assert_eq!(c1, c3);
        assert_eq!(r1.residuals.len(), 8);
        assert_eq!(r0.residuals.len(), 2);
        assert_eq!(r3.residuals.len(), 4); // initial, after 3, 6 and the last (7)
        assert_eq!(r0.residuals.last(), r1.residuals.last());
        assert_eq!(r3.residuals[2], r1.residuals[6]);
        assert_eq!((r0.sweeps, r0.stop), (7, Stop::MaxSweeps));
    }
}

//! Over-relaxed Jacobi with clamping, §4.3.3, Eqs. 4.8–4.9, Appendix 4.8 (Eq. 4.16–4.19),
//! and the blur-gradient system of §4.4.2, Eqs. 4.12–4.15.
//!
//! `x ← clamp((1 − α)x + αΛ⁻¹(r̄ + Λx − C̄x)) = clamp(x + αΛ⁻¹(r̄ − C̄x))`.
//! With non-negative unit-sum kernels `ρ(Λ⁻¹C̄) = Σ_d F/λ_d`, so the iteration
//! converges for `α < 2/Σ_d(F/λ_d)`; Eq. 4.9's `α̂ = 1/Σ_d(F/λ_d)` is conservative.

use super::kernels::Kernel;
use super::solve_log::{SolveLog, StopReason};
use super::system::{NormalSystem, Workspace};
use crate::math::Real;
use crate::raster::Plane;

/// `α̂` of Eq. 4.9 for a system (generalised to any rows through `ρ(Λ⁻¹M)`).
pub fn alpha_hat(sys: &NormalSystem) -> Real {
    1.0 / sys.rho_bound()
}

/// Eq. 4.9 literally: `α̂ = 1/Σ_d(F/λ_d)`. Equal to [`alpha_hat`] for the plain system;
/// for the blur-gradient system (whose kernels are not non-negative) it is the paper's
/// recipe for its single first step, not a convergence bound.
pub fn alpha_hat_eq_4_9(lambda: &[Real], focal_slices: usize) -> Real {
    1.0 / lambda
        .iter()
        .map(|l| focal_slices as Real / l)
        .sum::<Real>()
}

/// Run `iterations` Jacobi steps from `x`, appending to `log`. Stops early when the
/// RMS step falls below `tolerance` or divergence is detected.
pub fn iterate(
    sys: &NormalSystem,
    x: &mut [Plane],
    alpha: Real,
    iterations: usize,
    tolerance: Real,
    log: &mut SolveLog,
    ws: &mut Workspace,
) {
    let d = sys.displays;
    let mut g: Vec<Plane> = x.iter().map(|p| Plane::zeros(p.width, p.height)).collect();
    let n = (x[0].len() * d) as Real;
    for _ in 0..iterations {
        sys.residual(x, &mut g, ws);
        if log.push_objective(sys.objective(x, &g)) {
            log.stop_reason = StopReason::Diverged;
            return;
        }
        let mut sq = 0.0;
        for i in 0..d {
            let s = alpha / sys.lambda[i];
            let (xi, gi) = (&mut x[i].data, &g[i].data);
            // Clamp to the display range [0, 1] (Eq. 4.2).
            sq += step_and_clamp(xi, gi, s);
        }
        if log.record_step((sq / n).sqrt(), tolerance) {
            return;
        }
    }
}

/// `x ← clamp(x + s·g, 0, 1)`, returning `Σ (Δx)²` (deterministic).
pub fn step_and_clamp(x: &mut [Real], g: &[Real], s: Real) -> Real {
    use rayon::prelude::*;
    let sums: Vec<Real> = x
        .par_chunks_mut(crate::math::REDUCE_CHUNK)
        .zip(g.par_chunks(crate::math::REDUCE_CHUNK))
        .map(|(xc, gc)| {
            let mut acc = 0.0;
            for (a, b) in xc.iter_mut().zip(gc) {
                let new = (*a + s * b).clamp(0.0, 1.0);
                acc += (new - *a) * (new - *a);
                *a = new;
            }
            acc
        })
        .collect();
    sums.iter().sum()
}

/// The objective of the current iterate (one residual evaluation).
pub fn objective_of(sys: &NormalSystem, x: &[Plane], ws: &mut Workspace) -> Real {
    let mut g: Vec<Plane> = x.iter().map(|p| Plane::zeros(p.width, p.height)).collect();
    sys.residual(x, &mut g, ws);
    sys.objective(x, &g)
}

/// Rows of the blur-gradient system (Eq. 4.15) as `(weight, kernels)` with the map of
/// their targets onto the focal slices: the plain rows `(1, K̄_f)` with target `b_f`, then
/// `(β, K̄_{f+1,d} − K̄_{f,d})` (Eq. 4.13) with target `b_{f+1} − b_f` (Eq. 4.14), for
/// `f = 1 … F−1` (slices sorted by diopter).
pub type MappedRows = (Vec<(Real, Vec<Kernel>)>, Vec<Vec<(usize, Real)>>);

pub fn blur_gradient_rows(kernels: &[Vec<Kernel>], beta: Real) -> MappedRows {
    let mut rows: Vec<(Real, Vec<Kernel>)> = kernels.iter().map(|k| (1.0, k.clone())).collect();
    let mut map: Vec<Vec<(usize, Real)>> = (0..kernels.len()).map(|f| vec![(f, 1.0)]).collect();
    for f in 0..kernels.len().saturating_sub(1) {
        let k = kernels[f + 1]
            .iter()
            .zip(&kernels[f])
            .map(|(a, b)| a.combine(1.0, b, -1.0))
            .collect();
        rows.push((beta, k));
        map.push(vec![(f + 1, 1.0), (f, -1.0)]);
    }
    (rows, map)
}

/// `b_{f+1} − b_f` for consecutive planes.
pub fn differences(planes: &[Plane]) -> Vec<Plane> {
    planes
        .windows(2)
        .map(|w| Plane {
            data: w[1]
                .data
                .iter()
                .zip(&w[0].data)
                .map(|(a, b)| a - b)
                .collect(),
            ..w[0].clone()
        })
        .collect()
}

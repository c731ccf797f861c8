//! ADMM with the exact per-frequency `D × D` solve — beyond the paper.
//!
//! The padded problem of §4.3.2 is put on a torus large enough that nothing wraps
//! (`≥ w + 2·pad`); there `C̄` is circulant, so `(C̄ + ρI)x = v` is solved exactly,
//! frequency by frequency, with a precomputed `D × D` inverse. The constraint set
//! is `0 ≤ x ≤ 1` on the image and `x = 0` on the black band, which makes the torus
//! problem identical to the paper's. Scaled-form ADMM with over-relaxation `a`:
//!
//! `x ← (C̄ + ρI)⁻¹(r̄ + ρ(z − u))`, `x̃ = a·x + (1−a)·z`, `z ← Π(x̃ + u)`, `u ← u + x̃ − z`.
//!
//! Two FFTs per display per iteration, like Jacobi, but every iteration solves the
//! unconstrained part exactly, so it needs far fewer iterations.

use super::geometry::Geometry;
use super::solve_log::{SolveLog, StopReason};
use super::system::{
    periodic_focal_system, retarget_periodic, torus_size, NormalSystem, Workspace,
};
use crate::fft2::{OperatorWork, C64};
use crate::math::Real;
use crate::raster::Plane;
use nalgebra::{Cholesky, DMatrix};
use rayon::prelude::*;

/// The padded problem embedded in a torus (interior at the origin).
pub fn embed(b: &Plane, mw: usize, mh: usize) -> Plane {
    let mut out = Plane::zeros(mw, mh);
    for y in 0..b.height {
        out.data[y * mw..y * mw + b.width].copy_from_slice(&b.data[y * b.width..(y + 1) * b.width]);
    }
    out
}

/// Operator on the torus for `geom` (the stack only sets `r̄`; zeros are fine).
pub fn system(geom: &Geometry, stack: &[Plane]) -> NormalSystem {
    let (mw, mh) = torus_size(geom.width, geom.height, geom.pad());
    periodic_focal_system(geom, stack, mw, mh, embed)
}

/// Retarget to a new stack (same geometry).
pub fn retarget(sys: &NormalSystem, stack: &[Plane]) -> NormalSystem {
    retarget_periodic(sys, stack, embed)
}

/// Per-frequency `(Ĉ(ω) + ρI)⁻¹`, `d²` reals per frequency.
pub fn inverses(sys: &NormalSystem, rho: Real) -> Vec<Real> {
    let d = sys.displays;
    let (plan, neg_c, _) = sys.spectra().expect("ADMM needs the FFT backend");
    let n = plan.spectrum_len();
    let mut out = vec![0.0; n * d * d];
    out.par_chunks_mut(d * d).enumerate().for_each(|(k, inv)| {
        let c = &neg_c[k * d * d..(k + 1) * d * d];
        let a = DMatrix::from_fn(d, d, |i, j| -c[i * d + j] + if i == j { rho } else { 0.0 });
        invert_spd(a, inv);
    });
    out
}

/// The inverse of a small symmetric positive-definite matrix by Cholesky, written row-major
/// into `inv`; LU if rounding left it indefinite, NaN if it is singular.
fn invert_spd(a: DMatrix<Real>, inv: &mut [Real]) {
    let d = a.nrows();
    match Cholesky::new(a.clone())
        .map(|c| c.inverse())
        .or_else(|| a.try_inverse())
    {
        Some(m) => {
            for (k, v) in inv.iter_mut().enumerate() {
                *v = m[(k / d, k % d)];
            }
        }
        None => inv.fill(Real::NAN),
    }
}

pub struct AdmmOptions {
    pub rho: Real,
    pub relaxation: Real,
    pub iterations: usize,
    pub tolerance: Real,
    /// Record the objective of every iterate (one extra `C̄z` per iteration, which more
    /// than doubles the cost); otherwise only of the first (`x = 0`) and the last.
    pub track_objective: bool,
}

/// Returns the display images cropped to `width × height`.
pub fn solve(
    sys: &NormalSystem,
    inv: &[Real],
    width: usize,
    height: usize,
    opt: &AdmmOptions,
    log: &mut SolveLog,
) -> Vec<Plane> {
    solve_with(sys, inv, width, height, opt, false, log)
}

/// Restart threshold of fast ADMM (Goldstein et al. 2014, Alg. 8).
const RESTART_ETA: Real = 0.999;

/// ADMM, optionally with Nesterov acceleration and restarts ("fast ADMM with restart",
/// Goldstein, O'Donoghue, Setzer & Baraniuk 2014): the next step starts from an
/// extrapolation of the last two `(z, u)`, and falls back to the last accepted iterate
/// whenever the combined residual `‖u − û‖² + ‖z − ẑ‖²` fails to shrink by `η`.
pub fn solve_with(
    sys: &NormalSystem,
    inv: &[Real],
    width: usize,
    height: usize,
    opt: &AdmmOptions,
    accelerate: bool,
    log: &mut SolveLog,
) -> Vec<Plane> {
    let d = sys.displays;
    let (plan, _, r_spec) = sys.spectra().expect("ADMM needs the FFT backend");
    let (mw, mh) = (sys.width, sys.height);
    let n = plan.spectrum_len();
    // x-update in the spectral domain: X = S(r̂ + ρV̂) = q + (ρS)V̂ with q = S r̂.
    let rho_s: Vec<Real> = inv.iter().map(|v| v * opt.rho).collect();
    let q: Vec<Vec<C64>> = (0..d)
        .map(|i| {
            (0..n)
                .into_par_iter()
                .map(|k| {
                    let mut acc = C64::new(0.0, 0.0);
                    for j in 0..d {
                        acc += r_spec[j][k] * inv[k * d * d + i * d + j];
                    }
                    acc
                })
                .collect()
        })
        .collect();
    if !accelerate {
        return plain_loop(sys, &rho_s, &q, width, height, opt, log);
    }
    let zero: Vec<Plane> = (0..d).map(|_| Plane::zeros(mw, mh)).collect();
    // Accepted iterates (z, u), the points the next step starts from (ẑ, û), new ones.
    let (mut z, mut u) = (zero.clone(), zero.clone());
    let (mut zh, mut uh) = (zero.clone(), zero.clone());
    let (mut zn, mut un) = (zero.clone(), zero.clone());
    let mut x = zero.clone();
    let mut v = zero.clone();
    let mut work = OperatorWork::default();
    let mut ws = Workspace::default();
    let mut g = zero;
    let a = opt.relaxation;
    let count = (width * height * d) as Real;
    let (mut momentum, mut c_prev) = (1.0 as Real, Real::INFINITY);
    log.alpha = Some(opt.rho);
    if !opt.track_objective {
        log.push_objective(sys.half_bb);
    }
    for _ in 0..opt.iterations {
        if opt.track_objective {
            sys.residual(&z, &mut g, &mut ws);
            if log.push_objective(sys.objective(&z, &g)) {
                log.stop_reason = StopReason::Diverged;
                break;
            }
        }
        for j in 0..d {
            v[j].data
                .par_iter_mut()
                .zip(zh[j].data.par_iter().zip(uh[j].data.par_iter()))
                .for_each(|(o, (zz, uu))| *o = zz - uu);
        }
        let vr: Vec<&Plane> = v.iter().collect();
        plan.apply_operator(&vr, &rho_s, Some(&q), &mut x, &mut work);
        // z⁺ = Π(a·x + (1−a)·ẑ + û), u⁺ = û + a·x + (1−a)·ẑ − z⁺; sums: step, residual.
        let (mut step_sq, mut comb) = (0.0, 0.0);
        for i in 0..d {
            let parts: Vec<(Real, Real)> = zn[i]
                .data
                .par_chunks_mut(mw)
                .zip(un[i].data.par_chunks_mut(mw))
                .zip(x[i].data.par_chunks(mw))
                .zip(zh[i].data.par_chunks(mw).zip(uh[i].data.par_chunks(mw)))
                .zip(z[i].data.par_chunks(mw))
                .enumerate()
                .map(|(y, ((((znr, unr), xr), (zhr, uhr)), zr))| {
                    let (mut st, mut cb) = (0.0, 0.0);
                    for xx in 0..mw {
                        let xt = a * xr[xx] + (1.0 - a) * zhr[xx];
                        let inside = xx < width && y < height;
                        let znew = if inside {
                            (xt + uhr[xx]).clamp(0.0, 1.0)
                        } else {
                            0.0
                        };
                        let unew = uhr[xx] + xt - znew;
                        if inside {
                            st += (znew - zr[xx]) * (znew - zr[xx]);
                        }
                        cb += (unew - uhr[xx]) * (unew - uhr[xx])
                            + (znew - zhr[xx]) * (znew - zhr[xx]);
                        znr[xx] = znew;
                        unr[xx] = unew;
                    }
                    (st, cb)
                })
                .collect();
            step_sq += parts.iter().map(|p| p.0).sum::<Real>();
            comb += parts.iter().map(|p| p.1).sum::<Real>();
        }
        if accelerate && comb >= RESTART_ETA * c_prev {
            // Restart: drop the new iterate, resume plainly from the last accepted one.
            momentum = 1.0;
            c_prev /= RESTART_ETA;
            for i in 0..d {
                zh[i].data.copy_from_slice(&z[i].data);
                uh[i].data.copy_from_slice(&u[i].data);
            }
        } else {
            let beta = if accelerate {
                let next = 0.5 * (1.0 + (1.0 + 4.0 * momentum * momentum).sqrt());
                let b = (momentum - 1.0) / next;
                momentum = next;
                c_prev = comb;
                b
            } else {
                0.0
            };
            for i in 0..d {
                let (zo, uo) = (&z[i].data, &u[i].data);
                zh[i]
                    .data
                    .par_iter_mut()
                    .zip(zn[i].data.par_iter().zip(zo.par_iter()))
                    .for_each(|(h, (nw, old))| *h = nw + beta * (nw - old));
                uh[i]
                    .data
                    .par_iter_mut()
                    .zip(un[i].data.par_iter().zip(uo.par_iter()))
                    .for_each(|(h, (nw, old))| *h = nw + beta * (nw - old));
            }
            std::mem::swap(&mut z, &mut zn);
            std::mem::swap(&mut u, &mut un);
        }
        if log.record_step((step_sq / count).sqrt(), opt.tolerance) {
            break;
        }
    }
    finish(sys, &z, &mut g, &mut ws, log, width, height)
}

/// Plain (relaxed) ADMM, every update in place and fused into one pass per display
/// that also forms the next `v = z − u`.
fn plain_loop(
    sys: &NormalSystem,
    rho_s: &[Real],
    q: &[Vec<C64>],
    width: usize,
    height: usize,
    opt: &AdmmOptions,
    log: &mut SolveLog,
) -> Vec<Plane> {
    let d = sys.displays;
    let (plan, _, _) = sys.spectra().expect("ADMM needs the FFT backend");
    let (mw, mh) = (sys.width, sys.height);
    let zero: Vec<Plane> = (0..d).map(|_| Plane::zeros(mw, mh)).collect();
    let (mut z, mut u, mut v, mut x, mut g) =
        (zero.clone(), zero.clone(), zero.clone(), zero.clone(), zero);
    let mut work = OperatorWork::default();
    let mut ws = Workspace::default();
    let a = opt.relaxation;
    let count = (width * height * d) as Real;
    log.alpha = Some(opt.rho);
    if !opt.track_objective {
        log.push_objective(sys.half_bb);
    }
    for _ in 0..opt.iterations {
        if opt.track_objective {
            sys.residual(&z, &mut g, &mut ws);
            if log.push_objective(sys.objective(&z, &g)) {
                log.stop_reason = StopReason::Diverged;
                break;
            }
        }
        let vr: Vec<&Plane> = v.iter().collect();
        plan.apply_operator(&vr, rho_s, Some(q), &mut x, &mut work);
        let mut step_sq = 0.0;
        for i in 0..d {
            let parts: Vec<Real> = z[i]
                .data
                .par_chunks_mut(mw)
                .zip(u[i].data.par_chunks_mut(mw))
                .zip(v[i].data.par_chunks_mut(mw))
                .zip(x[i].data.par_chunks(mw))
                .enumerate()
                .map(|(y, (((zr, ur), vr), xr))| {
                    let mut st = 0.0;
                    for xx in 0..mw {
                        let xt = a * xr[xx] + (1.0 - a) * zr[xx];
                        let inside = xx < width && y < height;
                        let znew = if inside {
                            (xt + ur[xx]).clamp(0.0, 1.0)
                        } else {
                            0.0
                        };
                        if inside {
                            st += (znew - zr[xx]) * (znew - zr[xx]);
                        }
                        ur[xx] += xt - znew;
                        zr[xx] = znew;
                        vr[xx] = znew - ur[xx];
                    }
                    st
                })
                .collect();
            step_sq += parts.iter().sum::<Real>();
        }
        if log.record_step((step_sq / count).sqrt(), opt.tolerance) {
            break;
        }
    }
    finish(sys, &z, &mut g, &mut ws, log, width, height)
}

/// Record the objective of the final iterate and crop it to the image.
fn finish(
    sys: &NormalSystem,
    z: &[Plane],
    g: &mut [Plane],
    ws: &mut Workspace,
    log: &mut SolveLog,
    width: usize,
    height: usize,
) -> Vec<Plane> {
    if log.stop_reason != StopReason::Diverged {
        sys.residual(z, g, ws);
        if log.push_objective(sys.objective(z, g)) {
            log.stop_reason = StopReason::Diverged;
        }
    }
    z.iter().map(|p| p.crop(0, 0, width, height)).collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::math::SplitMix64;

    #[test]
    fn spd_inverse_is_the_inverse_and_singular_gives_nan() {
        // A = BᵀB + ρI for a random 4×4 B: A·A⁻¹ = I.
        let d = 4;
        let mut rng = SplitMix64::new(5);
        let b: Vec<Real> = (0..d * d).map(|_| rng.uniform() - 0.5).collect();
        let a = DMatrix::from_fn(d, d, |i, j| {
            (0..d).map(|k| b[k * d + i] * b[k * d + j]).sum::<Real>()
                + if i == j { 0.1 } else { 0.0 }
        });
        let mut inv = vec![0.0; d * d];
        invert_spd(a.clone(), &mut inv);
        for i in 0..d {
            for j in 0..d {
                let p: Real = (0..d).map(|k| a[(i, k)] * inv[k * d + j]).sum();
                let want = if i == j { 1.0 } else { 0.0 };
                assert!((p - want).abs() < 1e-12, "(A·A⁻¹)[{i}][{j}] = {p}");
            }
        }
        invert_spd(DMatrix::from_element(2, 2, 1.0), &mut inv[..4]);
        assert!(inv[..4].iter().all(|v| v.is_nan()));
    }
}

//! ADMM with the exact per-frequency `D × D` solve — beyond the paper (SPEC §4).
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
use super::log::{SolveLog, StopReason};
use super::system::{torus_size, Backend, Domain, NormalSystem, Row, Workspace};
use crate::fft2::{OperatorWork, C64};
use crate::math::Real;
use crate::raster::Plane;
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
    let targets: Vec<Plane> = stack.iter().map(|b| embed(b, mw, mh)).collect();
    let rows: Vec<Row> = geom
        .focal
        .iter()
        .zip(&targets)
        .map(|(&f, t)| Row {
            weight: 1.0,
            kernels: geom.kernels_at(f),
            target: t,
        })
        .collect();
    NormalSystem::new(&rows, mw, mh, Domain::Periodic, Backend::Fft)
}

pub fn retarget(sys: &NormalSystem, stack: &[Plane]) -> NormalSystem {
    let targets: Vec<Plane> = stack
        .iter()
        .map(|b| embed(b, sys.width, sys.height))
        .collect();
    let refs: Vec<&Plane> = targets.iter().collect();
    sys.retarget(&refs)
}

/// Per-frequency `(Ĉ(ω) + ρI)⁻¹`, `d²` reals per frequency.
pub fn inverses(sys: &NormalSystem, rho: Real) -> Vec<Real> {
    let d = sys.displays;
    let (plan, neg_c, _) = sys.spectra().expect("ADMM needs the FFT backend");
    let n = plan.spectrum_len();
    let mut out = vec![0.0; n * d * d];
    out.par_chunks_mut(d * d).enumerate().for_each(|(k, inv)| {
        let mut a = vec![0.0; d * d];
        for i in 0..d {
            for j in 0..d {
                a[i * d + j] = -neg_c[k * d * d + i * d + j] + if i == j { rho } else { 0.0 };
            }
        }
        invert_spd(&mut a, inv, d);
    });
    out
}

/// Gauss–Jordan inverse of a small symmetric positive-definite matrix.
fn invert_spd(a: &mut [Real], inv: &mut [Real], d: usize) {
    for i in 0..d {
        for j in 0..d {
            inv[i * d + j] = if i == j { 1.0 } else { 0.0 };
        }
    }
    for col in 0..d {
        let p = a[col * d + col];
        for j in 0..d {
            a[col * d + j] /= p;
            inv[col * d + j] /= p;
        }
        for row in 0..d {
            if row != col {
                let f = a[row * d + col];
                if f != 0.0 {
                    for j in 0..d {
                        a[row * d + j] -= f * a[col * d + j];
                        inv[row * d + j] -= f * inv[col * d + j];
                    }
                }
            }
        }
    }
}

pub struct AdmmOptions {
    pub rho: Real,
    pub relaxation: Real,
    pub iterations: usize,
    pub tolerance: Real,
    /// Record the objective of every iterate (one extra `C̄z` per iteration).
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
    let mut z: Vec<Plane> = (0..d).map(|_| Plane::zeros(mw, mh)).collect();
    let mut u = z.clone();
    let mut x = z.clone();
    let mut v = z.clone();
    let mut work = OperatorWork::default();
    let mut ws = Workspace::default();
    let mut g = z.clone();
    let a = opt.relaxation;
    let count = (width * height * d) as Real;
    log.alpha = Some(opt.rho);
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
                .zip(z[j].data.par_iter().zip(u[j].data.par_iter()))
                .for_each(|(o, (zz, uu))| {
                    *o = zz - uu;
                });
        }
        let vr: Vec<&Plane> = v.iter().collect();
        plan.apply_operator(&vr, &rho_s, Some(&q), &mut x, &mut work);
        let mut sq = 0.0;
        for i in 0..d {
            let (xi, zi, ui) = (&x[i].data, &mut z[i].data, &mut u[i].data);
            let parts: Vec<Real> = zi
                .par_chunks_mut(mw)
                .zip(ui.par_chunks_mut(mw))
                .zip(xi.par_chunks(mw))
                .enumerate()
                .map(|(y, ((zr, ur), xr))| {
                    let mut acc = 0.0;
                    for xx in 0..mw {
                        let xt = a * xr[xx] + (1.0 - a) * zr[xx];
                        let inside = xx < width && y < height;
                        let znew = if inside {
                            (xt + ur[xx]).clamp(0.0, 1.0)
                        } else {
                            0.0
                        };
                        ur[xx] += xt - znew;
                        if inside {
                            acc += (znew - zr[xx]) * (znew - zr[xx]);
                        }
                        zr[xx] = znew;
                    }
                    acc
                })
                .collect();
            sq += parts.iter().sum::<Real>();
        }
        let s = (sq / count).sqrt();
        log.step_rms.push(s);
        log.iterations += 1;
        if s < opt.tolerance {
            log.stop_reason = StopReason::Converged;
            break;
        }
    }
    if opt.track_objective {
        sys.residual(&z, &mut g, &mut ws);
        log.push_objective(sys.objective(&z, &g));
    }
    z.iter().map(|p| p.crop(0, 0, width, height)).collect()
}

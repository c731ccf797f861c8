//! One decomposition: geometry + parameters → display images (Algorithm 4.1),
//! for any of the solvers. The operator is built once and shared by colour
//! channels and frames; only the right-hand side changes.

use super::admm;
use super::geometry::Geometry;
use super::jacobi;
use super::linear;
use super::narain;
use super::solve_log::{SolveLog, StopReason};
use super::system::{cost_estimate, Backend, Domain, NormalSystem, Row, Workspace};
use crate::math::Real;
use crate::raster::Plane;
use serde::{Deserialize, Serialize};
use std::time::Instant;

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum SolverKind {
    /// Over-relaxed Jacobi with clamping and blur-gradient start (the thesis, Alg. 4.1).
    Jacobi,
    /// Linear blending between the two nearest planes (needs depth).
    Linear,
    /// Fourier-domain projected gradient (the Narain et al. baseline).
    Narain,
    /// ADMM with exact per-frequency solves (beyond the paper; fastest to converge).
    Admm,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ConvChoice {
    Auto,
    Direct,
    Fft,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SolveParams {
    pub solver: SolverKind,
    pub iterations: usize,
    pub alpha: Option<Real>,
    pub alpha_rel_hat: Real,
    pub blur_gradient_steps: usize,
    pub beta: Real,
    pub force: bool,
    pub conv: ConvChoice,
    pub tolerance: Real,
    pub admm_rho: Real,
    pub admm_relaxation: Real,
    /// Fast ADMM with restart (Nesterov momentum on `(z, u)`).
    pub admm_accelerate: bool,
    pub max_memory_gb: Real,
}

impl Default for SolveParams {
    fn default() -> Self {
        SolveParams {
            solver: SolverKind::Jacobi,
            iterations: 8,
            alpha: None,
            alpha_rel_hat: 0.75,
            blur_gradient_steps: 1,
            beta: 250.0,
            force: false,
            conv: ConvChoice::Auto,
            tolerance: 0.0,
            admm_rho: 0.03,
            admm_relaxation: 1.0,
            admm_accelerate: false,
            max_memory_gb: 16.0,
        }
    }
}

#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum SolveError {
    #[error("{0}")]
    Geometry(String),
    #[error(
        "alpha {alpha:.6e} is at or beyond the convergence bound 2/Σ_d(F/λ_d) = {bound:.6e} \
         (α̂ = {hat:.6e}); lower --alpha or pass --force to run it anyway"
    )]
    AlphaBeyondBound { alpha: Real, bound: Real, hat: Real },
    #[error("alpha must be a positive finite number, got {0}")]
    AlphaInvalid(Real),
    #[error("the linear solver needs a depth map (stack.json \"depth\", or --rgbd)")]
    NeedsDepth,
    #[error(
        "this problem needs about {need_gb:.1} GB (limit {limit_gb} GB, --max-memory-gb): {what}"
    )]
    Memory {
        need_gb: Real,
        limit_gb: Real,
        what: String,
    },
}

/// The resolved step sizes and bounds, for the report.
#[derive(Clone, Debug, Serialize)]
pub struct Setup {
    pub backend: Backend,
    pub pad: usize,
    pub lambda: Vec<Real>,
    pub alpha_hat: Real,
    pub alpha_strict_bound: Real,
    pub alpha: Real,
    pub alpha_blur_gradient: Option<Real>,
    pub torus: Option<(usize, usize)>,
    pub precompute_s: Real,
}

pub struct Decomposer {
    pub geom: Geometry,
    pub params: SolveParams,
    pub setup: Setup,
    plain: Option<NormalSystem>,
    blur: Option<NormalSystem>,
    baseline: Option<NormalSystem>,
    admm: Option<(NormalSystem, Vec<Real>)>,
}

fn pad_all(planes: &[Plane], pad: usize) -> Vec<Plane> {
    planes.iter().map(|p| p.padded(pad, 0.0)).collect()
}

/// Memory a [`Decomposer`] for `geom` needs, in GB (10⁹ bytes), with a description of the
/// problem size: the spectra of the normal system on the FFT torus and the padded planes of
/// one channel's solve. Computable from image headers, before any pixel is decoded.
pub fn memory_need_gb(geom: &Geometry) -> (Real, String) {
    let (w, h, d, f) = (
        geom.width,
        geom.height,
        geom.displays.len(),
        geom.focal.len(),
    );
    let pad = geom.pad();
    let padded = (w as Real + 2.0 * pad as Real) * (h as Real + 2.0 * pad as Real);
    if padded > 1e12 {
        // Far beyond any memory limit (a blur of millions of pixels): no torus is sized.
        return (
            padded * 8.0 * (2 * f + 6 * d) as Real / 1e9,
            format!("{w}×{h} pixels padded by {pad}, {d} displays, {f} focal slices"),
        );
    }
    let (mw, mh) = super::system::torus_size(w, h, pad);
    let spectra_bytes =
        (mw / 2 + 1) as Real * mh as Real * (8.0 * (d * d) as Real + 16.0 * (3 * d + 2) as Real);
    let plane_bytes = ((w + 2 * pad) * (h + 2 * pad)) as Real * 8.0 * (2 * f + 6 * d) as Real;
    (
        (spectra_bytes + plane_bytes) / 1e9,
        format!("{w}×{h} pixels, {d} displays, {f} focal slices, torus {mw}×{mh}"),
    )
}

impl Decomposer {
    pub fn new(geom: Geometry, params: SolveParams) -> Result<Self, SolveError> {
        let problems = geom.problems();
        if !problems.is_empty() {
            return Err(SolveError::Geometry(problems.join("; ")));
        }
        let t0 = Instant::now();
        let (need_gb, what) = memory_need_gb(&geom);
        if need_gb > params.max_memory_gb {
            return Err(SolveError::Memory {
                need_gb,
                limit_gb: params.max_memory_gb,
                what,
            });
        }
        let (w, h, d, f) = (
            geom.width,
            geom.height,
            geom.displays.len(),
            geom.focal.len(),
        );
        let pad = geom.pad();
        let backend = match params.conv {
            ConvChoice::Direct => Backend::Direct,
            ConvChoice::Fft => Backend::Fft,
            ConvChoice::Auto => {
                let (direct, fft) = cost_estimate(d, w, h, 2 * pad, pad);
                if direct <= fft {
                    Backend::Direct
                } else {
                    Backend::Fft
                }
            }
        };
        let zeros: Vec<Plane> = (0..f)
            .map(|_| Plane::zeros(w + 2 * pad, h + 2 * pad))
            .collect();
        let kernels: Vec<_> = geom.focal.iter().map(|&ff| geom.kernels_at(ff)).collect();
        let domain = Domain::Padded { pad };
        let rows: Vec<Row> = kernels
            .iter()
            .zip(&zeros)
            .map(|(k, t)| Row {
                weight: 1.0,
                kernels: k.clone(),
                target: t,
            })
            .collect();
        let plain = NormalSystem::new(&rows, w, h, domain, backend);
        let alpha_hat = jacobi::alpha_hat(&plain);
        let alpha = match params.alpha {
            Some(a) => a,
            None => params.alpha_rel_hat * alpha_hat,
        };
        if !(alpha.is_finite() && alpha > 0.0) {
            return Err(SolveError::AlphaInvalid(alpha));
        }
        if params.solver == SolverKind::Jacobi && alpha >= 2.0 * alpha_hat && !params.force {
            return Err(SolveError::AlphaBeyondBound {
                alpha,
                bound: 2.0 * alpha_hat,
                hat: alpha_hat,
            });
        }
        let mut setup = Setup {
            backend,
            pad,
            lambda: plain.lambda.clone(),
            alpha_hat,
            alpha_strict_bound: 2.0 * alpha_hat,
            alpha,
            alpha_blur_gradient: None,
            torus: plain.torus(),
            precompute_s: 0.0,
        };
        let mut dec = Decomposer {
            geom,
            params,
            setup: setup.clone(),
            plain: None,
            blur: None,
            baseline: None,
            admm: None,
        };
        let fz: Vec<Plane> = (0..f).map(|_| Plane::zeros(w, h)).collect();
        match dec.params.solver {
            SolverKind::Jacobi => {
                if dec.params.blur_gradient_steps > 0 && f > 1 {
                    let (bg_rows, map) = jacobi::blur_gradient_rows(&kernels, dec.params.beta);
                    let inputs: Vec<&Plane> = zeros.iter().collect();
                    let bg =
                        NormalSystem::new_mapped(&bg_rows, map, &inputs, w, h, domain, backend);
                    // Eq. 4.9 applied to the system of Eq. 4.15, as §4.4.2 prescribes
                    // ("processed similarly"): α = rel / Σ_d(F/λ'_d), λ'_d the centre of C̄'_dd.
                    setup.alpha_blur_gradient =
                        Some(dec.params.alpha_rel_hat * jacobi::alpha_hat_eq_4_9(&bg.lambda, f));
                    dec.blur = Some(bg);
                }
                dec.plain = Some(plain);
            }
            SolverKind::Narain => {
                let sys = narain::system(&dec.geom, &fz);
                setup.torus = sys.torus();
                setup.backend = Backend::Fft;
                dec.baseline = Some(sys);
            }
            SolverKind::Admm => {
                let sys = admm::system(&dec.geom, &fz);
                let inv = admm::inverses(&sys, dec.params.admm_rho * f as Real);
                setup.torus = sys.torus();
                setup.backend = Backend::Fft;
                dec.admm = Some((sys, inv));
            }
            SolverKind::Linear => {}
        }
        setup.precompute_s = t0.elapsed().as_secs_f64();
        dec.setup = setup;
        Ok(dec)
    }

    /// Decompose one channel. `stack` holds the F focal slices (image size, sorted
    /// like `geom.focal`); `linear_inputs` is (all-in-focus channel, depth in diopters).
    pub fn solve_channel(
        &self,
        stack: &[Plane],
        linear_inputs: Option<(&Plane, &Plane)>,
        init: Option<&[Plane]>,
    ) -> Result<(Vec<Plane>, SolveLog), SolveError> {
        let t0 = Instant::now();
        let (w, h) = (self.geom.width, self.geom.height);
        let p = &self.params;
        let pad = self.setup.pad;
        match p.solver {
            SolverKind::Linear => {
                let (color, depth) = linear_inputs.ok_or(SolveError::NeedsDepth)?;
                let mut log = SolveLog::new("linear");
                log.stop_reason = StopReason::Direct;
                let x = linear::blend(&self.geom.displays, color, depth);
                log.iterate_s = t0.elapsed().as_secs_f64();
                Ok((x, log))
            }
            SolverKind::Jacobi => {
                let mut log = SolveLog::new("jacobi");
                log.alpha = Some(self.setup.alpha);
                log.alpha_hat = Some(self.setup.alpha_hat);
                let padded = pad_all(stack, pad);
                let refs: Vec<&Plane> = padded.iter().collect();
                let base = self.plain.as_ref().expect("built for jacobi");
                // One transform per slice, shared by the plain and blur-gradient systems.
                let spectra = if self.blur.is_some() {
                    base.input_spectra(&refs)
                } else {
                    None
                };
                let plain = base.retarget_with(&refs, spectra.as_deref());
                let blur = self
                    .blur
                    .as_ref()
                    .map(|bg| bg.retarget_with(&refs, spectra.as_deref()));
                let mut x: Vec<Plane> = match init {
                    Some(x0) => x0.to_vec(),
                    None => (0..self.geom.displays.len())
                        .map(|_| Plane::zeros(w, h))
                        .collect(),
                };
                let mut ws = Workspace::default();
                let prep = t0.elapsed().as_secs_f64();
                let plain_steps = if let Some(bg) = &blur {
                    // Eq. 4.15: the first steps on the blur-gradient system.
                    let mut bg_log = SolveLog::new("blur-gradient");
                    let steps = p.blur_gradient_steps.min(p.iterations);
                    let a = self.setup.alpha_blur_gradient.expect("set with the system");
                    // Objective of x_0 on the plain system, then the gradient steps.
                    let obj0 = match init {
                        None => plain.half_bb,
                        Some(_) => jacobi::objective_of(&plain, &x, &mut ws),
                    };
                    log.push_objective(obj0);
                    jacobi::iterate(bg, &mut x, a, steps, 0.0, &mut bg_log, &mut ws);
                    log.step_rms.extend(bg_log.step_rms.iter());
                    log.iterations += bg_log.iterations;
                    // The plain objective of later iterates is logged by iterate(); the
                    // step from x_0 to x_steps is not required to decrease it.
                    log.check_from = steps;
                    p.iterations - steps
                } else {
                    p.iterations
                };
                jacobi::iterate(
                    &plain,
                    &mut x,
                    self.setup.alpha,
                    plain_steps,
                    p.tolerance,
                    &mut log,
                    &mut ws,
                );
                if log.stop_reason != StopReason::Diverged {
                    let fin = jacobi::objective_of(&plain, &x, &mut ws);
                    if log.push_objective(fin) {
                        log.stop_reason = StopReason::Diverged;
                    }
                }
                log.precompute_s = prep;
                log.iterate_s = t0.elapsed().as_secs_f64() - prep;
                Ok((x, log))
            }
            SolverKind::Narain => {
                let mut log = SolveLog::new("narain");
                let sys = narain::retarget(self.baseline.as_ref().expect("built"), stack);
                let prep = t0.elapsed().as_secs_f64();
                let x = narain::solve(&sys, w, h, p.iterations, p.tolerance, &mut log);
                log.precompute_s = prep;
                log.iterate_s = t0.elapsed().as_secs_f64() - prep;
                Ok((x, log))
            }
            SolverKind::Admm => {
                let mut log = SolveLog::new("admm");
                log.expect_descent = false;
                let (base, inv) = self.admm.as_ref().expect("built");
                let sys = admm::retarget(base, stack);
                let prep = t0.elapsed().as_secs_f64();
                let opt = admm::AdmmOptions {
                    rho: p.admm_rho * self.geom.focal.len() as Real,
                    relaxation: p.admm_relaxation,
                    iterations: p.iterations,
                    tolerance: p.tolerance,
                    // The per-iteration curve of ADMM is its step; the objective is
                    // recorded for the first and last iterate only (tracking it every
                    // iteration would cost 2.5× per iteration, see BENCHMARKS.md).
                    track_objective: false,
                };
                let x = admm::solve_with(&sys, inv, w, h, &opt, p.admm_accelerate, &mut log);
                log.precompute_s = prep;
                log.iterate_s = t0.elapsed().as_secs_f64() - prep;
                Ok((x, log))
            }
        }
    }

    /// The image seen when focusing at `focus` diopters: `Σ_d K̄(focus, d) ∗ x_d`.
    pub fn reconstruct(&self, x: &[Plane], focus: Real) -> Plane {
        reconstruct(&self.geom, x, focus)
    }
}

/// `Σ_d K̄(focus, d) ∗ x_d`, x zero outside the image.
pub fn reconstruct(geom: &Geometry, x: &[Plane], focus: Real) -> Plane {
    let ks = geom.kernels_at(focus);
    let mut out = Plane::zeros(geom.width, geom.height);
    for (xi, k) in x.iter().zip(&ks) {
        let c = super::conv::convolve_auto(xi, k);
        for (o, v) in out.data.iter_mut().zip(&c.data) {
            *o += v;
        }
    }
    out
}

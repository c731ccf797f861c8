//! `iterfx-bench decompose`: speed and accuracy of the multifocal decomposition solvers
//! (thesis §4.6.1–4.6.3, Fig. 4.8, Table 4.2, Fig. 4.12).
//!
//! Scene: the embedded layered RGB-D scene ([`scene::layered`]), green channel,
//! displays at 0.6 / 1.2 / 1.8 D, F = 12 focal slices uniform over [0.6, 1.8] D,
//! pupil 4 mm, 20° field of view. The decomposition input is the focal stack
//! synthesised at the 12 slices; the ground truth is the same synthesis at
//! 2F − 1 = 23 uniform depths, and the error is the mean over those depths of the
//! RMSE of `reconstruct(x, f)` against it, without a border band of
//! `⌈max blur radius⌉ + 1` pixels (§4.6.1–4.6.2).
//!
//! Measured: operator precompute (`Decomposer::new`), per-channel right-hand-side
//! precompute, and the per-iteration time (median over repeats) of every solver;
//! error-vs-iteration curves whose time axis is `rhs + n · per-iteration`;
//! a converged reference (ADMM, many iterations); an ADMM `ρ` / relaxation sweep;
//! the equal-time comparison at a 200 ms budget (precompute excluded, as the thesis
//! does); and the time of 8 Jacobi iterations against what the other solvers reach
//! in it.
//!
//! ADMM through [`Decomposer`] records the objective of every iterate, which costs
//! one extra `C̄z` per iteration. The benchmark therefore times it both as is
//! (`admm`) and through [`admm::solve`] with `track_objective: false`
//! (`admm-untracked`); the iterates are the same.

use crate::common::{median, MachineInfo};
use crate::plot::{LinePlot, Marker, Series, PALETTE};
use anyhow::Context;
use iterfx::decompose::admm;
use iterfx::decompose::geometry::{uniform_slices, Geometry};
use iterfx::decompose::metrics::rmse;
use iterfx::decompose::scene;
use iterfx::decompose::solve::{reconstruct, ConvChoice, Decomposer, SolveParams, SolverKind};
use iterfx::decompose::solve_log::{SolveLog, StopReason};
use iterfx::decompose::synth;
use iterfx::decompose::system::NormalSystem;
use iterfx::math::Real;
use iterfx::raster::Plane;
use rayon::prelude::*;
use serde::Serialize;
use std::collections::HashMap;
use std::fmt::Write as _;
use std::path::PathBuf;
use std::time::Instant;

/// Options of `iterfx-bench decompose`.
#[derive(Clone, Debug)]
pub struct BenchOptions {
    /// Image width = height in pixels (ignored with `quick`, which uses 128).
    pub size: usize,
    /// Directory receiving the CSV, JSON and PNG files (created if missing).
    pub out_dir: PathBuf,
    /// A reduced run for tests: 128 × 128, fewer iterations and repeats.
    pub quick: bool,
    /// Timed repetitions per solver (the median is reported); at most 2 with `quick`.
    pub repeats: usize,
}

impl Default for BenchOptions {
    fn default() -> Self {
        BenchOptions {
            size: 512,
            out_dir: PathBuf::from("bench_out"),
            quick: false,
            repeats: 5,
        }
    }
}

/// Everything the benchmark measured (also written as `decompose_summary.json`).
#[derive(Clone, Debug, Serialize)]
pub struct BenchReport {
    pub machine: MachineInfo,
    pub config: BenchConfig,
    /// Time to synthesise the input stack and the ground truth.
    pub synthesis_s: Real,
    pub timing: Vec<TimingRow>,
    /// Linear blending (one point; `iterations` = 0).
    pub linear: CurvePoint,
    /// Error against time for each solver setting.
    pub curves: Vec<CurvePoint>,
    pub converged: Converged,
    /// ADMM runs with the recommended and the default setting (`converged` is the lower).
    pub converged_candidates: Vec<Converged>,
    pub admm_sweep: Vec<SweepRow>,
    pub admm_recommended: AdmmChoice,
    /// Jacobi's relative step size against blur gradient and iteration count.
    pub jacobi_alpha_sweep: Vec<JacobiSweepRow>,
    pub equal_time: EqualTime,
    pub stretch: Stretch,
    /// Findings in words (blur gradient, Narain, ADMM overhead, …).
    pub observations: Vec<String>,
    /// The files written.
    pub files: Vec<PathBuf>,
    pub total_s: Real,
}

#[derive(Clone, Debug, Serialize)]
pub struct BenchConfig {
    pub size: usize,
    pub quick: bool,
    pub repeats: usize,
    pub channel: String,
    pub displays: Vec<Real>,
    pub focal: Vec<Real>,
    pub ground_truth_depths: Vec<Real>,
    pub pupil_mm: Real,
    pub fov_x_deg: Real,
    pub pad_px: usize,
    pub max_blur_radius_px: Real,
    pub border_px: usize,
    /// Backend `ConvChoice::Auto` picks for Jacobi at this size.
    pub jacobi_auto_backend: String,
    pub timing_iterations: usize,
    pub direct_timing_iterations: usize,
    pub iteration_counts: Vec<usize>,
    pub converged_iterations: usize,
    pub budget_s: Real,
    /// `SolveParams::default()`'s ADMM settings, used for the `admm` rows and curve.
    pub default_admm_rho: Real,
    pub default_admm_relaxation: Real,
    /// The error of all-black displays, for scale.
    pub zero_rmse: Real,
}

#[derive(Clone, Debug, Serialize)]
pub struct TimingRow {
    pub solver: String,
    pub backend: String,
    pub torus: Option<(usize, usize)>,
    /// `Decomposer::new` (median over up to 3 builds).
    pub operator_precompute_s: Real,
    /// Per-channel right-hand side and padding (median).
    pub rhs_precompute_s: Real,
    /// Fixed cost inside the iterate time of one solve, `2 · min t(n) − min t(2n)`
    /// (buffers, Jacobi's final objective, blur-gradient setup timed as iterations).
    pub fixed_s: Real,
    /// Median over repeats of `(t(2n) − t(n)) / n`, `t` the iterate time, `n = timed_iterations`.
    pub per_iteration_s: Real,
    /// Smallest and largest of those slopes.
    pub per_iteration_min_s: Real,
    pub per_iteration_max_s: Real,
    /// Median of `t(n) / n` (includes the fixed cost spread over `n`).
    pub per_iteration_naive_s: Real,
    pub timed_iterations: usize,
    pub repeats: usize,
    pub note: String,
}

#[derive(Clone, Debug, Serialize)]
pub struct CurvePoint {
    pub solver: String,
    pub iterations: usize,
    /// `rhs_precompute_s + fixed_s + iterations · per_iteration_s` from the timing table.
    pub seconds: Real,
    /// Wall time of the run that produced `rmse` (noisier; includes logging).
    pub measured_s: Real,
    pub rmse: Real,
}

#[derive(Clone, Debug, Serialize)]
pub struct Converged {
    pub solver: String,
    pub iterations: usize,
    pub rho: Real,
    pub relaxation: Real,
    pub rmse: Real,
    /// RMS change of the displays in the last iteration.
    pub last_step_rms: Real,
    pub seconds: Real,
}

#[derive(Clone, Debug, Serialize)]
pub struct SweepRow {
    /// `admm_rho` (the solver uses `ρ · F`).
    pub rho: Real,
    pub relaxation: Real,
    pub iterations: usize,
    pub rmse: Real,
}

/// Jacobi's step `α = alpha_rel_hat · α̂` (also used for the blur-gradient step).
#[derive(Clone, Debug, Serialize)]
pub struct JacobiSweepRow {
    pub alpha_rel_hat: Real,
    pub blur_gradient_steps: usize,
    pub iterations: usize,
    pub rmse: Real,
    /// Stop reason of the run (`iteration_limit` unless divergence was detected).
    pub stop: StopReason,
}

#[derive(Clone, Debug, Serialize)]
pub struct AdmmChoice {
    pub rho: Real,
    pub relaxation: Real,
    /// `(iterations, rmse)` of the choice and of the current default.
    pub rmse_at: Vec<(usize, Real)>,
    pub default_rmse_at: Vec<(usize, Real)>,
    pub criterion: String,
}

#[derive(Clone, Debug, Serialize)]
pub struct EqualTimeRow {
    pub solver: String,
    pub per_iteration_s: Real,
    /// Iterations that fit in the budget (iterations only, as the thesis counts).
    pub iterations: usize,
    pub rmse: Option<Real>,
    /// Iterations that fit when the per-channel rhs precompute and fixed cost count too.
    pub iterations_incl_rhs: usize,
    pub rmse_incl_rhs: Option<Real>,
    /// `rmse / converged rmse`.
    pub rmse_over_converged: Option<Real>,
}

#[derive(Clone, Debug, Serialize)]
pub struct EqualTime {
    pub budget_s: Real,
    pub rows: Vec<EqualTimeRow>,
    pub linear_rmse: Real,
    pub linear_s: Real,
    pub jacobi8_rmse: Real,
    pub jacobi8_beats_linear: bool,
}

#[derive(Clone, Debug, Serialize)]
pub struct StretchRow {
    pub solver: String,
    pub iterations: usize,
    pub rmse: Real,
    pub rmse_over_converged: Real,
    pub within_10pct: bool,
}

#[derive(Clone, Debug, Serialize)]
pub struct Stretch {
    /// `8 · per-iteration` of Jacobi (blur gradient, FFT), precompute excluded.
    pub jacobi8_seconds: Real,
    pub converged_rmse: Real,
    pub rows: Vec<StretchRow>,
    /// The solver with the lowest RMSE in that time.
    pub best: String,
    pub best_within_10pct: bool,
}

/// What the benchmark runs, by mode.
struct Plan {
    size: usize,
    repeats: usize,
    timing_iterations: usize,
    direct_timing_iterations: usize,
    counts: Vec<usize>,
    converged_iterations: usize,
    rhos: Vec<Real>,
    relaxations: Vec<Real>,
    sweep_iterations: Vec<usize>,
    alpha_rel_hats: Vec<Real>,
    alpha_iterations: Vec<usize>,
    budget_s: Real,
}

impl Plan {
    fn new(opts: &BenchOptions) -> Self {
        let doubling = |max: usize| -> Vec<usize> {
            std::iter::successors(Some(1usize), |n| Some(n * 2))
                .take_while(|n| *n <= max)
                .collect()
        };
        if opts.quick {
            Plan {
                size: 128,
                repeats: opts.repeats.clamp(1, 2),
                timing_iterations: 5,
                direct_timing_iterations: 5,
                counts: doubling(64),
                converged_iterations: 500,
                rhos: vec![0.01, 0.1, 1.0],
                relaxations: vec![1.0, 1.6],
                sweep_iterations: vec![8, 32],
                alpha_rel_hats: vec![0.75, 1.0, 1.5],
                alpha_iterations: vec![1, 8],
                budget_s: 0.2,
            }
        } else {
            Plan {
                size: opts.size.max(8),
                repeats: opts.repeats.max(1),
                timing_iterations: 20,
                direct_timing_iterations: 10,
                counts: doubling(1024),
                converged_iterations: 2000,
                rhos: vec![0.001, 0.003, 0.01, 0.03, 0.1, 0.3, 1.0, 3.0],
                relaxations: vec![1.0, 1.6],
                sweep_iterations: vec![8, 32],
                alpha_rel_hats: vec![0.5, 0.75, 1.0, 1.25, 1.5, 1.9],
                alpha_iterations: vec![1, 8, 32],
                budget_s: 0.2,
            }
        }
    }
}

/// Scene, geometry, input stack and ground truth.
struct Problem {
    geom: Geometry,
    stack: Vec<Plane>,
    gt_depths: Vec<Real>,
    gt: Vec<Plane>,
    color: Plane,
    depth: Plane,
    border: usize,
}

impl Problem {
    fn new(size: usize) -> Self {
        let (rgb, depth) = scene::layered(size, size);
        let color = rgb[1].clone();
        let geom = Geometry {
            displays: vec![0.6, 1.2, 1.8],
            focal: uniform_slices(0.6, 1.8, 12),
            pupil_m: 4e-3,
            fov_x_deg: 20.0,
            width: size,
            height: size,
        };
        let f = geom.focal.len();
        let gt_depths = uniform_slices(0.6, 1.8, 2 * f - 1);
        let pitch = geom.pitch();
        let one = std::slice::from_ref(&color);
        let take = |s: Vec<Vec<Plane>>| -> Vec<Plane> {
            s.into_iter().map(|mut c| c.swap_remove(0)).collect()
        };
        let stack = take(synth::focal_stack(
            one,
            &depth,
            geom.pupil_m,
            pitch,
            &geom.focal,
            64,
        ));
        let gt = take(synth::focal_stack(
            one,
            &depth,
            geom.pupil_m,
            pitch,
            &gt_depths,
            64,
        ));
        let border = geom.max_radius_px(&gt_depths).ceil() as usize + 1;
        Problem {
            geom,
            stack,
            gt_depths,
            gt,
            color,
            depth,
            border,
        }
    }

    /// Mean over the ground-truth depths of the reconstruction RMSE (§4.6.1).
    fn error(&self, x: &[Plane]) -> Real {
        let per: Vec<Real> = self
            .gt_depths
            .par_iter()
            .zip(self.gt.par_iter())
            .map(|(&f, g)| {
                let r = reconstruct(&self.geom, x, f);
                rmse(
                    std::slice::from_ref(&r),
                    std::slice::from_ref(g),
                    self.border,
                )
            })
            .collect();
        per.iter().sum::<Real>() / per.len() as Real
    }
}

/// A solver setting ready to run.
enum Runner {
    Dec(Box<Decomposer>),
    /// ADMM through `admm::solve` without objective tracking.
    Raw {
        sys: Box<NormalSystem>,
        inv: Vec<Real>,
        rho: Real,
        relaxation: Real,
    },
}

struct Run {
    x: Vec<Plane>,
    log: SolveLog,
    wall_s: Real,
}

impl Runner {
    fn decomposer(geom: &Geometry, params: SolveParams) -> anyhow::Result<(Runner, Real)> {
        let dec = Decomposer::new(geom.clone(), params)?;
        let t = dec.setup.precompute_s;
        Ok((Runner::Dec(Box::new(dec)), t))
    }

    /// Same operator and inverses as `Decomposer::new` builds for ADMM.
    fn raw_admm(geom: &Geometry, rho: Real, relaxation: Real) -> (Runner, Real) {
        let t0 = Instant::now();
        let fz: Vec<Plane> = (0..geom.focal.len())
            .map(|_| Plane::zeros(geom.width, geom.height))
            .collect();
        let sys = admm::system(geom, &fz);
        let inv = admm::inverses(&sys, rho * geom.focal.len() as Real);
        (
            Runner::Raw {
                sys: Box::new(sys),
                inv,
                rho,
                relaxation,
            },
            t0.elapsed().as_secs_f64(),
        )
    }

    fn backend(&self) -> (String, Option<(usize, usize)>) {
        match self {
            Runner::Dec(d) => (
                format!("{:?}", d.setup.backend).to_lowercase(),
                d.setup.torus,
            ),
            Runner::Raw { sys, .. } => ("fft".to_string(), sys.torus()),
        }
    }

    fn run(&mut self, p: &Problem, iterations: usize) -> anyhow::Result<Run> {
        let t0 = Instant::now();
        let (x, log) = match self {
            Runner::Dec(dec) => {
                dec.params.iterations = iterations;
                let lin = (dec.params.solver == SolverKind::Linear).then_some((&p.color, &p.depth));
                dec.solve_channel(&p.stack, lin, None)?
            }
            Runner::Raw {
                sys,
                inv,
                rho,
                relaxation,
            } => {
                let (w, h) = (p.geom.width, p.geom.height);
                let mut log = SolveLog::new("admm");
                let s = admm::retarget(sys, &p.stack);
                let prep = t0.elapsed().as_secs_f64();
                let opt = admm::AdmmOptions {
                    rho: *rho * p.geom.focal.len() as Real,
                    relaxation: *relaxation,
                    iterations,
                    tolerance: 0.0,
                    track_objective: false,
                };
                let x = admm::solve(&s, inv, w, h, &opt, &mut log);
                log.precompute_s = prep;
                log.iterate_s = t0.elapsed().as_secs_f64() - prep;
                (x, log)
            }
        };
        Ok(Run {
            x,
            log,
            wall_s: t0.elapsed().as_secs_f64(),
        })
    }
}

/// A labelled setting: its runner, whether its iterates equal another label's
/// (`same_as`, for sharing runs), and a description.
struct Entry {
    label: &'static str,
    runner: Runner,
    same_as: &'static str,
    note: String,
    operator_s: Vec<Real>,
}

struct Bench<'a> {
    problem: &'a Problem,
    entries: Vec<Entry>,
    /// `(label whose iterates are used, iterations) → (rmse, wall seconds, last step)`.
    cache: HashMap<(&'static str, usize), (Real, Real, Real)>,
}

impl<'a> Bench<'a> {
    fn entry(&mut self, label: &str) -> &mut Entry {
        self.entries
            .iter_mut()
            .find(|e| e.label == label)
            .expect("known label")
    }

    /// RMSE after `n` iterations of `label` (shared between settings with equal iterates).
    fn rmse_at(&mut self, label: &str, n: usize) -> anyhow::Result<(Real, Real, Real)> {
        let key_label = self.entry(label).same_as;
        if let Some(v) = self.cache.get(&(key_label, n)) {
            return Ok(*v);
        }
        let p = self.problem;
        let v = if n == 0 {
            let zero: Vec<Plane> = p
                .geom
                .displays
                .iter()
                .map(|_| Plane::zeros(p.geom.width, p.geom.height))
                .collect();
            (p.error(&zero), 0.0, 0.0)
        } else {
            let run = self.entry(key_label).runner.run(p, n)?;
            if run.log.iterations != n && run.log.stop_reason != StopReason::Direct {
                eprintln!(
                    "bench decompose: {label} stopped after {} of {n} iterations ({:?})",
                    run.log.iterations, run.log.stop_reason
                );
            }
            let last = run.log.step_rms.last().copied().unwrap_or(0.0);
            (p.error(&run.x), run.wall_s, last)
        };
        self.cache.insert((key_label, n), v);
        Ok(v)
    }
}

#[derive(Default)]
struct Samples {
    naive: Vec<Real>,
    /// `t(2n)/(2n)`: fixed costs amortised over 2n iterations (conservative).
    naive2: Vec<Real>,
    slope: Vec<Real>,
    t1: Vec<Real>,
    t2: Vec<Real>,
    rhs: Vec<Real>,
}

fn is_linear(entry: &Entry) -> bool {
    matches!(&entry.runner, Runner::Dec(d) if d.params.solver == SolverKind::Linear)
}

/// One timing sample of `entry`: runs at `n` and `2n` iterations. The per-iteration
/// time is the slope, which excludes fixed costs inside the iterate time (Jacobi's
/// blur-gradient retarget and its final objective evaluation).
fn sample(entry: &mut Entry, p: &Problem, n1: usize, out: &mut Samples) -> anyhow::Result<()> {
    let a = entry.runner.run(p, n1)?;
    out.rhs.push(a.log.precompute_s);
    if is_linear(entry) {
        out.naive.push(a.log.iterate_s);
        out.naive2.push(a.log.iterate_s);
        out.slope.push(a.log.iterate_s);
        out.t1.push(a.log.iterate_s);
        return Ok(());
    }
    let b = entry.runner.run(p, 2 * n1)?;
    out.rhs.push(b.log.precompute_s);
    let (k1, k2) = (a.log.iterations.max(1), b.log.iterations.max(1));
    out.naive.push(a.log.iterate_s / k1 as Real);
    out.naive2.push(b.log.iterate_s / k2 as Real);
    out.t1.push(a.log.iterate_s);
    out.t2.push(b.log.iterate_s * k1 as Real * 2.0 / k2 as Real);
    out.slope.push(if k2 > k1 {
        (b.log.iterate_s - a.log.iterate_s) / (k2 - k1) as Real
    } else {
        a.log.iterate_s / k1 as Real
    });
    Ok(())
}

/// Time every entry, round-robin over the repeats so that a noisy period of the
/// machine spreads over all solvers rather than hitting one.
fn time_all(entries: &mut [Entry], p: &Problem, plan: &Plan) -> anyhow::Result<Vec<TimingRow>> {
    let iters = |e: &Entry| {
        if e.label == "jacobi-direct" {
            plan.direct_timing_iterations
        } else {
            plan.timing_iterations
        }
    };
    // One untimed warm-up run each (page faults, FFT plans, thread pool).
    for e in entries.iter_mut() {
        e.runner.run(p, 2)?;
    }
    let mut samples: Vec<Samples> = entries.iter().map(|_| Samples::default()).collect();
    for _ in 0..plan.repeats {
        for (e, s) in entries.iter_mut().zip(samples.iter_mut()) {
            let n = iters(e);
            sample(e, p, n, s)?;
        }
    }
    let mut rows = Vec::new();
    for (e, s) in entries.iter().zip(&samples) {
        let linear = is_linear(e);
        let n1 = iters(e);
        // On a shared VM noise only adds time, and the slope t(2n) − t(n) amplifies it;
        // the per-iteration time is the fastest t(2n)/(2n) over the repeats (fixed costs
        // amortised over 2n iterations, so it errs on the slow side).
        let naive = median(&s.naive);
        let min = |v: &[Real]| v.iter().cloned().fold(Real::INFINITY, Real::min);
        let per = min(&s.naive2).max(1e-9);
        // Fixed cost from the fastest runs (noise on a shared machine only adds time):
        // extrapolate min t(n), min t(2n) to zero iterations.
        let fixed = if linear {
            0.0
        } else {
            (2.0 * min(&s.t1) - min(&s.t2)).max(0.0)
        };
        let (backend, torus) = e.runner.backend();
        rows.push(TimingRow {
            solver: e.label.to_string(),
            backend: if linear { "-".to_string() } else { backend },
            torus: if linear { None } else { torus },
            operator_precompute_s: median(&e.operator_s),
            rhs_precompute_s: median(&s.rhs),
            fixed_s: fixed,
            per_iteration_s: per,
            per_iteration_min_s: min(&s.naive2),
            per_iteration_max_s: s.naive2.iter().cloned().fold(0.0, Real::max),
            per_iteration_naive_s: naive,
            timed_iterations: if linear { 0 } else { n1 },
            repeats: plan.repeats,
            note: e.note.clone(),
        });
    }
    Ok(rows)
}

fn jacobi_params(conv: ConvChoice, blur_gradient_steps: usize) -> SolveParams {
    SolveParams {
        solver: SolverKind::Jacobi,
        conv,
        blur_gradient_steps,
        ..SolveParams::default()
    }
}

fn solver_params(solver: SolverKind) -> SolveParams {
    SolveParams {
        solver,
        ..SolveParams::default()
    }
}

/// Run the decompose benchmark and write its files into `opts.out_dir`.
pub fn run(opts: &BenchOptions) -> anyhow::Result<BenchReport> {
    let t_start = Instant::now();
    let machine = MachineInfo::collect();
    let plan = Plan::new(opts);
    let say = |s: String| {
        eprintln!(
            "bench decompose [{:7.1}s] {s}",
            t_start.elapsed().as_secs_f64()
        )
    };
    say(format!(
        "{}×{} scene, {} repeats, {}",
        plan.size,
        plan.size,
        plan.repeats,
        machine.one_line()
    ));

    let t0 = Instant::now();
    let problem = Problem::new(plan.size);
    let synthesis_s = t0.elapsed().as_secs_f64();
    let geom = problem.geom.clone();
    let defaults = SolveParams::default();

    // Settings. Operator precompute: median over up to 3 builds.
    let builds = plan.repeats.min(3);
    let mut entries: Vec<Entry> = Vec::new();
    let specs: Vec<(&'static str, &'static str, String, SolveParams)> = vec![
        (
            "jacobi",
            "jacobi",
            format!(
                "blur gradient ({} step, β = {}), α = {}·α̂, FFT",
                defaults.blur_gradient_steps, defaults.beta, defaults.alpha_rel_hat
            ),
            jacobi_params(ConvChoice::Fft, defaults.blur_gradient_steps),
        ),
        (
            "jacobi-direct",
            "jacobi-direct",
            "as jacobi, direct convolutions".to_string(),
            jacobi_params(ConvChoice::Direct, defaults.blur_gradient_steps),
        ),
        (
            "jacobi-nobg",
            "jacobi-nobg",
            "no blur gradient, FFT".to_string(),
            jacobi_params(ConvChoice::Fft, 0),
        ),
        (
            "narain",
            "narain",
            "projected gradient, step 1/L, periodic extension".to_string(),
            solver_params(SolverKind::Narain),
        ),
        (
            "admm",
            "admm",
            format!(
                "through Decomposer (objective of first and last iterate), ρ = {}·F, relaxation {}",
                defaults.admm_rho, defaults.admm_relaxation
            ),
            solver_params(SolverKind::Admm),
        ),
        (
            "linear",
            "linear",
            "linear blending (all-in-focus colour + depth)".to_string(),
            solver_params(SolverKind::Linear),
        ),
    ];
    for (label, same_as, note, params) in specs {
        let mut operator_s = Vec::new();
        let mut runner = None;
        for _ in 0..builds {
            let (r, t) = Runner::decomposer(&geom, params.clone())
                .with_context(|| format!("building {label}"))?;
            operator_s.push(t);
            runner = Some(r);
        }
        entries.push(Entry {
            label,
            runner: runner.expect("at least one build"),
            same_as,
            note,
            operator_s,
        });
    }
    {
        let mut operator_s = Vec::new();
        let mut runner = None;
        for _ in 0..builds {
            let (r, t) = Runner::raw_admm(&geom, defaults.admm_rho, defaults.admm_relaxation);
            operator_s.push(t);
            runner = Some(r);
        }
        entries.push(Entry {
            label: "admm-untracked",
            runner: runner.expect("at least one build"),
            // Objective tracking does not change the iterates.
            same_as: "admm-untracked",
            note: "admm::solve with track_objective = false (same iterates)".to_string(),
            operator_s,
        });
    }
    let jacobi_auto_backend = {
        let d = Decomposer::new(geom.clone(), jacobi_params(ConvChoice::Auto, 1))?;
        format!("{:?}", d.setup.backend).to_lowercase()
    };

    // 1. Timing table.
    let mut timing = time_all(&mut entries, &problem, &plan)?;
    for row in &timing {
        say(format!(
            "timing {:15} {:>9.3} ms/iter (rhs {:.3} ms, fixed {:.3} ms, operator {:.3} ms)",
            row.solver,
            row.per_iteration_s * 1e3,
            row.rhs_precompute_s * 1e3,
            row.fixed_s * 1e3,
            row.operator_precompute_s * 1e3
        ));
    }
    // 2. ADMM sweep (untracked runs; the iterates are those of the Decomposer).
    let mut admm_sweep = Vec::new();
    for &rho in &plan.rhos {
        for &relaxation in &plan.relaxations {
            let (mut runner, _) = Runner::raw_admm(&geom, rho, relaxation);
            for &n in &plan.sweep_iterations {
                let run = runner.run(&problem, n)?;
                admm_sweep.push(SweepRow {
                    rho,
                    relaxation,
                    iterations: n,
                    rmse: problem.error(&run.x),
                });
            }
        }
    }
    let score = |rho: Real, relaxation: Real| -> Vec<(usize, Real)> {
        admm_sweep
            .iter()
            .filter(|s| s.rho == rho && s.relaxation == relaxation)
            .map(|s| (s.iterations, s.rmse))
            .collect()
    };
    let (best_rho, best_relax) = plan
        .rhos
        .iter()
        .flat_map(|&r| plan.relaxations.iter().map(move |&a| (r, a)))
        .min_by(|a, b| {
            let sa: Real = score(a.0, a.1).iter().map(|v| v.1).sum();
            let sb: Real = score(b.0, b.1).iter().map(|v| v.1).sum();
            sa.total_cmp(&sb)
        })
        .expect("non-empty sweep");
    let default_rmse_at = {
        let mut v = score(defaults.admm_rho, defaults.admm_relaxation);
        if v.is_empty() {
            let (mut runner, _) =
                Runner::raw_admm(&geom, defaults.admm_rho, defaults.admm_relaxation);
            for &n in &plan.sweep_iterations {
                let run = runner.run(&problem, n)?;
                v.push((n, problem.error(&run.x)));
            }
        }
        v
    };
    let admm_recommended = AdmmChoice {
        rho: best_rho,
        relaxation: best_relax,
        rmse_at: score(best_rho, best_relax),
        default_rmse_at,
        criterion: format!(
            "lowest sum of RMSE at {:?} iterations",
            plan.sweep_iterations
        ),
    };
    say(format!(
        "admm sweep: best rho {best_rho}, relaxation {best_relax}"
    ));

    // Jacobi step-size sweep (α relative to Eq. 4.9's α̂; the strict bound is 2).
    let mut jacobi_alpha_sweep = Vec::new();
    for &a in &plan.alpha_rel_hats {
        for bg in [0usize, 1] {
            let params = SolveParams {
                alpha_rel_hat: a,
                ..jacobi_params(ConvChoice::Fft, bg)
            };
            let (mut runner, _) = Runner::decomposer(&geom, params)?;
            for &n in &plan.alpha_iterations {
                let run = runner.run(&problem, n)?;
                jacobi_alpha_sweep.push(JacobiSweepRow {
                    alpha_rel_hat: a,
                    blur_gradient_steps: bg,
                    iterations: n,
                    rmse: problem.error(&run.x),
                    stop: run.log.stop_reason,
                });
            }
        }
    }
    say("jacobi alpha sweep done".to_string());

    // The tuned ADMM: same cost per iteration as the untracked one.
    {
        let (runner, t) = Runner::raw_admm(&geom, best_rho, best_relax);
        let mut row = timing
            .iter()
            .find(|r| r.solver == "admm-untracked")
            .expect("timed")
            .clone();
        row.solver = "admm-tuned".to_string();
        row.operator_precompute_s = t;
        row.note = format!(
            "admm-untracked with the sweep's best ρ = {best_rho}·F, relaxation {best_relax} (timing of admm-untracked)"
        );
        timing.push(row);
        entries.push(Entry {
            label: "admm-tuned",
            runner,
            same_as: "admm-tuned",
            note: String::new(),
            operator_s: vec![t],
        });
    }

    let t_of = |label: &str| -> &TimingRow {
        timing
            .iter()
            .find(|r| r.solver == label)
            .expect("timed label")
    };

    let mut bench = Bench {
        problem: &problem,
        entries,
        cache: HashMap::new(),
    };
    // The ADMM iterates do not depend on objective tracking; share the runs (the
    // untracked runner is cheaper) and check that they agree once.
    {
        let n = 8;
        let (a, _, _) = bench.rmse_at("admm", n)?;
        let (b, _, _) = bench.rmse_at("admm-untracked", n)?;
        anyhow::ensure!(
            (a - b).abs() <= 1e-9 * a.max(1e-12),
            "tracked and untracked ADMM differ after {n} iterations: {a} vs {b}"
        );
        bench.entry("admm").same_as = "admm-untracked";
    }
    let zero_rmse = bench.rmse_at("jacobi", 0)?.0;

    // 3. Linear blending.
    let linear = {
        let (r, wall, _) = bench.rmse_at("linear", 1)?;
        let t = t_of("linear");
        CurvePoint {
            solver: "linear".to_string(),
            iterations: 0,
            seconds: t.rhs_precompute_s + t.per_iteration_s,
            measured_s: wall,
            rmse: r,
        }
    };
    say(format!("linear blending rmse {:.5}", linear.rmse));

    // Converged reference: ADMM with the recommended and the default setting, many
    // iterations; the lower error is the reference (their gap shows convergence).
    let mut converged_candidates = Vec::new();
    for (rho, relaxation) in [
        (best_rho, best_relax),
        (defaults.admm_rho, defaults.admm_relaxation),
    ] {
        if converged_candidates
            .iter()
            .any(|c: &Converged| c.rho == rho && c.relaxation == relaxation)
        {
            continue;
        }
        let (mut runner, _) = Runner::raw_admm(&geom, rho, relaxation);
        let run = runner.run(&problem, plan.converged_iterations)?;
        let c = Converged {
            solver: "admm".to_string(),
            iterations: run.log.iterations,
            rho,
            relaxation,
            rmse: problem.error(&run.x),
            last_step_rms: run.log.step_rms.last().copied().unwrap_or(0.0),
            seconds: run.wall_s,
        };
        say(format!(
            "converged: admm rho {rho} relaxation {relaxation}, {} iterations, rmse {:.5}, last step {:.2e}",
            c.iterations, c.rmse, c.last_step_rms
        ));
        converged_candidates.push(c);
    }
    let converged = converged_candidates
        .iter()
        .min_by(|a, b| a.rmse.total_cmp(&b.rmse))
        .expect("candidates")
        .clone();

    // 4. Error-vs-time curves.
    let mut curves = Vec::new();
    for label in [
        "jacobi",
        "jacobi-nobg",
        "narain",
        "admm",
        "admm-untracked",
        "admm-tuned",
    ] {
        let t = t_of(label);
        let (rhs, per) = (t.rhs_precompute_s, t.per_iteration_s);
        for &n in &plan.counts {
            let (r, wall, _) = bench.rmse_at(label, n)?;
            curves.push(CurvePoint {
                solver: label.to_string(),
                iterations: n,
                seconds: rhs + n as Real * per,
                measured_s: wall,
                rmse: r,
            });
        }
        let last = curves.last().expect("counts are non-empty");
        say(format!(
            "curve {label}: rmse {:.5} at {} iterations",
            last.rmse, last.iterations
        ));
    }

    // Safety cap on iteration counts derived from timings (a wildly wrong timing
    // must not start billions of iterations).
    let cap = 4 * plan.counts.last().copied().unwrap_or(1024);
    // 5. Equal time at the budget (iterations only; precompute excluded).
    let mut rows = Vec::new();
    for label in [
        "jacobi",
        "jacobi-direct",
        "jacobi-nobg",
        "narain",
        "admm",
        "admm-untracked",
        "admm-tuned",
    ] {
        let t = t_of(label).clone();
        let n = ((plan.budget_s / t.per_iteration_s).floor() as usize).min(cap);
        let n_rhs = (((plan.budget_s - t.rhs_precompute_s - t.fixed_s).max(0.0)
            / t.per_iteration_s)
            .floor() as usize)
            .min(cap);
        let at = |b: &mut Bench, n: usize| -> anyhow::Result<Option<Real>> {
            Ok(if n == 0 {
                None
            } else {
                Some(b.rmse_at(label, n)?.0)
            })
        };
        let rmse = at(&mut bench, n)?;
        let rmse_incl_rhs = at(&mut bench, n_rhs)?;
        rows.push(EqualTimeRow {
            solver: label.to_string(),
            per_iteration_s: t.per_iteration_s,
            iterations: n,
            rmse,
            iterations_incl_rhs: n_rhs,
            rmse_incl_rhs,
            rmse_over_converged: rmse.map(|r| r / converged.rmse),
        });
    }
    let jacobi8_rmse = bench.rmse_at("jacobi", 8)?.0;
    let equal_time = EqualTime {
        budget_s: plan.budget_s,
        rows,
        linear_rmse: linear.rmse,
        linear_s: linear.seconds,
        jacobi8_rmse,
        jacobi8_beats_linear: jacobi8_rmse < linear.rmse,
    };

    // 6. Stretch: what each solver reaches in the time of 8 Jacobi iterations.
    let jacobi8_seconds = 8.0 * t_of("jacobi").per_iteration_s;
    let mut srows = Vec::new();
    for label in [
        "jacobi",
        "jacobi-direct",
        "jacobi-nobg",
        "narain",
        "admm",
        "admm-untracked",
        "admm-tuned",
    ] {
        let per = t_of(label).per_iteration_s;
        let n = ((jacobi8_seconds * (1.0 + 1e-9) / per).floor() as usize).min(cap);
        let r = bench.rmse_at(label, n)?.0;
        srows.push(StretchRow {
            solver: label.to_string(),
            iterations: n,
            rmse: r,
            rmse_over_converged: r / converged.rmse,
            within_10pct: r <= 1.1 * converged.rmse,
        });
    }
    let best = srows
        .iter()
        .min_by(|a, b| a.rmse.total_cmp(&b.rmse))
        .expect("rows");
    let stretch = Stretch {
        jacobi8_seconds,
        converged_rmse: converged.rmse,
        best: best.solver.clone(),
        best_within_10pct: best.within_10pct,
        rows: srows.clone(),
    };

    let config = BenchConfig {
        size: plan.size,
        quick: opts.quick,
        repeats: plan.repeats,
        channel: "green".to_string(),
        displays: geom.displays.clone(),
        focal: geom.focal.clone(),
        ground_truth_depths: problem.gt_depths.clone(),
        pupil_mm: geom.pupil_m * 1e3,
        fov_x_deg: geom.fov_x_deg,
        pad_px: geom.pad(),
        max_blur_radius_px: geom.max_radius_px(&problem.gt_depths),
        border_px: problem.border,
        jacobi_auto_backend,
        timing_iterations: plan.timing_iterations,
        direct_timing_iterations: plan.direct_timing_iterations,
        iteration_counts: plan.counts.clone(),
        converged_iterations: plan.converged_iterations,
        budget_s: plan.budget_s,
        default_admm_rho: defaults.admm_rho,
        default_admm_relaxation: defaults.admm_relaxation,
        zero_rmse,
    };
    let mut report = BenchReport {
        machine,
        config,
        synthesis_s,
        timing,
        linear,
        curves,
        converged,
        converged_candidates,
        admm_sweep,
        admm_recommended,
        jacobi_alpha_sweep,
        equal_time,
        stretch,
        observations: Vec::new(),
        files: Vec::new(),
        total_s: 0.0,
    };
    report.observations = observations(&report);
    write_files(&mut report, opts, t_start)?;
    say(format!(
        "wrote {} files into {}",
        report.files.len(),
        opts.out_dir.display()
    ));
    Ok(report)
}

fn curve<'r>(r: &'r BenchReport, label: &str) -> Vec<&'r CurvePoint> {
    r.curves.iter().filter(|c| c.solver == label).collect()
}

fn rmse_of(r: &BenchReport, label: &str, n: usize) -> Option<Real> {
    r.curves
        .iter()
        .find(|c| c.solver == label && c.iterations == n)
        .map(|c| c.rmse)
}

/// First iteration count of the curve within `factor` of the converged RMSE.
fn first_within<'r>(r: &'r BenchReport, label: &str, factor: Real) -> Option<&'r CurvePoint> {
    curve(r, label)
        .into_iter()
        .find(|c| c.rmse <= factor * r.converged.rmse)
}

fn observations(r: &BenchReport) -> Vec<String> {
    let mut o = Vec::new();
    let c = r.converged.rmse;
    {
        let pairs: Vec<String> = r
            .config
            .iteration_counts
            .iter()
            .take(6)
            .filter_map(|&n| {
                let bg = rmse_of(r, "jacobi", n)?;
                let plain = rmse_of(r, "jacobi-nobg", n)?;
                Some(format!(
                    "{n}: {bg:.4} vs {plain:.4}{}",
                    if bg < plain { " (better)" } else { " (worse)" }
                ))
            })
            .collect();
        o.push(format!(
            "Blur gradient (Fig. 4.12), RMSE with vs without after n iterations — {}.",
            pairs.join("; ")
        ));
    }
    // Iterations to reach a given error, with and without blur gradient (interpolated
    // on log-log axes between the measured counts).
    if let Some(p) = curve(r, "jacobi").iter().find(|p| p.iterations == 8) {
        let target = p.rmse;
        let nobg = curve(r, "jacobi-nobg");
        if let Some(k) = nobg.iter().position(|q| q.rmse <= target) {
            let n = if k == 0 {
                nobg[0].iterations as Real
            } else {
                let (a, b) = (nobg[k - 1], nobg[k]);
                let t = (a.rmse.ln() - target.ln()) / (a.rmse.ln() - b.rmse.ln());
                ((a.iterations as Real).ln()
                    + t * ((b.iterations as Real).ln() - (a.iterations as Real).ln()))
                .exp()
            };
            o.push(format!(
                "Jacobi without blur gradient needs ≈{n:.0} iterations to reach the RMSE of 8 with it ({:.1}× as many; the thesis reports 2–4×{}).",
                n / 8.0,
                if n < 8.0 { ": here the blur-gradient start slows Jacobi down" } else { "" }
            ));
        } else {
            o.push(
                "Jacobi without blur gradient never reaches the RMSE of 8 iterations with it in the measured counts."
                    .to_string(),
            );
        }
    }
    for label in ["jacobi", "jacobi-nobg", "narain", "admm", "admm-tuned"] {
        match first_within(r, label, 1.1) {
            Some(p) => o.push(format!(
                "{label}: within 10% of the converged RMSE ({c:.4}) after {} iterations ({:.3} s).",
                p.iterations, p.seconds
            )),
            None => {
                let last = curve(r, label).last().map(|p| (p.iterations, p.rmse));
                if let Some((n, e)) = last {
                    o.push(format!(
                        "{label}: not within 10% of the converged RMSE ({c:.4}) in {n} iterations (RMSE {e:.4})."
                    ));
                }
            }
        }
    }
    for bg in [1usize, 0] {
        let at = |a: Real, n: usize| {
            r.jacobi_alpha_sweep
                .iter()
                .find(|x| x.alpha_rel_hat == a && x.blur_gradient_steps == bg && x.iterations == n)
                .map(|x| x.rmse)
        };
        let n = 8;
        let best = r
            .jacobi_alpha_sweep
            .iter()
            .filter(|x| x.blur_gradient_steps == bg && x.iterations == n)
            .min_by(|a, b| a.rmse.total_cmp(&b.rmse));
        if let (Some(best), Some(def)) = (best, at(0.75, n)) {
            o.push(format!(
                "Jacobi step ({} blur gradient): after {n} iterations α = {}·α̂ gives {:.4} vs {def:.4} at the default 0.75·α̂.",
                if bg > 0 { "with" } else { "without" },
                best.alpha_rel_hat,
                best.rmse
            ));
        }
    }
    if let Some(t) = r.timing.iter().find(|t| t.solver == "jacobi") {
        let plain_fixed = r
            .timing
            .iter()
            .find(|t| t.solver == "jacobi-nobg")
            .map_or(0.0, |t| t.fixed_s);
        if t.fixed_s > plain_fixed + 2.0 * t.per_iteration_s {
            o.push(format!(
                "Jacobi with blur gradient has a fixed cost of {} per solve (≈{:.0} iterations; without: {}): \
                 `solve_channel` retargets the blur-gradient system after its precompute timer, so it counts as \
                 iteration time.",
                ms(t.fixed_s),
                t.fixed_s / t.per_iteration_s,
                r.timing
                    .iter()
                    .find(|t| t.solver == "jacobi-nobg")
                    .map_or("–".to_string(), |t| ms(t.fixed_s))
            ));
        }
    }
    let per = |l: &str| {
        r.timing
            .iter()
            .find(|t| t.solver == l)
            .map(|t| t.per_iteration_s)
    };
    if let (Some(j), Some(n)) = (per("jacobi"), per("narain")) {
        o.push(format!(
            "Narain costs {:.2}× a Jacobi iteration here (both two FFTs per display; the thesis' 1-vs-8 came from GPU direct convolutions against FFTs).",
            n / j
        ));
    }
    if let (Some(j), Some(d)) = (per("jacobi"), per("jacobi-direct")) {
        o.push(format!(
            "Direct convolutions cost {:.2}× the FFT backend per Jacobi iteration at {}×{} (auto picks {}).",
            d / j,
            r.config.size,
            r.config.size,
            r.config.jacobi_auto_backend
        ));
    }
    if let (Some(a), Some(u)) = (per("admm"), per("admm-untracked")) {
        o.push(format!(
            "Objective tracking makes an ADMM iteration {:.2}× as expensive ({:.2} vs {:.2} ms).",
            a / u,
            a * 1e3,
            u * 1e3
        ));
    }
    let et = &r.equal_time;
    o.push(format!(
        "8 Jacobi iterations: RMSE {:.4} vs linear blending {:.4} ({}).",
        et.jacobi8_rmse,
        et.linear_rmse,
        if et.jacobi8_beats_linear {
            "Jacobi wins"
        } else {
            "linear blending wins"
        }
    ));
    let st = &r.stretch;
    o.push(format!(
        "In the time of 8 Jacobi iterations ({:.1} ms) the best is {} at {:.1}% of the converged RMSE ({}).",
        st.jacobi8_seconds * 1e3,
        st.best,
        100.0 * st.rows.iter().find(|s| s.solver == st.best).map_or(Real::NAN, |s| s.rmse_over_converged),
        if st.best_within_10pct {
            "within 10%"
        } else {
            "not within 10%"
        }
    ));
    if let Some(n) = curve(r, "narain").last() {
        if let Some(j) = rmse_of(r, "jacobi", n.iterations) {
            o.push(format!(
                "After {} iterations Narain reaches {:.4} and Jacobi {:.4} (Narain uses a periodic extension, a slightly different objective near the borders).",
                n.iterations, n.rmse, j
            ));
        }
    }
    o
}

fn write_files(
    report: &mut BenchReport,
    opts: &BenchOptions,
    t_start: Instant,
) -> anyhow::Result<()> {
    let dir = &opts.out_dir;
    let mut out = crate::common::OutFiles::new(dir)?;
    let mut put = |name: &str, bytes: &[u8]| out.put(name, bytes);
    let mut csv = String::from("solver,iterations,seconds,rmse\n");
    let l = &report.linear;
    writeln!(
        csv,
        "linear,{},{:.6e},{:.6e}",
        l.iterations, l.seconds, l.rmse
    )?;
    for c in &report.curves {
        writeln!(
            csv,
            "{},{},{:.6e},{:.6e}",
            c.solver, c.iterations, c.seconds, c.rmse
        )?;
    }
    writeln!(
        csv,
        "converged-{},{},{:.6e},{:.6e}",
        report.converged.solver,
        report.converged.iterations,
        report.converged.seconds,
        report.converged.rmse
    )?;
    put("decompose_curves.csv", csv.as_bytes())?;

    let mut csv = String::from(
        "solver,backend,operator_precompute_s,rhs_precompute_s,fixed_s,per_iteration_s,per_iteration_min_s,per_iteration_max_s,per_iteration_naive_s,timed_iterations,repeats\n",
    );
    for t in &report.timing {
        writeln!(
            csv,
            "{},{},{:.6e},{:.6e},{:.6e},{:.6e},{:.6e},{:.6e},{:.6e},{},{}",
            t.solver,
            t.backend,
            t.operator_precompute_s,
            t.rhs_precompute_s,
            t.fixed_s,
            t.per_iteration_s,
            t.per_iteration_min_s,
            t.per_iteration_max_s,
            t.per_iteration_naive_s,
            t.timed_iterations,
            t.repeats
        )?;
    }
    put("decompose_timing.csv", csv.as_bytes())?;

    let mut csv = String::from("rho,relaxation,iterations,rmse\n");
    for s in &report.admm_sweep {
        writeln!(
            csv,
            "{},{},{},{:.6e}",
            s.rho, s.relaxation, s.iterations, s.rmse
        )?;
    }
    put("decompose_admm_sweep.csv", csv.as_bytes())?;

    out.plot("decompose_error_vs_time.png", &error_plot(report))?;
    out.summary("decompose_summary.json", report, |r, files| {
        r.files = files;
        r.total_s = t_start.elapsed().as_secs_f64();
    })
}

/// RMSE against time, log-log, one series per solver setting.
pub fn error_plot(r: &BenchReport) -> LinePlot {
    let mut p = LinePlot::new(
        &format!(
            "decompose: error vs time ({}x{}, green channel, D=3, F=12, {} threads)",
            r.config.size, r.config.size, r.machine.rayon_threads
        ),
        "seconds per channel (rhs precompute + iterations x time per iteration)",
        "mean RMSE over 23 depths",
    );
    p.log_x = true;
    p.log_y = true;
    let styles: [(&str, &str, usize, Marker, bool); 6] = [
        ("jacobi", "jacobi + blur gradient", 0, Marker::Circle, false),
        (
            "jacobi-nobg",
            "jacobi, no blur gradient",
            1,
            Marker::Square,
            false,
        ),
        ("narain", "narain", 2, Marker::Triangle, false),
        ("admm", "admm (Decomposer)", 3, Marker::Diamond, false),
        (
            "admm-untracked",
            "admm (admm::solve directly)",
            4,
            Marker::Diamond,
            true,
        ),
        (
            "admm-tuned",
            "admm, tuned rho (no tracking)",
            6,
            Marker::Circle,
            true,
        ),
    ];
    let mut xs: Vec<Real> = vec![r.linear.seconds];
    for (label, name, color, marker, dashed) in styles {
        let pts: Vec<(Real, Real)> = curve(r, label)
            .iter()
            .map(|c| (c.seconds, c.rmse))
            .collect();
        xs.extend(pts.iter().map(|q| q.0));
        p.series.push(
            Series::new(name, PALETTE[color], pts)
                .marker(marker)
                .dashed(dashed),
        );
    }
    let (lo, hi) = xs
        .iter()
        .filter(|v| **v > 0.0)
        .fold((Real::INFINITY, 0.0 as Real), |(a, b), &v| {
            (a.min(v), b.max(v))
        });
    p.series.push(
        Series::new(
            &format!("linear blending ({:.4})", r.linear.rmse),
            PALETTE[5],
            vec![(lo, r.linear.rmse), (hi, r.linear.rmse)],
        )
        .marker(Marker::None)
        .dashed(true),
    );
    p.series.push(
        Series::new("", PALETTE[5], vec![(r.linear.seconds, r.linear.rmse)]).marker(Marker::Cross),
    );
    p.series.push(
        Series::new(
            &format!(
                "converged: admm x{} ({:.4})",
                r.converged.iterations, r.converged.rmse
            ),
            PALETTE[7],
            vec![(lo, r.converged.rmse), (hi, r.converged.rmse)],
        )
        .marker(Marker::None)
        .dashed(true),
    );
    p
}

fn ms(s: Real) -> String {
    if s >= 1.0 {
        format!("{:.2} s", s)
    } else if s >= 0.01 {
        format!("{:.1} ms", s * 1e3)
    } else {
        format!("{:.3} ms", s * 1e3)
    }
}

/// Markdown tables of a report, for `docs/BENCHMARKS.md`.
pub fn markdown(r: &BenchReport) -> String {
    let mut s = String::new();
    let c = &r.config;
    let _ = writeln!(
        s,
        "### Decompose (`iterfx-bench decompose{}`)\n",
        if c.quick { " --quick" } else { "" }
    );
    let _ = writeln!(s, "Machine: {}.\n", r.machine.one_line());
    let _ = writeln!(
        s,
        "Scene: embedded layered RGB-D scene, {}×{}, {} channel; displays {:?} D; F = {} focal slices over [0.6, 1.8] D; pupil {} mm; field of view {}°. \
         Error: mean over {} uniform depths of the RMSE against the synthesised ground truth, border {} px removed \
         (max blur radius {:.2} px, pad {} px). All-black displays: RMSE {:.4}. Times are per colour channel, \
         medians of {} repeats; synthesis of input + ground truth took {}.\n",
        c.size,
        c.size,
        c.channel,
        c.displays,
        c.focal.len(),
        c.pupil_mm,
        c.fov_x_deg,
        c.ground_truth_depths.len(),
        c.border_px,
        c.max_blur_radius_px,
        c.pad_px,
        c.zero_rmse,
        c.repeats,
        ms(r.synthesis_s)
    );

    let _ = writeln!(s, "#### Timing\n");
    let _ = writeln!(
        s,
        "| solver | backend | operator precompute | rhs precompute / channel | fixed cost / solve | per iteration (fastest) | min – max | t(n)/n | setting |"
    );
    let _ = writeln!(s, "|---|---|---:|---:|---:|---:|---:|---:|---|");
    for t in &r.timing {
        let (per, range, naive) = if t.timed_iterations == 0 {
            (
                format!("{} (whole solve)", ms(t.per_iteration_s)),
                "".to_string(),
                "".to_string(),
            )
        } else {
            (
                ms(t.per_iteration_s),
                format!(
                    "{} – {}",
                    ms(t.per_iteration_min_s),
                    ms(t.per_iteration_max_s)
                ),
                ms(t.per_iteration_naive_s),
            )
        };
        let _ = writeln!(
            s,
            "| {} | {}{} | {} | {} | {} | {} | {} | {} | {} |",
            t.solver,
            t.backend,
            t.torus
                .map_or(String::new(), |(w, h)| format!(" ({w}×{h} torus)")),
            ms(t.operator_precompute_s),
            ms(t.rhs_precompute_s),
            ms(t.fixed_s),
            per,
            range,
            naive,
            t.note
        );
    }
    let _ = writeln!(
        s,
        "\nPer iteration = the fastest of {} repeats of t(2n) / 2n with n = {} (Jacobi direct: {}), t the \
         solver's iterate time (on this shared VM noise only adds time; fixed per-solve costs such as the final \
         objective are amortised over the 2n iterations); min – max over the repeats; t(n)/n is the median naive \
         time at n; fixed cost = 2 · min t(n) − min t(2n) (a noisy estimate). Curve times are rhs + iterations × \
         per iteration; equal-time budgets count iterations only, as the thesis does.\n",
        c.repeats,
        c.timing_iterations,
        c.direct_timing_iterations
    );

    let et = &r.equal_time;
    let _ = writeln!(
        s,
        "#### Equal time: {} per channel (Table 4.2, §4.6.2; precompute excluded)\n",
        ms(et.budget_s)
    );
    let _ = writeln!(
        s,
        "| solver | per iteration | iterations in budget | RMSE | / converged | iterations incl. rhs | RMSE incl. rhs |"
    );
    let _ = writeln!(s, "|---|---:|---:|---:|---:|---:|---:|");
    let opt = |v: Option<Real>| v.map_or("–".to_string(), |v| format!("{v:.4}"));
    for row in &et.rows {
        let _ = writeln!(
            s,
            "| {} | {} | {} | {} | {} | {} | {} |",
            row.solver,
            ms(row.per_iteration_s),
            row.iterations,
            opt(row.rmse),
            row.rmse_over_converged
                .map_or("–".to_string(), |v| format!("{v:.3}")),
            row.iterations_incl_rhs,
            opt(row.rmse_incl_rhs)
        );
    }
    let _ = writeln!(
        s,
        "| linear blending | – | – | {:.4} | {:.3} | – | – |",
        et.linear_rmse,
        et.linear_rmse / r.converged.rmse
    );
    let _ = writeln!(
        s,
        "| converged (admm ×{}, ρ = {}, relaxation {}) | – | – | {:.4} | 1 | – | – |",
        r.converged.iterations, r.converged.rho, r.converged.relaxation, r.converged.rmse
    );
    let _ = writeln!(
        s,
        "\n8 Jacobi iterations (blur gradient): RMSE {:.4}; linear blending {:.4} → {}.\n",
        et.jacobi8_rmse,
        et.linear_rmse,
        if et.jacobi8_beats_linear {
            "Jacobi beats linear blending"
        } else {
            "linear blending is better"
        }
    );

    let st = &r.stretch;
    let _ = writeln!(
        s,
        "#### In the time of 8 Jacobi iterations ({})\n",
        ms(st.jacobi8_seconds)
    );
    let _ = writeln!(
        s,
        "| solver | iterations | RMSE | / converged | within 10% |"
    );
    let _ = writeln!(s, "|---|---:|---:|---:|---|");
    for row in &st.rows {
        let _ = writeln!(
            s,
            "| {} | {} | {:.4} | {:.3} | {} |",
            row.solver,
            row.iterations,
            row.rmse,
            row.rmse_over_converged,
            if row.within_10pct { "yes" } else { "no" }
        );
    }
    let _ = writeln!(
        s,
        "\nBest: {} ({}within 10% of the converged {:.4}).\n",
        st.best,
        if st.best_within_10pct { "" } else { "not " },
        st.converged_rmse
    );

    let _ = writeln!(
        s,
        "#### Error against iterations (RMSE, time in parentheses)\n"
    );
    let labels = [
        "jacobi",
        "jacobi-nobg",
        "narain",
        "admm",
        "admm-untracked",
        "admm-tuned",
    ];
    let _ = writeln!(
        s,
        "| iterations | jacobi + blur gradient | jacobi, no blur gradient | narain | admm (Decomposer) | admm (admm::solve) | admm, tuned ρ (untracked time) |"
    );
    let _ = writeln!(s, "|---:|---:|---:|---:|---:|---:|---:|");
    for &n in &c.iteration_counts {
        let mut line = format!("| {n} |");
        for l in labels {
            match r.curves.iter().find(|p| p.solver == l && p.iterations == n) {
                Some(p) if l == "admm-untracked" => {
                    let _ = write!(line, " ({}) |", ms(p.seconds));
                }
                Some(p) => {
                    let _ = write!(line, " {:.4} ({}) |", p.rmse, ms(p.seconds));
                }
                None => line.push_str(" – |"),
            }
        }
        let _ = writeln!(s, "{line}");
    }
    let _ = writeln!(
        s,
        "\nLinear blending: {:.4} in {}. Converged (admm ×{}): {:.4}, last step RMS {:.1e}. \
         Files: `decompose_curves.csv`, `decompose_timing.csv`, `decompose_admm_sweep.csv`, \
         `decompose_summary.json`, `decompose_error_vs_time.png`.\n",
        r.linear.rmse,
        ms(r.linear.seconds),
        r.converged.iterations,
        r.converged.rmse,
        r.converged.last_step_rms
    );

    let _ = writeln!(
        s,
        "#### ADMM ρ / relaxation sweep (RMSE; ρ is multiplied by F = {})\n",
        c.focal.len()
    );
    let iters: Vec<usize> = {
        let mut v: Vec<usize> = r.admm_sweep.iter().map(|x| x.iterations).collect();
        v.sort();
        v.dedup();
        v
    };
    let mut relaxes: Vec<Real> = r.admm_sweep.iter().map(|x| x.relaxation).collect();
    relaxes.sort_by(|a, b| a.total_cmp(b));
    relaxes.dedup();
    let mut rhos: Vec<Real> = r.admm_sweep.iter().map(|x| x.rho).collect();
    rhos.sort_by(|a, b| a.total_cmp(b));
    rhos.dedup();
    let mut head = "| admm_rho |".to_string();
    let mut rule = "|---:|".to_string();
    for a in &relaxes {
        for n in &iters {
            let _ = write!(head, " relax {a}, {n} it |");
            rule.push_str("---:|");
        }
    }
    let _ = writeln!(s, "{head}\n{rule}");
    for rho in &rhos {
        let mut line = format!("| {rho} |");
        for a in &relaxes {
            for n in &iters {
                match r
                    .admm_sweep
                    .iter()
                    .find(|x| x.rho == *rho && x.relaxation == *a && x.iterations == *n)
                {
                    Some(x) => {
                        let mark = if *rho == r.admm_recommended.rho
                            && *a == r.admm_recommended.relaxation
                        {
                            "**"
                        } else {
                            ""
                        };
                        let _ = write!(line, " {mark}{:.4}{mark} |", x.rmse);
                    }
                    None => line.push_str(" – |"),
                }
            }
        }
        let _ = writeln!(s, "{line}");
    }
    let ar = &r.admm_recommended;
    let _ = writeln!(
        s,
        "\nRecommended: admm_rho = {}, relaxation = {} ({}): {:?}; current default (ρ = {}, relaxation {}): {:?}.\n",
        ar.rho,
        ar.relaxation,
        ar.criterion,
        ar.rmse_at.iter().map(|(n, e)| format!("{n} it {e:.4}")).collect::<Vec<_>>(),
        c.default_admm_rho,
        c.default_admm_relaxation,
        ar.default_rmse_at.iter().map(|(n, e)| format!("{n} it {e:.4}")).collect::<Vec<_>>()
    );

    let _ = writeln!(
        s,
        "#### Jacobi step-size sweep (RMSE; α = alpha_rel_hat · α̂, strict bound 2)\n"
    );
    let mut its: Vec<usize> = r.jacobi_alpha_sweep.iter().map(|x| x.iterations).collect();
    its.sort();
    its.dedup();
    let mut alphas: Vec<Real> = r
        .jacobi_alpha_sweep
        .iter()
        .map(|x| x.alpha_rel_hat)
        .collect();
    alphas.sort_by(|a, b| a.total_cmp(b));
    alphas.dedup();
    let mut head = "| alpha_rel_hat |".to_string();
    let mut rule = "|---:|".to_string();
    for bg in [1usize, 0] {
        for n in &its {
            let _ = write!(head, " {} bg, {n} it |", if bg > 0 { "with" } else { "no" });
            rule.push_str("---:|");
        }
    }
    let _ = writeln!(s, "{head}\n{rule}");
    for a in &alphas {
        let mut line = format!("| {a} |");
        for bg in [1usize, 0] {
            for n in &its {
                match r.jacobi_alpha_sweep.iter().find(|x| {
                    x.alpha_rel_hat == *a && x.blur_gradient_steps == bg && x.iterations == *n
                }) {
                    Some(x) => {
                        let flag = if x.stop == StopReason::Diverged {
                            " (diverged)"
                        } else {
                            ""
                        };
                        let _ = write!(line, " {:.4}{flag} |", x.rmse);
                    }
                    None => line.push_str(" – |"),
                }
            }
        }
        let _ = writeln!(s, "{line}");
    }
    let _ = writeln!(s);

    let _ = writeln!(s, "#### Observations\n");
    for o in &r.observations {
        let _ = writeln!(s, "- {o}");
    }
    let _ = writeln!(
        s,
        "\n![decompose error vs time](decompose_error_vs_time.png)"
    );
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quick_bench_is_mathematically_sane() {
        let dir = tempfile::tempdir().unwrap();
        let opts = BenchOptions {
            out_dir: dir.path().join("out"),
            quick: true,
            repeats: 1,
            ..BenchOptions::default()
        };
        let r = run(&opts).unwrap();
        assert_eq!(r.config.size, 128);
        for f in [
            "decompose_curves.csv",
            "decompose_timing.csv",
            "decompose_admm_sweep.csv",
            "decompose_summary.json",
            "decompose_error_vs_time.png",
        ] {
            let p = opts.out_dir.join(f);
            assert!(p.is_file(), "{f} missing");
            assert!(std::fs::metadata(&p).unwrap().len() > 50, "{f} too small");
        }
        let csv = std::fs::read_to_string(opts.out_dir.join("decompose_curves.csv")).unwrap();
        assert!(csv.starts_with("solver,iterations,seconds,rmse\n"));
        assert!(csv.lines().count() > 20);
        let png = iterfx::io::image::read_image(&opts.out_dir.join("decompose_error_vs_time.png"))
            .unwrap();
        assert_eq!((png.width, png.height), (1200, 800));

        // Jacobi's error decreases over the first iteration counts.
        for label in ["jacobi", "jacobi-nobg"] {
            let e: Vec<Real> = curve(&r, label).iter().map(|c| c.rmse).collect();
            for k in 0..4 {
                assert!(e[k + 1] <= e[k] * (1.0 + 1e-9), "{label}: {e:?}");
            }
        }
        // Every iterative solver ends far below the all-black error.
        for label in ["jacobi", "jacobi-nobg", "narain", "admm"] {
            let last = curve(&r, label).last().unwrap().rmse;
            assert!(last < 0.5 * r.config.zero_rmse, "{label}: {last}");
        }
        // Blur gradient helps the first iteration (thesis Fig. 4.12). On this scene the
        // margin is small (≈1% at 128² and 512²), and from 2 iterations on the plain
        // start is better at 512², so only the first iteration is asserted.
        let bg = rmse_of(&r, "jacobi", 1).unwrap();
        let plain = rmse_of(&r, "jacobi-nobg", 1).unwrap();
        assert!(bg < plain, "blur gradient {bg} vs plain {plain}");
        // The converged reference is (up to a small tolerance) the best of all.
        let c = r.converged.rmse;
        let eps = 2e-3 * c.max(1e-3);
        assert!(c <= r.linear.rmse + eps, "{c} vs linear {}", r.linear.rmse);
        for p in &r.curves {
            assert!(
                c <= p.rmse + eps,
                "{c} vs {} at {}: {}",
                p.solver,
                p.iterations,
                p.rmse
            );
        }
        // Jacobi's direct and FFT backends produce the same iterates.
        let same: Vec<&StretchRow> = r
            .stretch
            .rows
            .iter()
            .filter(|s| s.solver.starts_with("jacobi") && s.solver != "jacobi-nobg")
            .collect();
        if same[0].iterations == same[1].iterations {
            assert!((same[0].rmse - same[1].rmse).abs() < 1e-9);
        }
        // Below the strict bound 2α̂ projected Jacobi is a descent method: no divergence.
        assert!(!r.jacobi_alpha_sweep.is_empty());
        for x in &r.jacobi_alpha_sweep {
            assert!(
                x.alpha_rel_hat >= 2.0 || x.stop != StopReason::Diverged,
                "{x:?}"
            );
        }
        // Times are positive and consistent.
        for t in &r.timing {
            assert!(t.per_iteration_s > 0.0 && t.per_iteration_min_s <= t.per_iteration_max_s);
        }
        let md = markdown(&r);
        assert!(md.contains("| jacobi |") && md.contains("Equal time"));
    }

    /// The full benchmark (minutes): `cargo test --release -p iterfx-bench --lib decompose::tests::full -- --ignored --nocapture`
    /// writes into `$ITERFX_BENCH_OUT` (default `/tmp/bench_out`) and prints the markdown.
    #[test]
    #[ignore]
    fn full() {
        let out = std::env::var("ITERFX_BENCH_OUT").unwrap_or_else(|_| "/tmp/bench_out".into());
        let size = std::env::var("ITERFX_BENCH_SIZE")
            .ok()
            .and_then(|s| s.parse().ok())
            .unwrap_or(512);
        let opts = BenchOptions {
            size,
            out_dir: PathBuf::from(&out),
            ..BenchOptions::default()
        };
        let r = run(&opts).unwrap();
        let md = markdown(&r);
        std::fs::write(PathBuf::from(&out).join("decompose.md"), &md).unwrap();
        println!("{md}");
    }
}

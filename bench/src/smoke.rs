//! `iterfx-bench smoke`: the speed–accuracy table of the smoke solver on a 2D plume.
//!
//! Three measurements, all single-threaded (a dedicated 1-thread rayon pool; every output
//! except the timings is the same at any thread count):
//!
//! 1. **Gauss–Seidel sweeps vs projection residual** ([`SweepRow`]): the plume is run for a
//!    few frames at φ = 1/2 and φ = 1/4; the buoyancy of its particles at that moment is one
//!    fixed right-hand side. It is projected with 1, 2, 3, 5, 10, 20, 50, 100 sweeps from zero
//!    (cold) and from the simulation's previous force coefficients (warm, as the time loop
//!    does), and compared with a converged solve of the same system: relative residual
//!    ‖BᵀB c − rhs‖/‖rhs‖ (active bases), relative L² velocity error on a sample grid, time
//!    per projection.
//! 2. **Projection of one force field onto each model** ([`ProjectionRow`]): the buoyancy
//!    of one fixed particle set (the reference run's particles at the last frame) projected
//!    onto every model (all bases active) with 10 sweeps and to convergence, against the
//!    converged projection onto the reference model (φ = 1/4, one more level than the finest
//!    tested). This is the clean measure of representational accuracy: no time integration,
//!    so no chaotic divergence between runs.
//! 3. **Full runs** ([`RunRow`]): the same scene with φ ∈ {1/2, 1/4} × levels 1–3 against a
//!    reference run with φ = 1/4 and 4 levels, a short horizon (12 frames = 0.5 s) so that
//!    the runs have not diverged chaotically: velocity error against the reference run at
//!    the last frame, particle offset against the reference's particles of the same id, and
//!    time per frame by stage. (A 4-level test set would need a 5-level reference: its
//!    interaction set-up alone takes > 2 minutes here, beyond the bench's budget.)
//!
//! Every model is built once (one interaction dictionary shared by all, the reference
//! first) and used for its run, then with all bases active for the projection study; the
//! sweep study uses the state of the 3-level runs at their last frame.
//!
//! Files (prefix `smoke_`): `smoke_gs_sweeps.csv`, `smoke_projection.csv`, `smoke_runs.csv`,
//! `smoke_error_vs_time.png`, `smoke_gs_sweeps.png`, `smoke_summary.json`.

use crate::common::load_average;
use crate::common::{median, MachineInfo};
use crate::plot::{LinePlot, Marker, Series, PALETTE};
use anyhow::anyhow;
use iterfx::geom::V3;
use iterfx::math::Real;
use iterfx::smoke::basis::analytic::Tiling;
use iterfx::smoke::model::cascade::CascadeParams;
use iterfx::smoke::model::factory::SIM_CELLS;
use iterfx::smoke::model::interactions_2d::Dictionary;
use iterfx::smoke::model::lattice_2d::LatticeSpec;
use iterfx::smoke::model::projection::{Blocks, GsParams, Solver};
use iterfx::smoke::model::reduced_2d::Model2;
use iterfx::smoke::model::transport::Method;
use iterfx::smoke::model::{ForceSample, Model};
use iterfx::smoke::sim::scene::Scene;
use iterfx::smoke::sim::{divergence, FrameStats, Sim, StageTimes};
use serde::Serialize;
use std::collections::HashMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// What to run (the 2D and the 3D smoke bench alike).
#[derive(Clone, Debug)]
pub struct BenchOptions {
    pub out_dir: PathBuf,
    /// Seconds instead of minutes. 2D: levels 1–2 (reference 3), 4 frames, a coarse grid;
    /// 3D: 1 level, 3 frames, a handful of rows.
    pub quick: bool,
    /// Timed repeats of each projection of the solver study (the median is reported).
    pub repeats: usize,
}

impl Default for BenchOptions {
    fn default() -> Self {
        BenchOptions {
            out_dir: PathBuf::from("docs/bench"),
            quick: false,
            repeats: 3,
        }
    }
}

/// The settings the benchmark used.
#[derive(Clone, Debug, Serialize)]
pub struct BenchConfig {
    pub quick: bool,
    /// The base scene (φ, levels and sweeps are varied).
    pub scene: Scene,
    pub levels: Vec<u32>,
    pub phis: Vec<Real>,
    pub reference_phi: Real,
    pub reference_levels: u32,
    /// Frames of every run (the comparison time is frames · dt).
    pub frames: usize,
    /// Frames run before the right-hand side of the sweep study is taken (= `frames`: the
    /// state of the run at `sweep_levels`).
    pub sweep_frames: usize,
    /// Levels of the sweep study's model.
    pub sweep_levels: u32,
    pub sweeps: Vec<usize>,
    /// CG iterations of the sweep study (both preconditioners).
    pub cg_iterations: Vec<usize>,
    /// Velocity samples per axis (cell centres of the domain).
    pub grid: usize,
    /// Converged solves: relative residual tolerance and sweep cap (sweep study; the
    /// projection study, with every basis active, stops at `projection_max_sweeps`).
    pub converged_tol: Real,
    pub converged_max_sweeps: usize,
    pub projection_max_sweeps: usize,
    pub repeats: usize,
    pub threads: usize,
}

/// One projection of the sweep study.
#[derive(Clone, Debug, Serialize)]
pub struct SweepRow {
    pub phi: Real,
    pub levels: u32,
    pub active_bases: usize,
    /// "cold" (from zero) or "warm" (from the previous substep's force coefficients).
    pub start: String,
    /// `gauss-seidel`, `cg` or `cg-jacobi` (the scene key's values).
    pub solver: String,
    /// Sweeps, or CG iterations.
    pub sweeps: usize,
    /// ‖BᵀB c − rhs‖ / ‖rhs‖ over the active bases after the sweeps.
    pub residual: Real,
    /// Relative L² velocity difference to the converged solve on the sample grid.
    pub velocity_error: Real,
    /// Median seconds of one projection (the sweeps plus two residual evaluations).
    pub seconds: f64,
}

/// The converged solve a sweep study compares with.
#[derive(Clone, Debug, Serialize)]
pub struct ConvergedSolve {
    pub phi: Real,
    pub levels: u32,
    pub active_bases: usize,
    pub particles: usize,
    pub sweeps: usize,
    pub residual: Real,
    pub seconds: f64,
}

/// One model's projection of the fixed force field.
#[derive(Clone, Debug, Serialize)]
pub struct ProjectionRow {
    pub phi: Real,
    pub levels: u32,
    pub bases: usize,
    pub reference: bool,
    /// Converged solve: sweeps, final residual, velocity error vs the reference model's.
    pub converged_sweeps: usize,
    pub converged_residual: Real,
    pub converged_error: Real,
    /// 10 sweeps from zero (what one projection of the time loop can do without a warm
    /// start): residual, velocity error vs the reference, median seconds (rhs + sweeps).
    pub sweeps10_residual: Real,
    pub sweeps10_error: Real,
    pub sweeps10_seconds: f64,
    /// Seconds to build the model (lattice, interactions, cascade).
    pub build_seconds: f64,
}

/// One full run.
#[derive(Clone, Debug, Serialize)]
pub struct RunRow {
    pub phi: Real,
    pub levels: u32,
    pub reference: bool,
    pub bases: usize,
    /// Mean active bases over the timed frames.
    pub active_mean: Real,
    pub particles: usize,
    /// Relative L² velocity difference to the reference run at the last frame.
    pub velocity_error: Real,
    /// RMS |u| of this run on the grid at the last frame.
    pub u_rms: Real,
    /// RMS distance of each particle to the reference particle of the same id.
    pub particle_offset_rms: Real,
    /// Sampled divergence of the last frame's velocity (max |∇·u| · L / u_rms).
    pub divergence_relative_max: Real,
    /// Mean final relative Gauss–Seidel residual over the timed frames.
    pub gs_residual_mean: Real,
    /// Mean seconds per frame over frames 2..=frames (frame 1 has no active bases before
    /// its first emission), by stage and in total.
    pub stages: StageTimes,
    pub seconds_per_frame: f64,
    pub build_seconds: f64,
}

/// Everything the benchmark measured (also written as `smoke_summary.json`).
#[derive(Clone, Debug, Serialize)]
pub struct BenchReport {
    pub machine: MachineInfo,
    pub config: BenchConfig,
    pub load_average_start: Option<[Real; 3]>,
    pub load_average_end: Option<[Real; 3]>,
    pub converged: Vec<ConvergedSolve>,
    pub sweeps: Vec<SweepRow>,
    pub projection: Vec<ProjectionRow>,
    pub runs: Vec<RunRow>,
    pub files: Vec<PathBuf>,
    pub total_s: f64,
}

/// The benchmark's 2D plume: a [0, 2]² box, one round source emitting 2000 particles/s,
/// coverage around the particles, scene defaults otherwise (10 sweeps, RK3, two substeps
/// of 1/48 s, λ = 0.05). φ and the number of levels (coarsest k = 1) are varied.
pub fn bench_scene(phi: Real, levels: u32) -> Scene {
    let text = format!(
        r#"{{"dimension": 2, "domain": {{"min": [0, 0], "max": [2, 2]}},
            "layers": {{"coarsest": 0, "levels": {levels}}}, "phi": {phi},
            "sources": [{{"shape": "sphere", "center": [1.0, 0.35], "radius": 0.15, "rate": 2000}}],
            "forces": {{"buoyancy": 0.005}}, "seed": 3}}"#
    );
    Scene::parse(&text, "bench").expect("the bench scene parses")
}

fn with(scene: &Scene, phi: Real, levels: u32) -> Scene {
    let mut s = scene.clone();
    s.phi = phi;
    s.layers.levels = levels;
    s
}

/// Cell centres of an n × n grid over the scene's box.
pub fn sample_grid(scene: &Scene, n: usize) -> Vec<V3> {
    let (lo, hi) = scene.bounds();
    let mut pts = Vec::with_capacity(n * n);
    for j in 0..n {
        for i in 0..n {
            pts.push(V3::new(
                lo[0] + (i as Real + 0.5) * (hi[0] - lo[0]) / n as Real,
                lo[1] + (j as Real + 0.5) * (hi[1] - lo[1]) / n as Real,
                0.0,
            ));
        }
    }
    pts
}

/// u at every point.
pub fn sample(model: &dyn Model, c: &[Real], pts: &[V3]) -> Vec<V3> {
    pts.iter().map(|&x| model.velocity(c, x)).collect()
}

/// ‖a − b‖ / ‖b‖ over the samples (0 when both vanish).
pub fn relative_l2(a: &[V3], b: &[V3]) -> Real {
    let num: Real = a.iter().zip(b).map(|(x, y)| (*x - *y).norm2()).sum();
    let den: Real = b.iter().map(|y| y.norm2()).sum();
    if den == 0.0 {
        if num == 0.0 {
            0.0
        } else {
            Real::INFINITY
        }
    } else {
        (num / den).sqrt()
    }
}

/// Buoyancy at every particle, as the time loop samples it (w = 1).
pub fn buoyancy_samples(scene: &Scene, pos: &[V3]) -> Vec<ForceSample> {
    let f = V3::new(0.0, scene.forces.buoyancy, 0.0);
    pos.iter().map(|&x| ForceSample { x, f, w: 1.0 }).collect()
}

/// `sweeps` sweeps or iterations of `solver`, no tolerance, the residual checked after the
/// last only: a fixed-cost projection, as the studies time it.
pub fn fixed(solver: Solver, blocks: Blocks, sweeps: usize) -> GsParams {
    GsParams {
        solver,
        blocks,
        assemble_mb: 4096,
        max_sweeps: sweeps,
        tol: 0.0,
        parallel: true,
        residual_every: 0,
        relaxation: 1.0,
    }
}

/// The scene-key name of a solver.
pub fn solver_name(s: Solver) -> &'static str {
    match s {
        Solver::GaussSeidel => "gauss-seidel",
        Solver::Cg => "cg",
        Solver::CgJacobi => "cg-jacobi",
    }
}

/// The converged solve: CG with the symmetric Gauss–Seidel preconditioner (its recurrence
/// residual is free, so it is checked after every iteration); Gauss–Seidel itself stalls
/// near 1e-4 at φ = 1/4.
pub fn converged(tol: Real, max: usize) -> GsParams {
    GsParams {
        solver: Solver::Cg,
        blocks: Blocks::Point,
        assemble_mb: 4096,
        max_sweeps: max,
        tol,
        parallel: true,
        residual_every: 1,
        relaxation: 1.0,
    }
}

/// Builds the 2D model of `scene` as [`iterfx::smoke::model::factory::build_model`] does (templates
/// tabulated at `dict.cells()` cells, [`SIM_CELLS`] in the benchmark), but with one interaction
/// dictionary shared by every model of the benchmark (the same keys recur across φ and
/// levels, and the reference is built first), so later builds are mostly look-ups.
pub fn build_2d(scene: &Scene, dict: &mut Dictionary) -> anyhow::Result<Box<dyn Model>> {
    if scene.dimension != 2 {
        return Err(anyhow!("the smoke bench is 2D"));
    }
    let (lo, hi) = scene.bounds();
    let spec = LatticeSpec {
        lo: [lo.0[0], lo.0[1]],
        hi: [hi.0[0], hi.0[1]],
        tiling: if scene.phi == 0.5 {
            Tiling::Half
        } else {
            Tiling::Quarter
        },
        coarsest: scene.layers.coarsest,
        levels: scene.layers.levels,
        max_aniso_log2: scene.layers.anisotropy,
        offset: scene.offset,
        cells: dict.cells(),
    };
    let cascade = CascadeParams {
        lambda: scene.energy.lambda,
        epsilon: scene.energy.epsilon,
    };
    Model2::new(spec, cascade, Method::Linear, dict)
        .map(|m| Box::new(m) as Box<dyn Model>)
        .map_err(|e| anyhow!("building the model: {e}"))
}

fn sim_for(scene: &Scene, dict: &mut Dictionary) -> anyhow::Result<(Sim, f64)> {
    let t = Instant::now();
    let model = build_2d(scene, dict)?;
    let build = t.elapsed().as_secs_f64();
    let sim = Sim::new(scene, model, Vec::new()).map_err(|e| anyhow!("{e}"))?;
    Ok((sim, build))
}

pub fn run_frames(sim: &mut Sim, frames: usize) -> anyhow::Result<Vec<FrameStats>> {
    (0..frames)
        .map(|_| {
            sim.step()
                .map_err(|e| anyhow!("frame {}: {e}", sim.frame + 1))
        })
        .collect()
}

/// Means over the frames of a run, frame 1 left out (it has no active bases before its
/// first emission).
#[derive(Clone, Debug, Default)]
pub struct FrameMeans {
    pub stages: StageTimes,
    pub active: Real,
    /// Sweeps (CG: iterations) per frame.
    pub iterations: Real,
    /// Final relative residual of the projection.
    pub residual: Real,
}

pub fn frame_means(stats: &[FrameStats]) -> FrameMeans {
    let timed = &stats[1.min(stats.len())..];
    let w = 1.0 / timed.len().max(1) as f64;
    let mut m = FrameMeans::default();
    for st in timed {
        add_times(&mut m.stages, &st.times, w);
        m.active += w * st.active_bases as Real;
        m.iterations += w * st.gs_sweeps as Real;
        m.residual += w * st.gs_final_residual;
    }
    m
}

fn add_times(a: &mut StageTimes, b: &StageTimes, w: f64) {
    a.coverage += w * b.coverage;
    a.emit += w * b.emit;
    a.buoyancy += w * b.buoyancy;
    a.stretch += w * b.stretch;
    a.boundary += w * b.boundary;
    a.basis_advection += w * b.basis_advection;
    a.energy += w * b.energy;
    a.particle_advection += w * b.particle_advection;
}

pub fn total(t: &StageTimes) -> f64 {
    t.coverage
        + t.emit
        + t.buoyancy
        + t.stretch
        + t.boundary
        + t.basis_advection
        + t.energy
        + t.particle_advection
}

fn timed<T>(repeats: usize, mut f: impl FnMut() -> T) -> (T, f64) {
    let mut times = Vec::new();
    let mut out = None;
    for _ in 0..repeats.max(1) {
        let t = Instant::now();
        out = Some(f());
        times.push(t.elapsed().as_secs_f64());
    }
    (out.expect("at least one repeat"), median(&times))
}

/// One projection of a solver study (the 2D and the 3D bench).
#[derive(Clone, Debug, Serialize)]
pub struct SolverTrial {
    /// "cold" (from zero) or "warm" (from the previous substep's force coefficients).
    pub start: String,
    /// `gauss-seidel`, `cg` or `cg-jacobi` (the scene key's values).
    pub solver: String,
    /// Sweeps, or CG iterations.
    pub iterations: usize,
    /// ‖BᵀB c − rhs‖ / ‖rhs‖ over the active bases.
    pub residual: Real,
    /// Relative L² velocity difference to the converged solve on the sample points.
    pub velocity_error: Real,
    /// Median seconds of one projection.
    pub seconds: f64,
}

/// The converged solve of a solver study.
#[derive(Clone, Debug)]
pub struct ConvergedRun {
    pub iterations: usize,
    pub residual: Real,
    pub seconds: f64,
}

/// What a solver study tries and against what.
#[derive(Clone, Debug)]
pub struct StudyPlan<'a> {
    pub sweeps: &'a [usize],
    /// CG iterations, for both preconditioners.
    pub cg_iterations: &'a [usize],
    pub repeats: usize,
    /// The converged solve: relative residual and iteration cap (CG).
    pub tol: Real,
    pub max_iterations: usize,
    /// Also every solver with line blocks (3D models; named `…-line`).
    pub lines: bool,
    /// With `lines`: also `cg` with line blocks and this relaxation ω (named `cg-line-ω…`).
    pub relaxed_lines: Option<Real>,
}

/// Projects `rhs` onto `model`'s active set with every solver and count of `plan`, from zero
/// ("cold") and from `warm` ("warm"), against a converged solve; velocity errors on `pts`.
pub fn solver_study(
    model: &dyn Model,
    rhs: &[Real],
    warm: &[Real],
    pts: &[V3],
    plan: &StudyPlan,
) -> (ConvergedRun, Vec<SolverTrial>) {
    let n = model.len();
    let ((c_ref, rep), seconds) = timed(1, || {
        let mut c = vec![0.0; n];
        let rep = model.project(rhs, &mut c, converged(plan.tol, plan.max_iterations));
        (c, rep)
    });
    let u_ref = sample(model, &c_ref, pts);
    let conv = ConvergedRun {
        iterations: rep.sweeps,
        residual: rep.residuals.last().copied().unwrap_or(0.0),
        seconds,
    };
    let blocks: &[Blocks] = if plan.lines {
        &[Blocks::Point, Blocks::Line]
    } else {
        &[Blocks::Point]
    };
    let runs: Vec<(Solver, Blocks, usize, Real)> = (blocks.iter())
        .flat_map(|&b| {
            (plan
                .sweeps
                .iter()
                .map(move |&s| (Solver::GaussSeidel, b, s, 1.0)))
            .chain(
                plan.cg_iterations
                    .iter()
                    .map(move |&s| (Solver::Cg, b, s, 1.0)),
            )
            .chain(
                plan.cg_iterations
                    .iter()
                    .map(move |&s| (Solver::CgJacobi, b, s, 1.0)),
            )
        })
        .chain(
            (plan.relaxed_lines.filter(|_| plan.lines).into_iter()).flat_map(|w| {
                plan.cg_iterations
                    .iter()
                    .map(move |&s| (Solver::Cg, Blocks::Line, s, w))
            }),
        )
        .collect();
    let mut rows = Vec::new();
    for (start, c0) in [("cold", vec![0.0; n]), ("warm", warm.to_vec())] {
        for &(solver, b, s, omega) in &runs {
            let ((c, rep), seconds) = timed(plan.repeats, || {
                // Timed as the time loop pays it after an active-set change: rows copied.
                model.forget_rows();
                let mut c = c0.clone();
                let p = GsParams {
                    relaxation: omega,
                    ..fixed(solver, b, s)
                };
                let rep = model.project(rhs, &mut c, p);
                (c, rep)
            });
            let name = match (b, omega == 1.0) {
                (Blocks::Point, _) => solver_name(solver).to_string(),
                (Blocks::Line, true) => format!("{}-line", solver_name(solver)),
                (Blocks::Line, false) => format!("{}-line-ω{omega}", solver_name(solver)),
            };
            rows.push(SolverTrial {
                start: start.to_string(),
                solver: name,
                iterations: s,
                residual: rep.residuals.last().copied().unwrap_or(0.0),
                velocity_error: relative_l2(&sample(model, &c, pts), &u_ref),
                seconds,
            });
        }
    }
    (conv, rows)
}

/// Part 1: the sweep study on the state of a run (its particles, active set and last
/// force coefficients).
fn sweep_study(
    cfg: &BenchConfig,
    sim: &Sim,
    pts: &[V3],
) -> anyhow::Result<(ConvergedSolve, Vec<SweepRow>)> {
    let scene = &sim.scene;
    let phi = scene.phi;
    let samples = buoyancy_samples(scene, &sim.particles.pos);
    let model = sim.model.as_ref();
    let active = model.active().iter().filter(|&&a| a).count();
    let rhs = model.rhs(&samples);
    let plan = StudyPlan {
        sweeps: &cfg.sweeps,
        cg_iterations: &cfg.cg_iterations,
        repeats: cfg.repeats,
        tol: cfg.converged_tol,
        max_iterations: cfg.converged_max_sweeps,
        lines: false,
        relaxed_lines: None,
    };
    let (conv, trials) = solver_study(model, &rhs, &sim.c_force, pts, &plan);
    let conv = ConvergedSolve {
        phi,
        levels: cfg.sweep_levels,
        active_bases: active,
        particles: samples.len(),
        sweeps: conv.iterations,
        residual: conv.residual,
        seconds: conv.seconds,
    };
    let rows = trials
        .into_iter()
        .map(|t| SweepRow {
            phi,
            levels: cfg.sweep_levels,
            active_bases: active,
            start: t.start,
            solver: t.solver,
            sweeps: t.iterations,
            residual: t.residual,
            velocity_error: t.velocity_error,
            seconds: t.seconds,
        })
        .collect();
    Ok((conv, rows))
}

/// A model kept after its run for the projection study.
struct Kept {
    phi: Real,
    levels: u32,
    reference: bool,
    model: Box<dyn Model>,
    build_seconds: f64,
}

/// Part 2: every model's projection of one force field (all bases active), against the
/// reference model's (the first of `models`).
fn projection_study(
    cfg: &BenchConfig,
    models: &[Kept],
    particles: &[V3],
    pts: &[V3],
) -> Vec<ProjectionRow> {
    let samples = buoyancy_samples(&cfg.scene, particles);
    let mut u_ref: Vec<V3> = Vec::new();
    let mut rows = Vec::new();
    for k in models {
        let model = k.model.as_ref();
        let n = model.len();
        let rhs = model.rhs(&samples);
        let mut c = vec![0.0; n];
        let rep = model.project(
            &rhs,
            &mut c,
            converged(cfg.converged_tol, cfg.projection_max_sweeps),
        );
        let u_conv = sample(model, &c, pts);
        if k.reference {
            u_ref = u_conv.clone();
        }
        let ((c10, rep10), s10) = timed(cfg.repeats, || {
            let rhs = model.rhs(&samples);
            let mut c = vec![0.0; n];
            let rep = model.project(&rhs, &mut c, fixed(Solver::GaussSeidel, Blocks::Point, 10));
            (c, rep)
        });
        let u10 = sample(model, &c10, pts);
        rows.push(ProjectionRow {
            phi: k.phi,
            levels: k.levels,
            bases: n,
            reference: k.reference,
            converged_sweeps: rep.sweeps,
            converged_residual: rep.residuals.last().copied().unwrap_or(0.0),
            converged_error: relative_l2(&u_conv, &u_ref),
            sweeps10_residual: rep10.residuals.last().copied().unwrap_or(0.0),
            sweeps10_error: relative_l2(&u10, &u_ref),
            sweeps10_seconds: s10,
            build_seconds: k.build_seconds,
        });
    }
    // The reference row last, as in the other tables.
    rows.rotate_left(1);
    rows
}

struct Run {
    row: RunRow,
    u: Vec<V3>,
    particles: HashMap<u64, V3>,
    pos: Vec<V3>,
}

fn full_run(
    cfg: &BenchConfig,
    phi: Real,
    levels: u32,
    pts: &[V3],
    dict: &mut Dictionary,
) -> anyhow::Result<(Run, Sim)> {
    let scene = with(&cfg.scene, phi, levels);
    let (mut sim, build_seconds) = sim_for(&scene, dict)?;
    let stats = run_frames(&mut sim, cfg.frames)?;
    let FrameMeans {
        stages,
        active,
        residual: res,
        ..
    } = frame_means(&stats);
    let c = sim.coupled().into_owned();
    let model = sim.model.as_ref();
    let u = sample(model, &c, pts);
    let u_rms = (u.iter().map(|v| v.norm2()).sum::<Real>() / u.len().max(1) as Real).sqrt();
    let (lo, hi) = scene.bounds();
    let field = |x: V3| model.velocity(&c, x);
    let div = divergence(&field, lo, hi, cfg.grid / 2, 2, 1e-5);
    let particles: HashMap<u64, V3> = sim
        .particles
        .id
        .iter()
        .copied()
        .zip(sim.particles.pos.iter().copied())
        .collect();
    let run = Run {
        row: RunRow {
            phi,
            levels,
            reference: false,
            bases: model.len(),
            active_mean: active,
            particles: sim.particles.len(),
            velocity_error: 0.0,
            u_rms,
            particle_offset_rms: 0.0,
            divergence_relative_max: div.relative_max,
            gs_residual_mean: res,
            seconds_per_frame: total(&stages),
            stages,
            build_seconds,
        },
        u,
        particles,
        pos: sim.particles.pos.clone(),
    };
    Ok((run, sim))
}

/// RMS distance between particles of the same id (ids present in both runs).
pub fn offset_rms(a: &HashMap<u64, V3>, b: &HashMap<u64, V3>) -> Real {
    let mut ids: Vec<&u64> = a.keys().filter(|k| b.contains_key(k)).collect();
    ids.sort();
    if ids.is_empty() {
        return 0.0;
    }
    let s: Real = ids.iter().map(|k| (a[k] - b[k]).norm2()).sum();
    (s / ids.len() as Real).sqrt()
}

/// Runs the benchmark (single-threaded) and writes the `smoke_*` files into `out_dir`.
pub fn run(opts: &BenchOptions) -> anyhow::Result<BenchReport> {
    crate::common::pool(1)?.install(|| run_in_pool(opts))
}

fn run_in_pool(opts: &BenchOptions) -> anyhow::Result<BenchReport> {
    let t_start = Instant::now();
    let machine = MachineInfo::collect();
    let load_average_start = load_average();
    let quick = opts.quick;
    let levels: Vec<u32> = if quick { vec![1] } else { vec![1, 2, 3] };
    let reference_levels = levels.iter().max().copied().unwrap_or(1) + 1;
    let cfg = BenchConfig {
        quick,
        scene: bench_scene(0.25, 2),
        phis: vec![0.5, 0.25],
        reference_phi: 0.25,
        reference_levels,
        frames: if quick { 3 } else { 12 },
        sweep_frames: if quick { 3 } else { 12 },
        sweep_levels: if quick { 1 } else { 3 },
        sweeps: if quick {
            vec![1, 2, 5, 10]
        } else {
            vec![1, 2, 3, 5, 10, 20, 50, 100]
        },
        cg_iterations: if quick {
            vec![1, 2, 4]
        } else {
            vec![1, 2, 3, 4, 6, 8, 12, 20]
        },
        grid: if quick { 24 } else { 128 },
        converged_tol: 1e-10,
        converged_max_sweeps: if quick { 2000 } else { 20000 },
        projection_max_sweeps: if quick { 500 } else { 3000 },
        repeats: if quick { 1 } else { opts.repeats.max(1) },
        levels,
        threads: rayon::current_num_threads(),
    };
    let pts = sample_grid(&cfg.scene, cfg.grid);
    let mut dict = Dictionary::new(SIM_CELLS);
    let mut settings = vec![(cfg.reference_phi, cfg.reference_levels, true)];
    for &phi in &cfg.phis {
        for &l in &cfg.levels {
            settings.push((phi, l, false));
        }
    }
    // 3. Full runs (the reference first: its particles are part 2's force field). 1. The
    // sweep study on the runs at `sweep_levels`. Each model is built once and kept for 2.
    let mut runs = Vec::new();
    let mut kept = Vec::new();
    let mut converged_solves = Vec::new();
    let mut sweeps = Vec::new();
    let mut reference: Option<Run> = None;
    for (phi, levels, is_ref) in settings {
        let (mut r, mut sim) = full_run(&cfg, phi, levels, &pts, &mut dict)?;
        if let Some(re) = &reference {
            r.row.velocity_error = relative_l2(&r.u, &re.u);
            r.row.particle_offset_rms = offset_rms(&r.particles, &re.particles);
        }
        r.row.reference = is_ref;
        if !is_ref && levels == cfg.sweep_levels {
            let (c, rows) = sweep_study(&cfg, &sim, &pts)?;
            converged_solves.push(c);
            sweeps.extend(rows);
        }
        log::info!(
            "smoke bench: φ = {phi}, {levels} levels done ({:.1} s)",
            t_start.elapsed().as_secs_f64()
        );
        let n = sim.model.len();
        sim.model
            .set_active(vec![true; n])
            .map_err(|e| anyhow!("{e}"))?;
        kept.push(Kept {
            phi,
            levels,
            reference: is_ref,
            model: sim.model,
            build_seconds: r.row.build_seconds,
        });
        runs.push(r.row.clone());
        if is_ref {
            reference = Some(r);
        }
    }
    runs.rotate_left(1);
    let reference = reference.ok_or_else(|| anyhow!("no reference run"))?;

    // 2. Projection of the reference's particle set onto every model.
    let projection = projection_study(&cfg, &kept, &reference.pos, &pts);
    drop(kept);
    let mut report = BenchReport {
        machine,
        config: cfg,
        load_average_start,
        load_average_end: load_average(),
        converged: converged_solves,
        sweeps,
        projection,
        runs,
        files: Vec::new(),
        total_s: 0.0,
    };
    write_files(&mut report, &opts.out_dir, t_start)?;
    Ok(report)
}

/// Columns of `smoke_gs_sweeps.csv`.
pub const SWEEPS_HEADER: &str =
    "phi,levels,active_bases,start,solver,sweeps,residual,velocity_error,seconds";
/// Columns of `smoke_projection.csv`.
pub const PROJECTION_HEADER: &str = "phi,levels,bases,reference,converged_sweeps,converged_residual,converged_error,sweeps10_residual,sweeps10_error,sweeps10_seconds,build_seconds";
/// Columns of `smoke_runs.csv`.
pub const RUNS_HEADER: &str = "phi,levels,reference,bases,active_mean,particles,velocity_error,u_rms,particle_offset_rms,divergence_relative_max,gs_residual_mean,coverage_s,emit_s,buoyancy_s,basis_advection_s,energy_s,particle_advection_s,seconds_per_frame,build_seconds";

fn write_files(report: &mut BenchReport, dir: &Path, t_start: Instant) -> anyhow::Result<()> {
    let mut out = crate::common::OutFiles::new(dir)?;
    let mut put = |name: &str, bytes: &[u8]| out.put(name, bytes);
    let mut csv = format!("{SWEEPS_HEADER}\n");
    for r in &report.sweeps {
        writeln!(
            csv,
            "{},{},{},{},{},{},{:.6e},{:.6e},{:.6e}",
            r.phi,
            r.levels,
            r.active_bases,
            r.start,
            r.solver,
            r.sweeps,
            r.residual,
            r.velocity_error,
            r.seconds
        )?;
    }
    put("smoke_gs_sweeps.csv", csv.as_bytes())?;
    let mut csv = format!("{PROJECTION_HEADER}\n");
    for r in &report.projection {
        writeln!(
            csv,
            "{},{},{},{},{},{:.6e},{:.6e},{:.6e},{:.6e},{:.6e},{:.6e}",
            r.phi,
            r.levels,
            r.bases,
            r.reference,
            r.converged_sweeps,
            r.converged_residual,
            r.converged_error,
            r.sweeps10_residual,
            r.sweeps10_error,
            r.sweeps10_seconds,
            r.build_seconds
        )?;
    }
    put("smoke_projection.csv", csv.as_bytes())?;
    let mut csv = format!("{RUNS_HEADER}\n");
    for r in &report.runs {
        let t = &r.stages;
        writeln!(
            csv,
            "{},{},{},{},{:.1},{},{:.6e},{:.6e},{:.6e},{:.6e},{:.6e},{:.6e},{:.6e},{:.6e},{:.6e},{:.6e},{:.6e},{:.6e},{:.6e}",
            r.phi,
            r.levels,
            r.reference,
            r.bases,
            r.active_mean,
            r.particles,
            r.velocity_error,
            r.u_rms,
            r.particle_offset_rms,
            r.divergence_relative_max,
            r.gs_residual_mean,
            t.coverage,
            t.emit,
            t.buoyancy,
            t.basis_advection,
            t.energy,
            t.particle_advection,
            r.seconds_per_frame,
            r.build_seconds
        )?;
    }
    put("smoke_runs.csv", csv.as_bytes())?;
    let (err, gs) = plots(report);
    out.plot("smoke_error_vs_time.png", &err)?;
    out.plot("smoke_gs_sweeps.png", &gs)?;
    out.summary("smoke_summary.json", report, |r, files| {
        r.files = files;
        r.total_s = t_start.elapsed().as_secs_f64();
    })
}

fn phi_name(phi: Real) -> &'static str {
    if phi == 0.5 {
        "1/2"
    } else {
        "1/4"
    }
}

/// Velocity error against seconds per frame (runs, solid) and against seconds per
/// projection (10-sweep projections of the fixed force field, dashed); residual and
/// velocity error against sweeps.
pub fn plots(r: &BenchReport) -> (LinePlot, LinePlot) {
    let c = &r.config;
    let mut err = LinePlot::new(
        &format!(
            "2D smoke plume: velocity error vs time (levels {:?}, reference phi = 1/4 with {} levels)",
            c.levels, c.reference_levels
        ),
        "seconds (per frame: runs; per projection: 10 sweeps of the fixed force field)",
        "relative L2 velocity error vs the reference",
    );
    err.log_x = true;
    err.log_y = true;
    for (k, &phi) in c.phis.iter().enumerate() {
        let runs: Vec<(Real, Real)> = r
            .runs
            .iter()
            .filter(|x| !x.reference && x.phi == phi)
            .map(|x| (x.seconds_per_frame, x.velocity_error))
            .collect();
        err.series.push(
            Series::new(
                &format!("run, {} frames, phi = {}", c.frames, phi_name(phi)),
                PALETTE[k],
                runs,
            )
            .marker(Marker::Circle),
        );
        let proj: Vec<(Real, Real)> = r
            .projection
            .iter()
            .filter(|x| !x.reference && x.phi == phi)
            .map(|x| (x.sweeps10_seconds, x.sweeps10_error))
            .collect();
        err.series.push(
            Series::new(
                &format!("one projection (10 sweeps), phi = {}", phi_name(phi)),
                PALETTE[k],
                proj,
            )
            .dashed(true)
            .marker(Marker::Square),
        );
    }
    let mut gs = LinePlot::new(
        &format!(
            "Gauss-Seidel sweeps on one buoyancy right-hand side ({} levels, frame {})",
            c.sweep_levels, c.sweep_frames
        ),
        "sweeps",
        "residual (solid), velocity error vs converged (dashed)",
    );
    gs.log_x = true;
    gs.log_y = true;
    // Room above the curves for the legend; exact zeros are not drawn on the log axis.
    gs.y_range = Some((1e-17, 1e6));
    let mut k = 0;
    for &phi in &c.phis {
        for start in ["cold", "warm"] {
            let rows: Vec<&SweepRow> = r
                .sweeps
                .iter()
                .filter(|x| x.phi == phi && x.start == start && x.solver == "gauss-seidel")
                .collect();
            let name = format!("phi = {}, {start}", phi_name(phi));
            gs.series.push(Series::new(
                &format!("residual, {name}"),
                PALETTE[k],
                rows.iter()
                    .map(|x| (x.sweeps as Real, x.residual))
                    .collect(),
            ));
            gs.series.push(
                Series::new(
                    &format!("velocity error, {name}"),
                    PALETTE[k],
                    rows.iter()
                        .map(|x| (x.sweeps as Real, x.velocity_error))
                        .collect(),
                )
                .dashed(true)
                .marker(Marker::Square),
            );
            k += 1;
        }
    }
    (err, gs)
}

/// The report as Markdown tables (for docs/BENCHMARKS.md).
pub fn markdown(r: &BenchReport) -> String {
    let c = &r.config;
    let mut s = String::new();
    crate::common::markdown_title(&mut s, "iterfx-bench smoke", c.quick, &r.machine);
    let load = crate::common::load_text;
    let _ = writeln!(
        s,
        "Load average (1 / 5 / 15 min) at the start {}, at the end {}. Timings on {} thread(s). Total {:.0} s.\n",
        load(r.load_average_start),
        load(r.load_average_end),
        c.threads,
        r.total_s
    );
    let _ = writeln!(
        s,
        "Scene: 2D, [0, 2]², source r = 0.15 at (1, 0.35), 2000 particles/s, buoyancy 0.005, coverage `particles`, {} substeps of {:.4} s, RK3, λ = {}; velocity sampled at {}² cell centres; converged = relative residual ≤ {:.0e} (at most {} sweeps).\n",
        c.scene.substeps,
        c.scene.substep_dt(),
        c.scene.energy.lambda,
        c.grid,
        c.converged_tol,
        c.converged_max_sweeps
    );
    let _ = writeln!(
        s,
        "#### Gauss–Seidel sweeps vs residual ({} levels, buoyancy of the particles after {} frames)\n",
        c.sweep_levels, c.sweep_frames
    );
    for cs in &r.converged {
        let _ = writeln!(
            s,
            "φ = {}: {} active bases, {} particles; converged solve {} sweeps, residual {:.1e}, {:.3} s.",
            phi_name(cs.phi),
            cs.active_bases,
            cs.particles,
            cs.sweeps,
            cs.residual,
            cs.seconds
        );
    }
    let _ = writeln!(s);
    let _ = writeln!(
        s,
        "| φ | start | solver | sweeps / iterations | residual | velocity error | ms per projection |"
    );
    let _ = writeln!(s, "|---|---|---|---|---|---|---|");
    for x in &r.sweeps {
        let _ = writeln!(
            s,
            "| {} | {} | {} | {} | {:.2e} | {:.2e} | {:.2} |",
            phi_name(x.phi),
            x.start,
            x.solver,
            x.sweeps,
            x.residual,
            x.velocity_error,
            1e3 * x.seconds
        );
    }
    let _ = writeln!(
        s,
        "\n#### One force field projected onto each model (buoyancy of the reference run's {} particles at frame {}; all bases active)\n",
        r.runs.last().map_or(0, |x| x.particles),
        c.frames
    );
    let _ = writeln!(s, "| φ | levels | bases | converged: sweeps | residual | velocity error | 10 sweeps: residual | velocity error | ms (rhs + 10 sweeps) | build s |");
    let _ = writeln!(s, "|---|---|---|---|---|---|---|---|---|---|");
    for x in &r.projection {
        let _ = writeln!(
            s,
            "| {}{} | {} | {} | {} | {:.1e} | {:.3} | {:.2e} | {:.3} | {:.2} | {:.2} |",
            phi_name(x.phi),
            if x.reference { " (ref.)" } else { "" },
            x.levels,
            x.bases,
            x.converged_sweeps,
            x.converged_residual,
            x.converged_error,
            x.sweeps10_residual,
            x.sweeps10_error,
            1e3 * x.sweeps10_seconds,
            x.build_seconds
        );
    }
    let _ = writeln!(
        s,
        "\n#### Full runs, {} frames ({:.2} s), against the reference run (ms per frame, mean over frames 2–{})\n",
        c.frames,
        c.frames as Real * c.scene.dt,
        c.frames
    );
    let _ = writeln!(s, "| φ | levels | bases | active (mean) | velocity error | particle offset RMS | u RMS | div. rel. max | GS residual | coverage | buoyancy | basis adv. | energy | particle adv. | frame |");
    let _ = writeln!(
        s,
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"
    );
    for x in &r.runs {
        let t = &x.stages;
        let _ = writeln!(
            s,
            "| {}{} | {} | {} | {:.0} | {:.3} | {:.2e} | {:.2e} | {:.1e} | {:.1e} | {:.2} | {:.2} | {:.2} | {:.2} | {:.2} | {:.2} |",
            phi_name(x.phi),
            if x.reference { " (ref.)" } else { "" },
            x.levels,
            x.bases,
            x.active_mean,
            x.velocity_error,
            x.particle_offset_rms,
            x.u_rms,
            x.divergence_relative_max,
            x.gs_residual_mean,
            1e3 * t.coverage,
            1e3 * t.buoyancy,
            1e3 * t.basis_advection,
            1e3 * t.energy,
            1e3 * t.particle_advection,
            1e3 * x.seconds_per_frame
        );
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;
    use iterfx::smoke::model::projection::gram_apply;

    /// A 2D model on [0, 2]² without layer offsets, so that the lattice of (φ, L) is a
    /// subset of the lattice of (1/4, L' ≥ L): same templates, centres on (φ/k)ℤ².
    fn model(phi: Real, levels: u32, dict: &mut Dictionary) -> Model2 {
        Model2::new(
            LatticeSpec {
                lo: [0.0, 0.0],
                hi: [2.0, 2.0],
                tiling: if phi == 0.5 {
                    Tiling::Half
                } else {
                    Tiling::Quarter
                },
                coarsest: 0,
                levels,
                max_aniso_log2: 0,
                offset: false,
                cells: dict.cells(),
            },
            CascadeParams::default(),
            Method::Linear,
            dict,
        )
        .unwrap()
    }

    /// A smooth buoyancy field: a Gaussian blob (σ = 0.2 at (1, 0.8)) pointing up, on a
    /// 100² midpoint grid (weights = cell area).
    fn blob() -> Vec<ForceSample> {
        let n = 100;
        let h = 2.0 / n as Real;
        let mut s = Vec::new();
        for j in 0..n {
            for i in 0..n {
                let x = V3::new((i as Real + 0.5) * h, (j as Real + 0.5) * h, 0.0);
                let r2 = (x[0] - 1.0).powi(2) + (x[1] - 0.8).powi(2);
                s.push(ForceSample {
                    x,
                    f: V3::new(0.0, (-r2 / 0.08).exp(), 0.0),
                    w: h * h,
                });
            }
        }
        s
    }

    fn dot(a: &[Real], b: &[Real]) -> Real {
        a.iter().zip(b).map(|(x, y)| x * y).sum()
    }

    /// E(c) = ½ cᵀ G c − cᵀ rhs.
    fn energy(m: &Model2, rhs: &[Real], c: &[Real]) -> Real {
        0.5 * dot(c, &gram_apply(m.interactions(), c)) - dot(c, rhs)
    }

    /// Every Gauss–Seidel update is the exact minimisation of E along one coordinate
    /// (G_ii > 0), and the colour groups are sweeps of mutually orthogonal bases (bitwise
    /// the sequential sweep), so E is non-increasing sweep by sweep and never below its
    /// minimum E* (here estimated by 3000 sweeps) — at φ = 1/2 and at φ = 1/4 alike. The
    /// relative residual need not be monotone; it is only printed.
    #[test]
    fn smoke_bench_gauss_seidel_energy_never_increases() {
        let mut dict = Dictionary::new(SIM_CELLS);
        for phi in [0.25, 0.5] {
            let m = model(phi, 2, &mut dict);
            let rhs = m.rhs(&blob());
            let n = m.len();
            let mut star = vec![0.0; n];
            m.project(&rhs, &mut star, converged(1e-12, 3000));
            let e_star = energy(&m, &rhs, &star);
            assert!(e_star < 0.0);
            let mut c = vec![0.0; n];
            let mut e = vec![energy(&m, &rhs, &c)];
            let mut res = Vec::new();
            for _ in 0..40 {
                let rep = m.project(&rhs, &mut c, fixed(Solver::GaussSeidel, Blocks::Point, 1));
                res.push(rep.residuals.last().copied().unwrap());
                e.push(energy(&m, &rhs, &c));
            }
            let slack = 1e-12 * e_star.abs();
            for (k, w) in e.windows(2).enumerate() {
                assert!(
                    w[1] <= w[0] + slack,
                    "φ = {phi}: E rose at sweep {}: {} → {}",
                    k + 1,
                    w[0],
                    w[1]
                );
                assert!(w[1] >= e_star - slack, "φ = {phi}: E below its minimum");
            }
            // The first sweep from zero already takes a real step.
            assert!(e[1] < 0.5 * e[0].min(0.0) + 0.5 * e_star);
            eprintln!(
                "φ = {phi}: (E − E*)/|E*| after 1, 10, 40 sweeps: {:.2e} {:.2e} {:.2e}; residual {:.2e} {:.2e} {:.2e}",
                (e[1] - e_star) / e_star.abs(),
                (e[10] - e_star) / e_star.abs(),
                (e[40] - e_star) / e_star.abs(),
                res[0],
                res[9],
                res[39]
            );
        }
    }

    /// The converged projection onto a model is the L² projection onto its span (the Gram
    /// matrix is the exact L² overlap, the right-hand side the same samples for every
    /// model). Spans are nested: (φ, L) ⊂ (φ, L + 1) and (1/2, L) ⊂ (1/4, L) (no offsets).
    /// So the error against the largest model, measured exactly in its Gram norm, cannot
    /// grow with levels or from φ = 1/2 to 1/4, and it drops when the added bases carry a
    /// part of the field.
    #[test]
    fn smoke_bench_more_levels_and_quarter_tiling_project_a_smooth_force_better() {
        let samples = blob();
        let mut dict = Dictionary::new(SIM_CELLS);
        let reference = model(0.25, 3, &mut dict);
        let rhs = reference.rhs(&samples);
        let mut c_ref = vec![0.0; reference.len()];
        reference.project(&rhs, &mut c_ref, converged(1e-10, 3000));
        let key = |m: &dyn Model, i: usize| {
            let x = m.centre(i);
            (
                m.layer_k(m.layer_of(i)),
                (x[0] * 1e6).round() as i64,
                (x[1] * 1e6).round() as i64,
            )
        };
        let index: HashMap<_, usize> = (0..reference.len())
            .map(|i| (key(&reference, i), i))
            .collect();
        let g = |c: &[Real]| dot(c, &gram_apply(reference.interactions(), c));
        let norm = g(&c_ref);
        assert!(norm > 0.0);
        let mut err = HashMap::new();
        for phi in [0.5, 0.25] {
            for levels in [1, 2] {
                let m = model(phi, levels, &mut dict);
                let rhs = m.rhs(&samples);
                let mut c = vec![0.0; m.len()];
                m.project(&rhs, &mut c, converged(1e-10, 3000));
                let mut d = c_ref.clone();
                for (i, v) in c.iter().enumerate() {
                    let j = index
                        .get(&key(&m, i))
                        .unwrap_or_else(|| panic!("basis {i} of (φ {phi}, {levels}) not nested"));
                    d[*j] -= v;
                }
                let e = (g(&d) / norm).max(0.0).sqrt();
                eprintln!(
                    "φ = {phi}, {levels} levels, {} bases: relative L² error {e:.4}",
                    m.len()
                );
                err.insert((levels, (phi * 4.0) as u32), e);
            }
        }
        let e = |l: u32, q: u32| err[&(l, q)];
        // q = 2: φ = 1/2, q = 1: φ = 1/4.
        for q in [2, 1] {
            assert!(e(2, q) < 0.9 * e(1, q), "levels 1 → 2 at q {q}: {err:?}");
        }
        for l in [1, 2] {
            assert!(e(l, 1) < e(l, 2), "φ 1/2 → 1/4 at {l} levels: {err:?}");
        }
        assert!(e(1, 2) < 1.0 && e(2, 1) > 0.0);
    }

    /// The extremes of item 6: one and four frequency levels at φ = 1/2 and 1/4, a full
    /// simulation of the bench scene. Transport and cascade redistribute coefficients with
    /// L¹-normalised weights, and coverage only zeroes, so in every substep
    /// Σ|c| ≤ Σ|c|_before + Δt Σ|f̃| (f̃ the projected force): a blow-up would break it. The
    /// bases are divergence-free by construction; the sampled divergence (central
    /// differences of the tabulated C¹ templates) must stay far below the O(1) of a generic
    /// field. To keep the test fast, the templates are tabulated at 16 cells (the
    /// simulation's 32 costs 4× more to set up at 4 levels) and the layers are not offset,
    /// so that one dictionary serves both tilings.
    #[test]
    fn smoke_bench_extremes_one_and_four_levels_at_both_tilings() {
        let mut dict = Dictionary::new(16);
        for phi in [0.25, 0.5] {
            for levels in [4, 1] {
                let mut scene = bench_scene(phi, levels);
                scene.offset = false;
                let (mut sim, _) = sim_for(&scene, &mut dict).unwrap();
                let dt = scene.substep_dt();
                let mut st = FrameStats::default();
                let mut forced = 0.0;
                for _ in 0..2 * scene.substeps * 4 {
                    let before: Real = sim.c.iter().map(|v| v.abs()).sum();
                    sim.substep(&mut st).unwrap();
                    let after: Real = sim.c.iter().map(|v| v.abs()).sum();
                    let f: Real = sim.c_force.iter().map(|v| v.abs()).sum();
                    assert!(after.is_finite() && f.is_finite());
                    assert!(
                        after <= before + dt * f + 1e-12 * (before + dt * f),
                        "φ {phi}, {levels} levels: Σ|c| {before} → {after} with Δt Σ|f̃| {}",
                        dt * f
                    );
                    forced += dt * f;
                }
                let l1: Real = sim.c.iter().map(|v| v.abs()).sum();
                assert!(l1 > 0.0 && l1 <= forced * (1.0 + 1e-12));
                let c = sim.coupled().into_owned();
                let model = sim.model.as_ref();
                let u = |x: V3| model.velocity(&c, x);
                let (lo, hi) = scene.bounds();
                let d = divergence(&u, lo, hi, 40, 2, 1e-5);
                eprintln!(
                    "φ {phi}, {levels} levels: {} bases, {} particles, Σ|c| {l1:.3e} ≤ {forced:.3e}, u_rms {:.2e}, divergence rel. max {:.1e} rms {:.1e}",
                    model.len(),
                    sim.particles.len(),
                    d.u_rms,
                    d.relative_max,
                    d.relative_rms
                );
                assert!(d.u_rms > 0.0 && d.u_rms.is_finite());
                assert!(d.relative_max < 1e-2, "{d:?}");
                // The plume rises: buoyancy points up.
                let mean_vy: Real = sim.particles.pos.iter().map(|&x| u(x)[1]).sum::<Real>()
                    / sim.particles.len() as Real;
                assert!(mean_vy > 0.0);
            }
        }
    }

    #[test]
    fn smoke_bench_relative_l2_is_zero_for_equal_fields_and_scales() {
        let a = vec![V3::new(1.0, 2.0, 0.0), V3::new(-1.0, 0.5, 0.0)];
        assert_eq!(relative_l2(&a, &a), 0.0);
        let b: Vec<V3> = a.iter().map(|&v| v * 2.0).collect();
        assert!((relative_l2(&b, &a) - 1.0).abs() < 1e-15);
        assert!((relative_l2(&a, &b) - 0.5).abs() < 1e-15);
    }
}

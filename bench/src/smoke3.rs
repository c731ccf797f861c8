//! `iterfx-bench smoke3`: the speed–accuracy table of the smoke solver on a 3D plume.
//!
//! Two measurements, single-threaded like the 2D bench ([`crate::smoke`]):
//!
//! 1. **Projection solvers on the plume's own state** ([`SweepRow`]): the default run is
//!    stopped after its last frame; the buoyancy of its particles on its active set is one
//!    fixed right-hand side, projected by Gauss–Seidel sweeps and by CG (symmetric
//!    Gauss–Seidel or Jacobi preconditioned) from zero (cold) and from the run's previous
//!    force coefficients (warm, what the time loop does), against a solve converged to a
//!    relative residual of [`BenchConfig::converged_tol`]. The velocity error is the
//!    relative L² difference on the sample grid.
//! 2. **Full runs, one knob at a time** ([`RunRow`]): from the default scene (φ = 1/4, 2
//!    levels, coverage `particles`, 2 substeps, RK3, 10 sweeps) one setting is changed per row
//!    (solver and iterations, φ, levels, coverage strategy, substeps, RK2), each against a
//!    reference run with the default's lattice, CG converged to 1e-4 every substep, 4
//!    substeps and RK3: velocity error on the sample grid and RMS particle offset (same ids)
//!    at the last frame, seconds per frame by stage.
//!
//! What the reference cannot be: one more level. A 3-level lattice of this scene (k = 2, 4,
//! 8: 154k bases, 18k–54k active in the first frames) needed 96 s for the converged
//! projections of its first frame and did not converge within 600 CG iterations in the
//! second; the reference keeps the default's lattice, so the "levels 1" row measures the
//! representation against 2 levels, not against the continuum. Transport has one method in
//! 3D (`linear`; the others are built for 2D only), so it has no row.
//!
//! Files (prefix `smoke3_`): `smoke3_sweeps.csv`, `smoke3_runs.csv`, `smoke3_summary.json`.

use crate::common::{load_average, MachineInfo};
use crate::smoke::{
    buoyancy_samples, frame_means, offset_rms, relative_l2, run_frames, sample, solver_name,
    solver_study, total, FrameMeans, SolverTrial, StudyPlan,
};
use anyhow::{anyhow, Context};
use iterfx::geom::V3;
use iterfx::math::Real;
use iterfx::smoke::model::factory::build_model;
use iterfx::smoke::model::projection::{Blocks, Solver};
use iterfx::smoke::sim::scene::Scene;
use iterfx::smoke::sim::{Sim, StageTimes};
use serde::Serialize;
use std::collections::HashMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// What to run: the options of the 2D bench, which say what `quick` drops in 3D.
pub use crate::smoke::BenchOptions;

/// One setting of a scene, changed from the default (`None`: the default's).
#[derive(Clone, Debug, Default, Serialize)]
pub struct Knobs {
    pub solver: Option<Solver>,
    pub blocks: Option<Blocks>,
    pub sweeps: Option<usize>,
    pub tol: Option<Real>,
    pub phi: Option<Real>,
    pub levels: Option<u32>,
    pub coverage: Option<String>,
    pub substeps: Option<usize>,
    pub rk: Option<String>,
    pub relaxation: Option<Real>,
}

/// The settings the benchmark used.
#[derive(Clone, Debug, Serialize)]
pub struct BenchConfig {
    pub quick: bool,
    /// The default scene (the knobs change it).
    pub scene: Scene,
    pub reference: Knobs,
    pub frames: usize,
    /// Velocity samples: `grid` × 2·`grid` × `grid` cell centres of the 1 × 2 × 1 box.
    pub grid: usize,
    pub sweeps: Vec<usize>,
    pub cg_iterations: Vec<usize>,
    pub converged_tol: Real,
    pub converged_max_iterations: usize,
    pub repeats: usize,
    pub threads: usize,
}

/// The converged solve of the sweep study.
#[derive(Clone, Debug, Serialize)]
pub struct ConvergedSolve {
    pub active_bases: usize,
    pub particles: usize,
    pub iterations: usize,
    pub residual: Real,
    pub seconds: f64,
}

/// One full run.
#[derive(Clone, Debug, Serialize)]
pub struct RunRow {
    /// The knob this row changes, as "key value" (`default`, `reference`).
    pub setting: String,
    pub knobs: Knobs,
    pub bases: usize,
    pub active_mean: Real,
    pub particles: usize,
    pub velocity_error: Real,
    pub particle_offset_rms: Real,
    pub u_rms: Real,
    /// Mean iterations (sweeps) and final relative residual per frame.
    pub iterations_mean: Real,
    pub residual_mean: Real,
    pub stages: StageTimes,
    pub seconds_per_frame: f64,
    pub build_seconds: f64,
}

/// Everything the benchmark measured (also `smoke3_summary.json`).
#[derive(Clone, Debug, Serialize)]
pub struct BenchReport {
    pub machine: MachineInfo,
    pub config: BenchConfig,
    pub load_average_start: Option<[Real; 3]>,
    pub load_average_end: Option<[Real; 3]>,
    pub converged: ConvergedSolve,
    pub sweeps: Vec<SolverTrial>,
    pub runs: Vec<RunRow>,
    pub files: Vec<PathBuf>,
    pub total_s: f64,
}

/// The benchmark's 3D plume: a 1 × 2 × 1 box, a sphere of radius 0.15 emitting 20 000
/// particles/s for the first half second, buoyancy 0.001, layers k = 2 and 4 (`levels` 2),
/// φ = 1/4, coverage around the particles, 2 substeps of 1/48 s, RK3, 10 sweeps. The plume
/// rises at ≈ 0.3 units/s; with buoyancy 0.01 it reached 3 units/s within 8 frames and two
/// runs 10 and 11 sweeps apart ended 3× further apart (Chamfer distance of their particles),
/// too chaotic for a comparison of settings.
pub fn bench_scene(levels: u32) -> Scene {
    let text = format!(
        r#"{{"dimension": 3, "domain": {{"min": [0, 0, 0], "max": [1, 2, 1]}},
            "layers": {{"coarsest": 1, "levels": {levels}}}, "phi": 0.25,
            "coverage": {{"strategy": "particles"}}, "dt": 0.041666666666666664, "substeps": 2,
            "sources": [{{"shape": "sphere", "center": [0.5, 0.35, 0.5], "radius": 0.15,
                          "rate": 20000, "start": 0, "end": 0.5}}],
            "forces": {{"buoyancy": 0.001}}, "advection": {{"method": "rk3"}}, "seed": 3}}"#
    );
    Scene::parse(&text, "bench3").expect("the 3D bench scene parses")
}

/// A simulation of [`bench_scene`] (2 levels) after `frames` frames: the state the projection
/// studies and examples start from.
pub fn bench_sim(frames: usize) -> anyhow::Result<Sim> {
    sim_after(&bench_scene(2), frames)
}

/// A simulation of `scene` after `frames` frames.
pub fn sim_after(scene: &Scene, frames: usize) -> anyhow::Result<Sim> {
    let model = build_model(scene).map_err(anyhow::Error::msg)?;
    let mut sim = Sim::new(scene, model, Vec::new()).map_err(anyhow::Error::msg)?;
    crate::smoke::run_frames(&mut sim, frames)?;
    Ok(sim)
}

/// The default scene with `k` applied.
pub fn scene_with(base: &Scene, k: &Knobs) -> anyhow::Result<Scene> {
    let mut v = serde_json::to_value(base).context("the bench scene as JSON")?;
    let set = |v: &mut serde_json::Value, path: &[&str], x: serde_json::Value| {
        let mut at = v;
        for p in &path[..path.len() - 1] {
            at = &mut at[*p];
        }
        at[path[path.len() - 1]] = x;
    };
    if let Some(s) = k.solver {
        set(&mut v, &["gauss_seidel", "solver"], solver_name(s).into());
    }
    if let Some(s) = k.sweeps {
        set(&mut v, &["gauss_seidel", "sweeps"], s.into());
    }
    if let Some(b) = k.blocks {
        set(
            &mut v,
            &["gauss_seidel", "blocks"],
            serde_json::to_value(b).context("blocks")?,
        );
    }
    if let Some(t) = k.tol {
        set(&mut v, &["gauss_seidel", "tol"], t.into());
        set(&mut v, &["gauss_seidel", "residual_every"], 1.into());
    }
    if let Some(p) = k.phi {
        set(&mut v, &["phi"], p.into());
    }
    if let Some(l) = k.levels {
        set(&mut v, &["layers", "levels"], l.into());
    }
    if let Some(c) = &k.coverage {
        set(&mut v, &["coverage", "strategy"], c.as_str().into());
    }
    if let Some(n) = k.substeps {
        set(&mut v, &["substeps"], n.into());
    }
    if let Some(m) = &k.rk {
        set(&mut v, &["advection", "method"], m.as_str().into());
    }
    if let Some(w) = k.relaxation {
        set(&mut v, &["gauss_seidel", "relaxation"], w.into());
    }
    Scene::parse(&v.to_string(), "bench3").map_err(|e| anyhow!("bench scene: {e}"))
}

/// Cell centres of the `n` × 2`n` × `n` grid over the scene's box.
pub fn sample_grid3(scene: &Scene, n: usize) -> Vec<V3> {
    let (lo, hi) = scene.bounds();
    let m = [n, 2 * n, n];
    let mut pts = Vec::with_capacity(m[0] * m[1] * m[2]);
    for k in 0..m[2] {
        for j in 0..m[1] {
            for i in 0..m[0] {
                let at =
                    |a: usize, t: usize| lo[a] + (t as Real + 0.5) * (hi[a] - lo[a]) / m[a] as Real;
                pts.push(V3::new(at(0, i), at(1, j), at(2, k)));
            }
        }
    }
    pts
}

struct Run {
    row: RunRow,
    u: Vec<V3>,
    particles: HashMap<u64, V3>,
    sim: Sim,
}

fn full_run(cfg: &BenchConfig, setting: &str, knobs: &Knobs, pts: &[V3]) -> anyhow::Result<Run> {
    let scene = scene_with(&cfg.scene, knobs)?;
    let t = Instant::now();
    let model = build_model(&scene).map_err(|e| anyhow!("{setting}: building the model: {e}"))?;
    let build_seconds = t.elapsed().as_secs_f64();
    let mut sim = Sim::new(&scene, model, Vec::new()).map_err(|e| anyhow!("{setting}: {e}"))?;
    let stats = run_frames(&mut sim, cfg.frames)?;
    let FrameMeans {
        stages,
        active,
        iterations: iters,
        residual: res,
    } = frame_means(&stats);
    let c = sim.coupled().into_owned();
    let u = sample(sim.model.as_ref(), &c, pts);
    let u_rms = (u.iter().map(|v| v.norm2()).sum::<Real>() / u.len().max(1) as Real).sqrt();
    let particles = sim
        .particles
        .id
        .iter()
        .copied()
        .zip(sim.particles.pos.iter().copied())
        .collect();
    Ok(Run {
        row: RunRow {
            setting: setting.to_string(),
            knobs: knobs.clone(),
            bases: sim.model.len(),
            active_mean: active,
            particles: sim.particles.len(),
            velocity_error: 0.0,
            particle_offset_rms: 0.0,
            u_rms,
            iterations_mean: iters,
            residual_mean: res,
            seconds_per_frame: total(&stages),
            stages,
            build_seconds,
        },
        u,
        particles,
        sim,
    })
}

/// Part 1 on the default run's final state.
pub fn sweep_study(cfg: &BenchConfig, sim: &Sim, pts: &[V3]) -> (ConvergedSolve, Vec<SolverTrial>) {
    let samples = buoyancy_samples(&sim.scene, &sim.particles.pos);
    let model = sim.model.as_ref();
    let plan = StudyPlan {
        sweeps: &cfg.sweeps,
        cg_iterations: &cfg.cg_iterations,
        repeats: cfg.repeats,
        tol: cfg.converged_tol,
        max_iterations: cfg.converged_max_iterations,
        lines: true,
        relaxed_lines: Some(RELAXED_LINES),
    };
    let (conv, rows) = solver_study(model, &model.rhs(&samples), &sim.c_force, pts, &plan);
    let conv = ConvergedSolve {
        active_bases: model.active().iter().filter(|&&a| a).count(),
        particles: samples.len(),
        iterations: conv.iterations,
        residual: conv.residual,
        seconds: conv.seconds,
    };
    (conv, rows)
}

/// The relaxation ω of the study's `cg-line-ω` rows and of the `cg line … ω` run: under-
/// relaxed SSOR with line blocks, measured best near 0.6–0.7 on this plume's states (frames
/// 4, 8 and 12: 1 % in ≈ 3 fewer iterations than ω = 1; point blocks gain nothing).
pub const RELAXED_LINES: Real = 0.7;

/// The rows of part 2: (setting, knobs), the default first.
pub fn settings(quick: bool) -> Vec<(String, Knobs)> {
    let k = Knobs::default;
    let mut v = vec![("default".to_string(), k())];
    let solver = |s: Solver, n: usize| Knobs {
        solver: Some(s),
        sweeps: Some(n),
        ..k()
    };
    if quick {
        v.push(("sweeps 3".into(), solver(Solver::GaussSeidel, 3)));
        v.push(("cg 20".into(), solver(Solver::Cg, 20)));
        v.push((
            "rk rk2".into(),
            Knobs {
                rk: Some("rk2".into()),
                ..k()
            },
        ));
        return v;
    }
    for n in [3, 30] {
        v.push((format!("sweeps {n}"), solver(Solver::GaussSeidel, n)));
    }
    for n in [8, 20] {
        v.push((format!("cg {n}"), solver(Solver::Cg, n)));
    }
    v.push(("cg-jacobi 20".into(), solver(Solver::CgJacobi, 20)));
    v.push((
        "cg to 1e-4".into(),
        Knobs {
            tol: Some(1e-4),
            ..solver(Solver::Cg, 400)
        },
    ));
    v.push((
        "phi 1/2".into(),
        Knobs {
            phi: Some(0.5),
            ..k()
        },
    ));
    v.push((
        "levels 1".into(),
        Knobs {
            levels: Some(1),
            ..k()
        },
    ));
    for c in ["regular", "boundaries"] {
        v.push((
            format!("coverage {c}"),
            Knobs {
                coverage: Some(c.into()),
                ..k()
            },
        ));
    }
    for n in [1, 4] {
        v.push((
            format!("substeps {n}"),
            Knobs {
                substeps: Some(n),
                ..k()
            },
        ));
    }
    v.push((
        "rk rk2".into(),
        Knobs {
            rk: Some("rk2".into()),
            ..k()
        },
    ));
    // Line blocks: the sweeps of the default, and the two CGs that reach ≤ 1 % on the
    // projection study's state.
    v.push((
        "line sweeps 10".into(),
        Knobs {
            blocks: Some(Blocks::Line),
            ..k()
        },
    ));
    v.push((
        "cg line 20".into(),
        Knobs {
            blocks: Some(Blocks::Line),
            ..solver(Solver::Cg, 20)
        },
    ));
    v.push((
        format!("cg line 16 ω {RELAXED_LINES}"),
        Knobs {
            blocks: Some(Blocks::Line),
            relaxation: Some(RELAXED_LINES),
            ..solver(Solver::Cg, 16)
        },
    ));
    v.push((
        "cg-jacobi line 40".into(),
        Knobs {
            blocks: Some(Blocks::Line),
            ..solver(Solver::CgJacobi, 40)
        },
    ));
    // The equal-cost alternative to the default: twice the substeps, half the sweeps.
    v.push((
        "substeps 4 + sweeps 5".into(),
        Knobs {
            substeps: Some(4),
            ..solver(Solver::GaussSeidel, 5)
        },
    ));
    v
}

/// Runs the benchmark (single-threaded) and writes the `smoke3_*` files into `out_dir`.
pub fn run(opts: &BenchOptions) -> anyhow::Result<BenchReport> {
    crate::common::pool(1)?.install(|| run_in_pool(opts))
}

fn run_in_pool(opts: &BenchOptions) -> anyhow::Result<BenchReport> {
    let t_start = Instant::now();
    let machine = MachineInfo::collect();
    let load_average_start = load_average();
    let quick = opts.quick;
    let cfg = BenchConfig {
        quick,
        scene: bench_scene(if quick { 1 } else { 2 }),
        reference: Knobs {
            solver: Some(Solver::Cg),
            sweeps: Some(400),
            tol: Some(1e-4),
            substeps: Some(4),
            ..Knobs::default()
        },
        frames: if quick { 3 } else { 8 },
        grid: if quick { 8 } else { 16 },
        sweeps: if quick {
            vec![1, 10, 100]
        } else {
            vec![1, 3, 10, 30, 100]
        },
        cg_iterations: if quick {
            vec![4, 40]
        } else {
            vec![4, 8, 12, 16, 20, 40]
        },
        converged_tol: 1e-9,
        converged_max_iterations: if quick { 2000 } else { 3000 },
        repeats: if quick { 1 } else { opts.repeats.max(1) },
        threads: rayon::current_num_threads(),
    };
    let pts = sample_grid3(&cfg.scene, cfg.grid);
    let reference = full_run(&cfg, "reference", &cfg.reference, &pts)?;
    log::info!(
        "smoke3 bench: reference done ({:.1} s)",
        t_start.elapsed().as_secs_f64()
    );
    let mut runs = Vec::new();
    let mut study = None;
    for (setting, knobs) in settings(quick) {
        let r = full_run(&cfg, &setting, &knobs, &pts)?;
        let mut row = r.row.clone();
        row.velocity_error = relative_l2(&r.u, &reference.u);
        row.particle_offset_rms = offset_rms(&r.particles, &reference.particles);
        if setting == "default" {
            study = Some(sweep_study(&cfg, &r.sim, &pts));
        }
        log::info!(
            "smoke3 bench: {setting} done ({:.1} s)",
            t_start.elapsed().as_secs_f64()
        );
        runs.push(row);
    }
    runs.push(reference.row.clone());
    let (converged, sweeps) = study.ok_or_else(|| anyhow!("no default run"))?;
    let mut report = BenchReport {
        machine,
        config: cfg,
        load_average_start,
        load_average_end: load_average(),
        converged,
        sweeps,
        runs,
        files: Vec::new(),
        total_s: 0.0,
    };
    write_files(&mut report, &opts.out_dir, t_start)?;
    Ok(report)
}

/// Columns of `smoke3_sweeps.csv`.
pub const SWEEPS_HEADER: &str = "start,solver,iterations,residual,velocity_error,seconds";
/// Columns of `smoke3_runs.csv`.
pub const RUNS_HEADER: &str = "setting,bases,active_mean,particles,velocity_error,particle_offset_rms,u_rms,iterations_mean,residual_mean,coverage_s,buoyancy_s,basis_advection_s,energy_s,particle_advection_s,seconds_per_frame,build_seconds";

fn write_files(report: &mut BenchReport, dir: &Path, t_start: Instant) -> anyhow::Result<()> {
    let mut out = crate::common::OutFiles::new(dir)?;
    let mut csv = format!("{SWEEPS_HEADER}\n");
    for r in &report.sweeps {
        writeln!(
            csv,
            "{},{},{},{:.6e},{:.6e},{:.6e}",
            r.start, r.solver, r.iterations, r.residual, r.velocity_error, r.seconds
        )?;
    }
    out.put("smoke3_sweeps.csv", csv.as_bytes())?;
    let mut csv = format!("{RUNS_HEADER}\n");
    for r in &report.runs {
        let t = &r.stages;
        writeln!(
            csv,
            "{},{},{:.1},{},{:.6e},{:.6e},{:.6e},{:.2},{:.6e},{:.6e},{:.6e},{:.6e},{:.6e},{:.6e},{:.6e},{:.6e}",
            r.setting,
            r.bases,
            r.active_mean,
            r.particles,
            r.velocity_error,
            r.particle_offset_rms,
            r.u_rms,
            r.iterations_mean,
            r.residual_mean,
            t.coverage,
            t.buoyancy,
            t.basis_advection,
            t.energy,
            t.particle_advection,
            r.seconds_per_frame,
            r.build_seconds
        )?;
    }
    out.put("smoke3_runs.csv", csv.as_bytes())?;
    out.summary("smoke3_summary.json", report, |r, files| {
        r.files = files;
        r.total_s = t_start.elapsed().as_secs_f64();
    })
}

/// The tables as Markdown (what `iterfx-bench smoke3` prints).
pub fn markdown(r: &BenchReport) -> String {
    let c = &r.config;
    let mut s = String::new();
    crate::common::markdown_title(&mut s, "iterfx-bench smoke3", c.quick, &r.machine);
    let load = crate::common::load_text;
    let _ = writeln!(
        s,
        "Load average (1 / 5 / 15 min) at the start {}, at the end {}. Timings on {} thread(s). Total {:.0} s.\n",
        load(r.load_average_start),
        load(r.load_average_end),
        c.threads,
        r.total_s
    );
    let cs = &r.converged;
    let _ = writeln!(
        s,
        "#### Projection solvers on the default run's state after {} frames ({} active bases, buoyancy of {} particles)\n\nConverged solve: {} CG iterations, residual {:.1e}, {:.2} s. Velocity on {}×{}×{} cell centres.\n",
        c.frames, cs.active_bases, cs.particles, cs.iterations, cs.residual, cs.seconds, c.grid, 2 * c.grid, c.grid
    );
    let _ = writeln!(
        s,
        "| start | solver | sweeps / iterations | residual | velocity error | ms per projection |"
    );
    let _ = writeln!(s, "|---|---|---:|---:|---:|---:|");
    for x in &r.sweeps {
        let _ = writeln!(
            s,
            "| {} | {} | {} | {:.2e} | {:.2} % | {:.1} |",
            x.start,
            x.solver,
            x.iterations,
            x.residual,
            100.0 * x.velocity_error,
            1e3 * x.seconds
        );
    }
    let _ = writeln!(
        s,
        "\n#### Full runs, one setting changed from the default, against the reference ({} frames)\n",
        c.frames
    );
    let _ = writeln!(s, "| setting | bases (active, mean) | iterations / frame | residual | velocity error | particle offset RMS | s / frame | buoyancy s | transport s | particles s |");
    let _ = writeln!(s, "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|");
    for x in &r.runs {
        let _ = writeln!(
            s,
            "| {} | {} ({:.0}) | {:.1} | {:.1e} | {:.1} % | {:.2e} | {:.3} | {:.3} | {:.3} | {:.3} |",
            x.setting,
            x.bases,
            x.active_mean,
            x.iterations_mean,
            x.residual_mean,
            100.0 * x.velocity_error,
            x.particle_offset_rms,
            x.seconds_per_frame,
            x.stages.buoyancy,
            x.stages.basis_advection,
            x.stages.particle_advection
        );
    }
    s
}

//! Times fixed projection settings on the smoke3 bench plume's state after 8 frames:
//! `cargo run --release -p iterfx-bench --example projection3_time -- REPEATS SPEC...`,
//! SPEC = `gs|gsl|cg|cgl:ITERATIONS[:keep|:copy[:OMEGA]]` (`gsl`/`cgl`: line blocks; `keep`:
//! rows kept from the last solve, else copied afresh as after an active-set change; OMEGA:
//! the relaxation). Prints median, min and max ms of REPEATS projections from the warm start.
//! One thread.
//!
//! Env `SCENE` (a scene file, e.g. configs/smoke-bench-plume.json) with `FR` (frames, default
//! 2): that scene's state after FR frames instead of the bench plume's. Env `REF=N`: also the
//! velocity error of each setting against `cg` with line blocks run to a relative residual of
//! 1e-9 (at most N iterations), on 16 × 32 × 16 samples.
use iterfx::smoke::model::projection::{Blocks, GsParams, Solver};
use iterfx::smoke::sim::scene::Scene;
use iterfx::smoke::sim::Sim;
use iterfx_bench::smoke::{converged, fixed, relative_l2, sample};
use iterfx_bench::smoke3::{bench_sim, sample_grid3, sim_after};
use std::time::Instant;

/// Rows for the Table 3.3 plume (153k bases) fit where the default 4 GiB might not.
const ASSEMBLE_MB: usize = 1 << 16;

fn state() -> anyhow::Result<Sim> {
    let Some(path) = std::env::var_os("SCENE") else {
        return bench_sim(8);
    };
    let text = std::fs::read_to_string(&path)?;
    let scene = Scene::parse(&text, &path.to_string_lossy()).map_err(anyhow::Error::msg)?;
    sim_after(&scene, std::env::var("FR").map_or(Ok(2), |v| v.parse())?)
}

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let reps: usize = args.get(1).map_or(9, |s| s.parse().unwrap());
    let spec: Vec<String> = args[2..].to_vec();
    iterfx_bench::common::pool(1)?.install(|| {
        let sim = state()?;
        let samples = iterfx_bench::smoke::buoyancy_samples(&sim.scene, &sim.particles.pos);
        let model = sim.model.as_ref();
        let rhs = model.rhs(&samples);
        let n = model.len();
        let active = model.active().iter().filter(|&&a| a).count();
        println!("{n} bases, {active} active, {} particles", samples.len());
        let pts = sample_grid3(&sim.scene, 16);
        let reference = match std::env::var("REF") {
            Ok(cap) => {
                let mut c = sim.c_force.clone();
                let t = Instant::now();
                let rep = model.project(
                    &rhs,
                    &mut c,
                    GsParams {
                        blocks: Blocks::Line,
                        assemble_mb: ASSEMBLE_MB,
                        ..converged(1e-9, cap.parse()?)
                    },
                );
                println!(
                    "reference: {} iterations, residual {:.2e}, {:.1} s",
                    rep.sweeps,
                    rep.residuals.last().unwrap(),
                    t.elapsed().as_secs_f64()
                );
                Some(sample(model, &c, &pts))
            }
            Err(_) => None,
        };
        for s in &spec {
            let mut it = s.split(':');
            let name = it.next().unwrap();
            let k: usize = it.next().unwrap().parse().unwrap();
            let forget = it.next() != Some("keep");
            let omega: f64 = it.next().map_or(1.0, |w| w.parse().unwrap());
            let (solver, blocks) = match name {
                "gs" => (Solver::GaussSeidel, Blocks::Point),
                "gsl" => (Solver::GaussSeidel, Blocks::Line),
                "cg" => (Solver::Cg, Blocks::Point),
                "cgl" => (Solver::Cg, Blocks::Line),
                _ => panic!(),
            };
            let p = GsParams {
                assemble_mb: ASSEMBLE_MB,
                relaxation: omega,
                ..fixed(solver, blocks, k)
            };
            let mut times = vec![];
            let mut c = vec![];
            let mut res = 0.0;
            for _ in 0..reps {
                if forget {
                    model.forget_rows();
                }
                c = sim.c_force.clone();
                let t = Instant::now();
                let rep = model.project(&rhs, &mut c, p);
                times.push(t.elapsed().as_secs_f64() * 1e3);
                res = *rep.residuals.last().unwrap();
            }
            // Every repeat gives the same bits: the error of the last.
            let err =
                (reference.as_ref()).map(|u| 100.0 * relative_l2(&sample(model, &c, &pts), u));
            times.sort_by(|a, b| a.partial_cmp(b).unwrap());
            println!(
                "{s:12} med {:.1} ms  min {:.1} max {:.1}  res {res:.3e}{}",
                times[reps / 2],
                times[0],
                times[reps - 1],
                err.map_or(String::new(), |e| format!("  velocity error {e:.2} %"))
            );
        }
        Ok(())
    })
}

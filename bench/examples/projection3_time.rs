//! Times fixed projection settings on the smoke3 bench plume's state after 8 frames:
//! `cargo run --release -p iterfx-bench --example projection3_time -- REPEATS SPEC...`,
//! SPEC = `gs|gsl|cg|cgl:ITERATIONS[:keep|:copy[:OMEGA]]` (`gsl`/`cgl`: line blocks; `keep`:
//! rows kept from the last solve, else copied afresh as after an active-set change; OMEGA:
//! the relaxation). Prints median, min and max ms of REPEATS projections from the warm start.
//! One thread.
use iterfx::smoke::model::projection::{Blocks, GsParams, Solver};
use iterfx_bench::smoke3::bench_sim;
use std::time::Instant;

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let reps: usize = args.get(1).map_or(9, |s| s.parse().unwrap());
    let spec: Vec<String> = args[2..].to_vec();
    iterfx_bench::common::pool(1)?.install(|| {
        let sim = bench_sim(8)?;
        let samples = iterfx_bench::smoke::buoyancy_samples(&sim.scene, &sim.particles.pos);
        let model = sim.model.as_ref();
        let rhs = model.rhs(&samples);
        let n = model.len();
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
                solver,
                blocks,
                assemble_mb: 4096,
                max_sweeps: k,
                tol: 0.0,
                parallel: true,
                residual_every: 0,
                relaxation: omega,
            };
            let mut times = vec![];
            let mut res = 0.0;
            for _ in 0..reps {
                if forget {
                    model.forget_rows();
                }
                let mut c = sim.c_force.clone();
                let t = Instant::now();
                let rep = model.project(&rhs, &mut c, p);
                times.push(t.elapsed().as_secs_f64() * 1e3);
                res = *rep.residuals.last().unwrap();
            }
            times.sort_by(|a, b| a.partial_cmp(b).unwrap());
            println!(
                "{s:12} n={n} med {:.1} ms  min {:.1} max {:.1}  res {res:.3e}",
                times[reps / 2],
                times[0],
                times[reps - 1]
            );
        }
        Ok(())
    })
}

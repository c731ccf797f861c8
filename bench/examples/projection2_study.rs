//! The 2D smoke bench's projection study alone (the solver rows of `iterfx-bench smoke`),
//! on the 3-level φ = 1/4 run's state after `frames` frames: `cargo run --release -p
//! iterfx-bench --example projection2_study -- [frames] [repeats] [levels]`. One thread.
use iterfx::smoke::model::interactions_2d::Dictionary;
use iterfx_bench::smoke::{
    bench_scene, build_2d, buoyancy_samples, run_frames, sample_grid, solver_study, StudyPlan,
};

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let frames: usize = args.get(1).map_or(12, |s| s.parse().unwrap());
    let repeats: usize = args.get(2).map_or(21, |s| s.parse().unwrap());
    let levels: u32 = args.get(3).map_or(3, |s| s.parse().unwrap());
    iterfx_bench::common::pool(1)?.install(|| {
        let scene = bench_scene(0.25, levels);
        let mut dict = Dictionary::new(iterfx::smoke::model::factory::SIM_CELLS);
        let model = build_2d(&scene, &mut dict)?;
        let mut sim =
            iterfx::smoke::sim::Sim::new(&scene, model, Vec::new()).map_err(anyhow::Error::msg)?;
        run_frames(&mut sim, frames)?;
        let model = sim.model.as_ref();
        let rhs = model.rhs(&buoyancy_samples(&scene, &sim.particles.pos));
        let plan = StudyPlan {
            sweeps: &[5, 10, 20, 50],
            cg_iterations: &[4, 5, 6, 7, 8, 10, 12, 20],
            repeats,
            tol: 1e-10,
            max_iterations: 20000,
            lines: false,
            relaxed_lines: None,
        };
        let pts = sample_grid(&scene, 128);
        let (conv, rows) = solver_study(model, &rhs, &sim.c_force, &pts, &plan);
        let active = model.active().iter().filter(|&&a| a).count();
        println!(
            "converged: {} its, residual {:.2e}, {active} active",
            conv.iterations, conv.residual
        );
        for r in rows {
            println!(
                "{:5} {:13} {:4}  res {:.3e}  err {:6.2} %  {:.3} ms",
                r.start,
                r.solver,
                r.iterations,
                r.residual,
                100.0 * r.velocity_error,
                1e3 * r.seconds
            );
        }
        Ok(())
    })
}

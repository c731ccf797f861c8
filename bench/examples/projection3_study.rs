//! The smoke3 bench's projection study alone (part 1 of `iterfx-bench smoke3`, with line
//! blocks), on the default run's state after `frames` frames: `cargo run --release -p
//! iterfx-bench --example projection3_study -- [frames] [repeats]`. One thread.
use iterfx_bench::smoke::run_frames;
use iterfx_bench::smoke3::{bench_scene, sample_grid3, sweep_study, BenchConfig, Knobs};

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let frames: usize = args.get(1).map_or(8, |s| s.parse().unwrap());
    let repeats: usize = args.get(2).map_or(3, |s| s.parse().unwrap());
    iterfx_bench::common::pool(1)?.install(|| {
        let scene = bench_scene(2);
        let cfg = BenchConfig {
            quick: false,
            scene: scene.clone(),
            reference: Knobs::default(),
            frames,
            grid: 16,
            sweeps: vec![3, 5, 10, 20],
            cg_iterations: vec![8, 10, 12, 14, 16, 20, 40],
            converged_tol: 1e-9,
            converged_max_iterations: 3000,
            repeats,
            threads: 1,
        };
        let model =
            iterfx::smoke::model::factory::build_model(&scene).map_err(anyhow::Error::msg)?;
        let mut sim =
            iterfx::smoke::sim::Sim::new(&scene, model, Vec::new()).map_err(anyhow::Error::msg)?;
        run_frames(&mut sim, frames)?;
        let pts = sample_grid3(&scene, cfg.grid);
        let (conv, rows) = sweep_study(&cfg, &sim, &pts);
        println!(
            "converged: {} its, residual {:.2e}, {:.2} s, {} active",
            conv.iterations, conv.residual, conv.seconds, conv.active_bases
        );
        for r in rows {
            println!(
                "{:5} {:20} {:3}  res {:.3e}  err {:6.2} %  {:.3} s",
                r.start,
                r.solver,
                r.iterations,
                r.residual,
                100.0 * r.velocity_error,
                r.seconds
            );
        }
        Ok(())
    })
}

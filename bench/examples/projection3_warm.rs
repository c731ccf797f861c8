//! Warm starts and relaxation on the smoke3 bench plume: runs FR frames (env, default 7) and 3
//! substeps, then projects the current buoyancy from zero, from the last force coefficients
//! ("warm") and from their linear and quadratic extrapolations, with `cg` for 4–20 iterations
//! (env PT: point blocks, else line; IFX_OMEGA: the relaxation), and prints the velocity error
//! against a converged solve on 16 × 32 × 16 samples. One thread.
use iterfx::smoke::model::projection::{Blocks, GsParams, Solver};
use iterfx_bench::smoke::{converged, fixed, relative_l2, sample};
use iterfx_bench::smoke3::{bench_sim, sample_grid3};

fn main() -> anyhow::Result<()> {
    iterfx_bench::common::pool(1)?.install(|| {
        let mut sim = bench_sim(
            std::env::var("FR")
                .ok()
                .and_then(|v| v.parse().ok())
                .unwrap_or(7),
        )?;
        let scene = sim.scene.clone();
        let mut st = Default::default();
        let mut hist = vec![];
        for _ in 0..3 {
            sim.substep(&mut st).map_err(|e| anyhow::anyhow!("{e}"))?;
            hist.push(sim.c_force.clone());
        }
        let samples = iterfx_bench::smoke::buoyancy_samples(&sim.scene, &sim.particles.pos);
        let model = sim.model.as_ref();
        let rhs = model.rhs(&samples);
        let n = model.len();
        let pts = sample_grid3(&scene, 16);
        let omega: f64 = std::env::var("IFX_OMEGA")
            .ok()
            .and_then(|v| v.parse().ok())
            .unwrap_or(1.0);
        let blocks = if std::env::var_os("PT").is_some() {
            Blocks::Point
        } else {
            Blocks::Line
        };
        let mut cstar = vec![0.0; n];
        model.project(&rhs, &mut cstar, converged(1e-10, 3000));
        let ustar = sample(model, &cstar, &pts);
        let act = model.active();
        let mask = |c: &Vec<f64>| -> Vec<f64> {
            c.iter()
                .zip(act)
                .map(|(v, &a)| if a { *v } else { 0.0 })
                .collect()
        };
        let c2 = mask(&hist[2]);
        let c1 = mask(&hist[1]);
        let c0 = mask(&hist[0]);
        let lin: Vec<f64> = (0..n).map(|i| 2.0 * c2[i] - c1[i]).collect();
        let quad: Vec<f64> = (0..n).map(|i| 3.0 * c2[i] - 3.0 * c1[i] + c0[i]).collect();
        for (name, c0) in [
            ("zero", vec![0.0; n]),
            ("warm", c2.clone()),
            ("lin", lin),
            ("quad", quad),
        ] {
            print!(
                "{name:5} e0 {:6.2} %",
                100.0 * relative_l2(&sample(model, &c0, &pts), &ustar)
            );
            for k in [4, 8, 12, 16, 20] {
                let mut c = c0.clone();
                model.project(
                    &rhs,
                    &mut c,
                    GsParams {
                        relaxation: omega,
                        ..fixed(Solver::Cg, blocks, k)
                    },
                );
                print!(
                    "  {k}: {:5.2}",
                    100.0 * relative_l2(&sample(model, &c, &pts), &ustar)
                );
            }
            println!();
        }
        Ok(())
    })
}

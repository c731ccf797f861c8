//! Timings of the 3D reduced model pieces on the target scene (domain 1×2×1, k = 4 and 8,
//! φ = 1/4): stencil build, velocity per point, rhs, Gauss–Seidel sweeps, transport and
//! cascade, and each projection solver against a converged solve (velocity error in the
//! BᵀB norm, i.e. the L² velocity error over the domain). Run with `cargo run --release --example smoke3_perf` (RAYON_NUM_THREADS=1 for
//! CPU time).

use iterfx::geom::vec3::V3;
use iterfx::math::Real;
use iterfx::smoke::model::cascade::CascadeParams;
use iterfx::smoke::model::lattice_3d::Lattice3Spec;
use iterfx::smoke::model::projection::{GsParams, Solver};
use iterfx::smoke::model::reduced_3d::Model3;
use iterfx::smoke::model::{ForceSample, Model};
use std::time::Instant;

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let coarsest: u32 = args.get(1).and_then(|s| s.parse().ok()).unwrap_or(2);
    let points: usize = args.get(2).and_then(|s| s.parse().ok()).unwrap_or(600_000);
    let spec = Lattice3Spec {
        hi: [1.0, 2.0, 1.0],
        coarsest,
        levels: 2,
        ..Lattice3Spec::default()
    };
    let t = Instant::now();
    let m = Model3::new(spec, CascadeParams::default()).expect("model");
    let build = t.elapsed().as_secs_f64();
    let (g, tr) = m.stencils().entries();
    println!(
        "bases {} (layers {:?}), build {build:.3} s, positions {}, stencil entries gram {g} tr {tr} (~{:.1} MB)",
        m.len(),
        (0..m.layers()).map(|l| m.layer_k(l)[0]).collect::<Vec<_>>(),
        m.stencils().computed,
        (g * 48 + tr * 88) as Real / 1e6
    );
    let c: Vec<Real> = (0..m.len())
        .map(|i| (i * 7919 % 23) as Real / 11.0 - 1.0)
        .collect();
    let pts: Vec<V3> = (0..points)
        .map(|p| {
            let f = |a: Real| (p as Real * a).sin().abs();
            V3::new(f(0.618), 2.0 * f(0.377), f(0.913))
        })
        .collect();
    let t = Instant::now();
    let mut acc = 0.0;
    for &x in &pts {
        acc += m.velocity(&c, x).0[0];
    }
    let vt = t.elapsed().as_secs_f64();
    println!(
        "velocity: {points} points {vt:.3} s = {:.3} µs/point (checksum {acc:.3e})",
        vt / points as Real * 1e6
    );
    let samples: Vec<ForceSample> = pts
        .iter()
        .take(300_000)
        .map(|&x| ForceSample {
            x,
            f: V3::new(0.0, 1.0, 0.0),
            w: 1e-5,
        })
        .collect();
    let t = Instant::now();
    let rhs = m.rhs(&samples);
    println!(
        "rhs: {} samples {:.3} s",
        samples.len(),
        t.elapsed().as_secs_f64()
    );
    let mut cc = vec![0.0; m.len()];
    let t = Instant::now();
    let rep = m.project(
        &rhs,
        &mut cc,
        GsParams {
            solver: Solver::GaussSeidel,
            blocks: iterfx::smoke::model::projection::Blocks::Point,
            assemble_mb: 4096,
            max_sweeps: 10,
            tol: 0.0,
            parallel: true,
            residual_every: 1,
            relaxation: 1.0,
        },
    );
    let pt = t.elapsed().as_secs_f64();
    println!(
        "project: {} sweeps {pt:.3} s ({:.3} s/sweep incl. residual), residuals {:?}",
        rep.sweeps,
        pt / rep.sweeps.max(1) as Real,
        rep.residuals
            .iter()
            .map(|v| format!("{v:.2e}"))
            .collect::<Vec<_>>()
    );
    // Each solver against a converged solve: relative velocity error ‖B(c − c*)‖ / ‖Bc*‖.
    let solve = |solver: Solver, n: usize, tol: Real| {
        let mut c = vec![0.0; m.len()];
        let t = Instant::now();
        let rep = m.project(
            &rhs,
            &mut c,
            GsParams {
                solver,
                blocks: iterfx::smoke::model::projection::Blocks::Point,
                assemble_mb: 4096,
                max_sweeps: n,
                tol,
                parallel: true,
                residual_every: if solver == Solver::GaussSeidel { 0 } else { 1 },
                relaxation: 1.0,
            },
        );
        (c, rep, t.elapsed().as_secs_f64())
    };
    let (star, rep, secs) = solve(Solver::Cg, 1000, 1e-9);
    println!(
        "converged (cg): {} iterations, residual {:.1e}, {secs:.3} s",
        rep.sweeps,
        rep.residuals.last().copied().unwrap_or(Real::NAN)
    );
    let energy = |d: &[Real]| -> Real {
        m.gram_apply(d)
            .iter()
            .zip(d)
            .map(|(a, b)| a * b)
            .sum::<Real>()
    };
    let scale = energy(&star);
    println!("| solver | sweeps / iterations | residual | velocity error | s (median of 3) |");
    println!("|---|---:|---:|---:|---:|");
    for (solver, counts) in [
        (Solver::GaussSeidel, vec![10, 30]),
        (Solver::Cg, vec![4, 6, 8, 12]),
        (Solver::CgJacobi, vec![10, 20]),
    ] {
        for n in counts {
            let mut times = Vec::new();
            let mut out = None;
            for _ in 0..3 {
                let (c, rep, secs) = solve(solver, n, 0.0);
                times.push(secs);
                out = Some((c, rep));
            }
            times.sort_by(|a, b| a.total_cmp(b));
            let (c, rep) = out.expect("three runs");
            let d: Vec<Real> = c.iter().zip(&star).map(|(a, b)| a - b).collect();
            println!(
                "| {solver:?} | {n} | {:.2e} | {:.2e} | {:.3} |",
                rep.residuals.last().copied().unwrap_or(Real::NAN),
                (energy(&d) / scale).sqrt(),
                times[1]
            );
        }
    }
    let t = Instant::now();
    let (moved, trep) = m.transport(&cc, 0.02).expect("transport");
    println!(
        "transport: {:.3} s, moved {}, lost {:.3e}, rotated {:.3e}",
        t.elapsed().as_secs_f64(),
        trep.moved.moved,
        trep.moved.lost,
        trep.rotated
    );
    let t = Instant::now();
    let cas = m.cascade(&moved).expect("cascade");
    println!(
        "cascade: {:.3} s, totals {:?}",
        t.elapsed().as_secs_f64(),
        m.layer_totals(&cas)
    );
}

//! Dumps the 3D bench plume's projection system after `frames` frames (default 8) for
//! offline study of preconditioners: `cargo run --release -p iterfx-bench --example
//! dump_projection3 -- OUT.bin [frames]`. Little-endian: n (u64), then per basis
//! layer (u32), idx (3 × i64), axis (u32), active (u8), diag, rhs, warm start (f64), then
//! per active row: count (u32) and (j u32, g f64) pairs over active j.
use iterfx::smoke::model::lattice_3d::Lattice3Spec;
use iterfx::smoke::model::projection::ActiveGram;
use iterfx::smoke::model::reduced_3d::Model3;
use iterfx::smoke::model::Model;
use iterfx::smoke::sim::Sim;
use iterfx_bench::smoke::{buoyancy_samples, run_frames};
use iterfx_bench::smoke3::bench_scene;
use std::io::Write;

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let out = &args[1];
    let frames: usize = args.get(2).map_or(8, |s| s.parse().unwrap());
    let levels: u32 = args.get(3).map_or(2, |s| s.parse().unwrap());
    let mut scene = bench_scene(levels);
    // A fourth argument "converged" runs with CG to 1e-6 so that the warm start is the
    // previous substep's converged solution.
    if args.get(4).is_some_and(|s| s == "converged") {
        scene = iterfx_bench::smoke3::scene_with(
            &scene,
            &iterfx_bench::smoke3::Knobs {
                solver: Some(iterfx::smoke::model::projection::Solver::Cg),
                sweeps: Some(600),
                tol: Some(1e-6),
                ..Default::default()
            },
        )?;
    }
    let model = iterfx::smoke::model::factory::build_model(&scene).map_err(anyhow::Error::msg)?;
    let mut sim = Sim::new(&scene, model, Vec::new()).map_err(anyhow::Error::msg)?;
    run_frames(&mut sim, frames)?;
    let (lo, hi) = scene.bounds();
    let mut m3 = Model3::new(
        Lattice3Spec {
            lo: lo.0,
            hi: hi.0,
            coarsest: scene.layers.coarsest,
            levels: scene.layers.levels,
            ..Lattice3Spec::default()
        },
        Default::default(),
    )?;
    assert_eq!(m3.len(), sim.model.len());
    m3.set_active(sim.model.active().to_vec())?;
    let rhs = sim
        .model
        .rhs(&buoyancy_samples(&sim.scene, &sim.particles.pos));
    let c0 = &sim.c_force;
    let n = m3.len();
    let mut w = std::io::BufWriter::new(std::fs::File::create(out)?);
    w.write_all(&(n as u64).to_le_bytes())?;
    for i in 0..n {
        let (l, idx, a) = m3.lattice().locate(i);
        w.write_all(&(l as u32).to_le_bytes())?;
        for v in idx {
            w.write_all(&v.to_le_bytes())?;
        }
        w.write_all(&(a as u32).to_le_bytes())?;
        w.write_all(&[m3.is_active(i) as u8])?;
        w.write_all(&m3.diag(i).to_le_bytes())?;
        w.write_all(&rhs[i].to_le_bytes())?;
        w.write_all(&c0[i].to_le_bytes())?;
    }
    let act = m3.active().to_vec();
    for i in 0..n {
        if !act[i] {
            continue;
        }
        let (li, idx, ai) = m3.lattice().locate(i);
        let mut row = Vec::new();
        m3.stencils().gram_row(
            m3.lattice(),
            li,
            idx,
            ai,
            0..m3.lattice().layers().len(),
            |j, g| {
                if act[j] {
                    row.push((j as u32, g))
                }
            },
        );
        w.write_all(&(row.len() as u32).to_le_bytes())?;
        for (j, g) in row {
            w.write_all(&j.to_le_bytes())?;
            w.write_all(&g.to_le_bytes())?;
        }
    }
    Ok(())
}

use iterfx::decompose::geometry::{uniform_slices, Geometry};
use iterfx::decompose::solve::{ConvChoice, Decomposer, SolveParams, SolverKind};
use iterfx::raster::Plane;
use std::time::Instant;
fn main() {
    let n = 512;
    let g = Geometry {
        displays: vec![0.6, 1.2, 1.8],
        focal: uniform_slices(0.6, 1.8, 12),
        pupil_m: 0.004,
        fov_x_deg: 20.0,
        width: n,
        height: n,
    };
    println!("pad {} maxr {}", g.pad(), g.max_radius_px(&g.focal));
    let stack: Vec<Plane> = g
        .focal
        .iter()
        .map(|_| Plane::from_fn(n, n, |x, y| ((x * 7 + y * 13) % 17) as f64 / 17.0))
        .collect();
    for (solver, conv) in [
        (SolverKind::Jacobi, ConvChoice::Fft),
        (SolverKind::Jacobi, ConvChoice::Direct),
        (SolverKind::Narain, ConvChoice::Auto),
        (SolverKind::Admm, ConvChoice::Auto),
    ] {
        let t = Instant::now();
        let p = SolveParams {
            solver,
            conv,
            iterations: 60,
            blur_gradient_steps: 0,
            ..SolveParams::default()
        };
        let dec = Decomposer::new(g.clone(), p).unwrap();
        let pre = t.elapsed().as_secs_f64();
        let (_, log) = dec.solve_channel(&stack, None, None).unwrap();
        println!(
            "{solver:?} {conv:?} {:?} torus {:?}: setup {:.3}s retarget {:.3}s iter {:.2} ms/it",
            dec.setup.backend,
            dec.setup.torus,
            pre,
            log.precompute_s,
            log.iterate_s * 1e3 / log.iterations as f64
        );
    }
}

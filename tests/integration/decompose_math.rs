//! The mathematics of chapter 4 checked against independent computations.

use crate::util::Lcg;
use iterfx::decompose::geometry::{uniform_slices, Geometry};
use iterfx::decompose::jacobi;
use iterfx::decompose::kernels::disk_kernel;
use iterfx::decompose::log::StopReason;
use iterfx::decompose::solve::{
    reconstruct, ConvChoice, Decomposer, SolveError, SolveParams, SolverKind,
};
use iterfx::decompose::system::{Backend, Domain, NormalSystem, Row, Workspace};
use iterfx::math::Real;
use iterfx::raster::Plane;

fn geom(w: usize, h: usize, displays: &[Real], f: usize) -> Geometry {
    Geometry {
        displays: displays.to_vec(),
        focal: uniform_slices(displays[0], *displays.last().unwrap(), f),
        pupil_m: 0.004,
        fov_x_deg: 20.0,
        width: w,
        height: h,
    }
}

/// A random display image that is zero within `band` of the border, so its blurred
/// focal stack fits inside the image (exactly representable with black padding).
fn inner_random(rng: &mut Lcg, w: usize, h: usize, band: usize) -> Plane {
    let mut p = rng.plane(w, h);
    for y in 0..h {
        for x in 0..w {
            if x < band || y < band || x + band >= w || y + band >= h {
                *p.at_mut(x, y) = 0.0;
            }
        }
    }
    p
}

fn params(solver: SolverKind, iterations: usize) -> SolveParams {
    SolveParams {
        solver,
        iterations,
        ..SolveParams::default()
    }
}

#[test]
fn lambda_and_bound_match_appendix() {
    // ρ(Λ⁻¹C̄) = Σ_d F/λ_d (Eq. 4.19), and λ_d is the centre of C̄_dd = Σ_f ‖K̄_fd‖².
    let g = geom(64, 48, &[0.6, 1.2, 1.8], 12);
    let dec = Decomposer::new(g.clone(), params(SolverKind::Jacobi, 1)).unwrap();
    let f = g.focal.len() as Real;
    for (d, &lam) in g.displays.iter().zip(&dec.setup.lambda) {
        let direct: Real = g
            .focal
            .iter()
            .map(|&ff| disk_kernel(g.radius_px(*d, ff)).energy())
            .sum();
        assert!((lam - direct).abs() < 1e-12);
    }
    let sum: Real = dec.setup.lambda.iter().map(|l| f / l).sum();
    assert!((dec.setup.alpha_hat - 1.0 / sum).abs() < 1e-12 / sum);
    assert!((dec.setup.alpha_strict_bound - 2.0 / sum).abs() < 1e-12 / sum);
    assert!((dec.setup.alpha - 0.75 / sum).abs() < 1e-12 / sum);
}

#[test]
fn dc_eigenvector_attains_the_bound() {
    // A constant image far from the borders is an eigenvector of Λ⁻¹C̄ with eigenvalue
    // Σ_d F/λ_d when x_d ∝ 1 for all d (Eq. 4.18): check C̄x at the centre.
    let g = geom(64, 64, &[0.6, 1.2, 1.8], 5);
    let zeros: Vec<Plane> = g
        .focal
        .iter()
        .map(|_| Plane::zeros(64 + 2 * g.pad(), 64 + 2 * g.pad()))
        .collect();
    let rows: Vec<Row> = g
        .focal
        .iter()
        .zip(&zeros)
        .map(|(&f, t)| Row {
            weight: 1.0,
            kernels: g.kernels_at(f),
            target: t,
        })
        .collect();
    let sys = NormalSystem::new(
        &rows,
        64,
        64,
        Domain::Padded { pad: g.pad() },
        Backend::Direct,
    );
    let x: Vec<Plane> = (0..3).map(|_| Plane::from_fn(64, 64, |_, _| 1.0)).collect();
    let cx = sys.apply(&x);
    for (d, c) in cx.iter().enumerate() {
        // Each row of C̄ sums to F·D over the D displays of a constant image.
        let v = c.at(32, 32);
        assert!((v - 5.0 * 3.0).abs() < 1e-9, "display {d}: {v}");
        let ev = v / sys.lambda[d];
        let sum: Real = sys.lambda.iter().map(|l| 5.0 / l).sum();
        assert!(ev <= sum * 3.0 + 1e-9);
    }
    let rho = sys.rho_bound();
    let sum: Real = sys.lambda.iter().map(|l| 5.0 / l).sum();
    assert!((rho - sum).abs() < 1e-9 * sum);
}

#[test]
fn fft_and_direct_backends_agree() {
    let mut rng = Lcg(3);
    let g = geom(37, 29, &[0.5, 1.3, 2.1], 6);
    let stack: Vec<Plane> = g.focal.iter().map(|_| rng.plane(37, 29)).collect();
    let mut outs = Vec::new();
    for conv in [ConvChoice::Direct, ConvChoice::Fft] {
        let p = SolveParams {
            conv,
            iterations: 6,
            ..SolveParams::default()
        };
        let dec = Decomposer::new(g.clone(), p).unwrap();
        let (x, log) = dec.solve_channel(&stack, None, None).unwrap();
        outs.push((x, log));
    }
    for (a, b) in outs[0].0.iter().zip(&outs[1].0) {
        for (u, v) in a.data.iter().zip(&b.data) {
            assert!((u - v).abs() < 1e-10, "{u} vs {v}");
        }
    }
    for (a, b) in outs[0].1.objective.iter().zip(&outs[1].1.objective) {
        assert!((a - b).abs() < 1e-9 * a.abs().max(1.0));
    }
}

#[test]
fn objective_matches_explicit_residual() {
    // ½‖Kx − b‖² from the normal-equation form equals the explicit sum over slices.
    let mut rng = Lcg(5);
    let g = geom(24, 20, &[0.6, 1.2], 4);
    let pad = g.pad();
    let stack: Vec<Plane> = g.focal.iter().map(|_| rng.plane(24, 20)).collect();
    let padded: Vec<Plane> = stack.iter().map(|p| p.padded(pad, 0.0)).collect();
    let rows: Vec<Row> = g
        .focal
        .iter()
        .zip(&padded)
        .map(|(&f, t)| Row {
            weight: 1.0,
            kernels: g.kernels_at(f),
            target: t,
        })
        .collect();
    for backend in [Backend::Direct, Backend::Fft] {
        let sys = NormalSystem::new(&rows, 24, 20, Domain::Padded { pad }, backend);
        let x: Vec<Plane> = (0..2).map(|_| rng.plane(24, 20)).collect();
        let obj = jacobi::objective_of(&sys, &x, &mut Workspace::default());
        // Explicit: reconstruct on the padded grid.
        let xp: Vec<Plane> = x.iter().map(|p| p.padded(pad, 0.0)).collect();
        let gp = Geometry {
            width: 24 + 2 * pad,
            height: 20 + 2 * pad,
            ..g.clone()
        };
        // Same pitch: fov scales with width.
        let gp = Geometry {
            fov_x_deg: 2.0 * ((g.pitch() * gp.width as Real) / 2.0).atan().to_degrees(),
            ..gp
        };
        let mut explicit = 0.0;
        for (&f, b) in g.focal.iter().zip(&padded) {
            let rec = reconstruct(&gp, &xp, f);
            explicit += 0.5
                * rec
                    .data
                    .iter()
                    .zip(&b.data)
                    .map(|(a, c)| (a - c) * (a - c))
                    .sum::<Real>();
        }
        assert!(
            (obj - explicit).abs() < 1e-9 * explicit,
            "{backend:?}: {obj} vs {explicit}"
        );
    }
}

#[test]
fn objective_non_increasing_below_bound_and_divergence_detected_above() {
    let mut rng = Lcg(9);
    let g = geom(40, 40, &[0.6, 1.2, 1.8], 8);
    let stack: Vec<Plane> = g.focal.iter().map(|_| rng.plane(40, 40)).collect();
    for rel in [0.25, 0.75, 1.0] {
        let p = SolveParams {
            alpha_rel_hat: rel,
            blur_gradient_steps: 0,
            iterations: 60,
            ..SolveParams::default()
        };
        let dec = Decomposer::new(g.clone(), p).unwrap();
        let (_, log) = dec.solve_channel(&stack, None, None).unwrap();
        assert_eq!(log.stop_reason, StopReason::IterationLimit);
        for w in log.objective.windows(2) {
            assert!(
                w[1] <= w[0] * (1.0 + 1e-12),
                "α = {rel}·α̂: {} → {}",
                w[0],
                w[1]
            );
        }
        assert!(log.objective.last().unwrap() < &(0.5 * log.objective[0]));
    }
    // Beyond the strict bound: refused without --force …
    let p = SolveParams {
        alpha_rel_hat: 2.5,
        blur_gradient_steps: 0,
        iterations: 60,
        ..SolveParams::default()
    };
    assert!(matches!(
        Decomposer::new(g.clone(), p.clone()),
        Err(SolveError::AlphaBeyondBound { .. })
    ));
    // … and with it, divergence is detected and reported.
    let dec = Decomposer::new(g.clone(), SolveParams { force: true, ..p }).unwrap();
    let (_, log) = dec.solve_channel(&stack, None, None).unwrap();
    assert_eq!(log.stop_reason, StopReason::Diverged);
    assert!(log.diverged_at.is_some());
}

#[test]
fn exactly_representable_stack_is_reconstructed() {
    let (w, h) = (40, 36);
    let g = geom(w, h, &[0.6, 1.2, 1.8], 9);
    let mut rng = Lcg(21);
    let band = 2 * g.pad() + 1;
    let xs: Vec<Plane> = (0..3).map(|_| inner_random(&mut rng, w, h, band)).collect();
    let stack: Vec<Plane> = g.focal.iter().map(|&f| reconstruct(&g, &xs, f)).collect();
    let scale: Real = stack
        .iter()
        .map(|p| p.data.iter().map(|v| v * v).sum::<Real>())
        .sum::<Real>();
    for (solver, iters, tol) in [
        (SolverKind::Admm, 300, 1e-8),
        (SolverKind::Jacobi, 3000, 1e-5),
    ] {
        let dec = Decomposer::new(g.clone(), params(solver, iters)).unwrap();
        let (x, log) = dec.solve_channel(&stack, None, None).unwrap();
        let mut err = 0.0;
        for (&f, b) in g.focal.iter().zip(&stack) {
            let rec = reconstruct(&g, &x, f);
            err += rec
                .data
                .iter()
                .zip(&b.data)
                .map(|(a, c)| (a - c) * (a - c))
                .sum::<Real>();
        }
        let rel = (err / scale).sqrt();
        assert!(
            rel < tol,
            "{solver:?}: relative reconstruction error {rel:e} after {} iterations",
            log.iterations
        );
    }
}
